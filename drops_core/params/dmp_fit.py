"""Params of stage ``dmp_fit`` (stages/dmp_fit.py): the motion fit, its loss weights and schedules, the warm start
from the lifted 2D tracks and the options of each motion variant. "Box diagonal" is the canonical bbox diagonal, the
unit of the fit's lengths (drops_core.motion.trainer)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from drops_core.canonical.splats import OPACITY


@dataclass(frozen=True, kw_only=True)
class LossWeights:
    """The weight of each loss term (paper Appendix "Hyperparameters", plus drops' anchor); 0 disables a term."""

    l1: float = 1.0  # photometric L1
    ssim: float = 0.25  # photometric 1 - SSIM
    track: float = 1.0  # 2D track error of the rendered frame-0 points
    depth: float = 100.0  # rendered against video depth (metres)
    reproj: float = 100.0  # video depth at the tracked pixel against the tracked point's depth
    coarse_iso: float = 10.0  # coarse isometry (DINO-weighted neighbours of a 1 % subset)
    dense_iso: float = 1.0  # dense isometry (every Gaussian, exp(-beta d^2) weights)
    rigid: float = 10.0  # rigidity: neighbouring rotations alike
    anchor: float = 100.0  # drops' tie of the frame-0 pose to the canonical model (not in the paper)
    silhouette: float = 0.0  # |rendered alpha - GT mask|, mean over the image (not in the paper; 0 = off)
    temporal: float = 0.0  # frame t's positions against the mean of frames t-1, t+1 (box diagonals; 0 = off)


@dataclass(frozen=True, kw_only=True)
class Anneal:
    """The factor each loss weight decays to over the fit (cosine, by step); 1 = constant."""

    l1: float = 1.0  # weights.l1 ends at this fraction of itself
    ssim: float = 1.0  # weights.ssim ends at this fraction of itself
    track: float = 0.1  # weights.track ends at this fraction of itself
    depth: float = 1.0  # weights.depth ends at this fraction of itself
    reproj: float = 0.1  # weights.reproj ends at this fraction of itself
    coarse_iso: float = 1.0  # weights.coarse_iso ends at this fraction of itself
    dense_iso: float = 1.0  # weights.dense_iso ends at this fraction of itself
    rigid: float = 1.0  # weights.rigid ends at this fraction of itself
    anchor: float = 1.0  # weights.anchor ends at this fraction of itself
    silhouette: float = 1.0  # weights.silhouette ends at this fraction of itself
    temporal: float = 1.0  # weights.temporal ends at this fraction of itself


@dataclass(frozen=True, kw_only=True)
class DMPOptions:
    """Motion variant ``dmp``: the Deep Motion Prior U-Net (drops_core.motion.unet)."""

    num_freqs: int = 4  # frequencies of the time encoding gamma(t)
    enc: tuple[int, ...] = (16, 32, 128, 128)  # channels of the encoder levels
    skip: int = 4  # channels of each skip connection
    negative_slope: float = 0.2  # LeakyReLU slope
    time_film: bool = True  # FiLM time conditioning after each BatchNorm (false: the paper-literal network)


@dataclass(frozen=True, kw_only=True)
class MLPOptions:
    """Motion variant ``mlp``: a per-Gaussian MLP on (PE(position), gamma(t)) (drops_core.motion.mlp)."""

    hidden: int = 256  # width of the hidden layers
    depth: int = 4  # hidden layers
    pos_freqs: int = 6  # NeRF frequencies of the position encoding
    num_freqs: int = 4  # frequencies of the time encoding gamma(t)
    chunk: int | None = None  # Gaussians per forward pass (null: all at once)


@dataclass(frozen=True, kw_only=True)
class DirectOptions:
    """Motion variant ``direct``: free per-Gaussian, per-frame motion (drops_core.motion.direct); no options."""


@dataclass(frozen=True, kw_only=True)
class ModelOptions:
    """The options of each motion variant; the fit uses those of ``motion``."""

    dmp: DMPOptions = field(default_factory=DMPOptions)  # the Deep Motion Prior
    mlp: MLPOptions = field(default_factory=MLPOptions)  # the MLP ablation
    direct: DirectOptions = field(default_factory=DirectOptions)  # the direct ablation


@dataclass(frozen=True, kw_only=True)
class Params:
    motion: str  # motion model: dmp | mlp | direct (the paper's ablations)
    iterations: int  # photometric fit steps, one video frame each
    lr: float  # Adam learning rate of the fit
    lr_final_factor: float  # the learning rate decays to lr * this over the fit (cosine); 1 = constant
    warm_start: Literal["tracks", False]  # first fit the model to the rigid motion of the lifted 2D tracks
    checkpoint_every: int  # steps between resumable checkpoints (a multiple of reference_refresh)
    anneal: Anneal = field(default_factory=Anneal)  # loss weight schedules
    weights: LossWeights = field(default_factory=LossWeights)  # loss weights
    model: ModelOptions = field(default_factory=ModelOptions)  # options of each motion variant
    seed: int = 0  # network init, de-duplication set and frame sampling
    warm_iterations: int = 300  # regression steps of the warm start (no rendering)
    warm_lr: float = 0.005  # Adam learning rate of the warm start (decays to a tenth, cosine)
    warm_k: int = 32  # lifted tracks per Gaussian in the warm-start Procrustes
    warm_robust: float = 0.01  # its robust residual scale, in box diagonals
    warm_rotation_prior: float = 1.0  # its pull of noisy local rotations towards the identity (method notes)
    depth_edge_footprints: float | None = 6.0  # drop video depth at jumps over this many pixel footprints (null: keep)
    beta: float = 2000.0  # dense-isometry falloff exp(-beta d^2), d in box diagonals
    dense_k: int = 200  # neighbours of each Gaussian in the dense isometry
    coarse_fraction: float = 0.01  # fraction of the Gaussians in the coarse set (coarse isometry, rigidity)
    coarse_min_points: int = 64  # at least this many Gaussians in the coarse set
    coarse_k_fraction: float = 0.01  # neighbours of a coarse anchor, as a fraction of the coarse set
    coarse_min_k: int = 1  # at least this many neighbours
    track_scale: float | Literal["image"] = 1.0  # track errors in pixels / this (1: the paper); image: max(H, W)
    reference_refresh: int = 10  # steps between recomputing the detached query-frame poses of the track losses
    # frames the fit draws: uniform (every frame, every step) | curriculum (frames admitted in order over the first
    # curriculum_fraction of the fit, each step drawn uniformly among those admitted, so earlier ones are replayed)
    frame_schedule: Literal["uniform", "curriculum"] = "uniform"
    curriculum_fraction: float = 0.5  # frame_schedule curriculum: the share of the fit over which frames are admitted
    opacity: float = OPACITY  # the fixed canonical opacity (paper: 0.98) where the grids carry none of their own
    fit_splats: Literal["canonical", "nominal"] = "canonical"  # splats the fit renders: as refined | D/f·0.95, 0.98
    export_dedup_set: int = 0  # the fixed de-duplication set of the exports and the evaluation
    backend: str = "auto"  # rasteriser: auto (CUDA: gsplat; CPU: cpp where built, else torch) | cpp | torch | gsplat

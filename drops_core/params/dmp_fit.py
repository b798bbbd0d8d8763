"""Params of stage ``dmp_fit`` (stages/dmp_fit.py): the motion fit, its loss weights and schedules, the warm start
from the lifted 2D tracks and the options of each motion variant. "Box diagonal" is the canonical bbox diagonal, the
unit of the fit's lengths (drops_core.motion.trainer)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from drops_core.bounds import Count, Iterations, Positive, PositiveCount, Rate, Seed, Steps, UnitInterval
from drops_core.splats import OPACITY


@dataclass(frozen=True, kw_only=True)
class LossWeights:
    """The weight of each loss term (paper Appendix "Hyperparameters", plus drops' anchor); 0 disables a term."""

    l1: Rate = 1.0  # photometric L1
    ssim: Rate = 0.25  # photometric 1 - SSIM
    track: Rate = 1.0  # 2D track error of the query points, rendered at their query frame
    depth: Rate = 100.0  # rendered against video depth (metres)
    reproj: Rate = 100.0  # video depth at the tracked pixel against the tracked point's depth
    coarse_iso: Rate = 10.0  # coarse isometry (DINO-weighted neighbours of a 1 % subset)
    dense_iso: Rate = 1.0  # dense isometry (every Gaussian, exp(-beta d^2) weights)
    rigid: Rate = 10.0  # rigidity: neighbouring rotations alike
    anchor: Rate = 100.0  # drops' tie of the frame-0 pose to the canonical model (not in the paper)
    silhouette: Rate = 0.0  # |rendered alpha - GT mask|, mean over the image (not in the paper; 0 = off)
    temporal: Rate = 0.0  # frame t's positions against the mean of frames t-1, t+1 (box diagonals; 0 = off)


@dataclass(frozen=True, kw_only=True)
class Anneal:
    """The factor each loss weight decays to over the fit (cosine, by step); 1 = constant."""

    l1: Rate = 1.0  # weights.l1 ends at this fraction of itself
    ssim: Rate = 1.0  # weights.ssim ends at this fraction of itself
    track: Rate = 0.1  # weights.track ends at this fraction of itself
    depth: Rate = 1.0  # weights.depth ends at this fraction of itself
    reproj: Rate = 0.1  # weights.reproj ends at this fraction of itself
    coarse_iso: Rate = 1.0  # weights.coarse_iso ends at this fraction of itself
    dense_iso: Rate = 1.0  # weights.dense_iso ends at this fraction of itself
    rigid: Rate = 1.0  # weights.rigid ends at this fraction of itself
    anchor: Rate = 1.0  # weights.anchor ends at this fraction of itself
    silhouette: Rate = 1.0  # weights.silhouette ends at this fraction of itself
    temporal: Rate = 1.0  # weights.temporal ends at this fraction of itself


@dataclass(frozen=True, kw_only=True)
class DMPOptions:
    """Motion variant ``dmp``: the Deep Motion Prior U-Net (drops_core.motion.unet)."""

    num_freqs: Count = 4  # frequencies of the time encoding gamma(t)
    enc: tuple[PositiveCount, ...] = (16, 32, 128, 128)  # channels of the encoder levels
    skip: Count = 4  # channels of each skip connection
    negative_slope: Rate = 0.2  # LeakyReLU slope
    time_film: bool = True  # FiLM time conditioning after each BatchNorm (false: the paper-literal network)


@dataclass(frozen=True, kw_only=True)
class MLPOptions:
    """Motion variant ``mlp``: a per-Gaussian MLP on (PE(position), gamma(t)) (drops_core.motion.mlp)."""

    hidden: PositiveCount = 256  # width of the hidden layers
    depth: PositiveCount = 4  # hidden layers
    pos_freqs: Count = 6  # NeRF frequencies of the position encoding
    num_freqs: Count = 4  # frequencies of the time encoding gamma(t)
    chunk: PositiveCount | None = None  # Gaussians per forward pass (null: all at once)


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
    iterations: Iterations  # photometric fit steps, one video frame each
    lr: Positive  # Adam learning rate of the fit
    lr_final_factor: Positive  # the learning rate decays to lr * this over the fit (cosine); 1 = constant
    warm_start: Literal["tracks", False]  # first fit the model to the rigid motion of the lifted 2D tracks
    checkpoint_every: Iterations  # steps between resumable checkpoints (a multiple of reference_refresh)
    anneal: Anneal = field(default_factory=Anneal)  # loss weight schedules
    weights: LossWeights = field(default_factory=LossWeights)  # loss weights
    model: ModelOptions = field(default_factory=ModelOptions)  # options of each motion variant
    seed: Seed = 0  # network init, de-duplication set and frame sampling
    warm_iterations: Steps = 300  # regression steps of the warm start (no rendering)
    warm_lr: Rate = 0.005  # Adam learning rate of the warm start (decays to a tenth, cosine)
    warm_k: PositiveCount = 32  # lifted tracks per Gaussian in the warm-start Procrustes
    warm_robust: Positive = 0.01  # its robust residual scale, in box diagonals
    warm_rotation_prior: Rate = 1.0  # its pull of noisy local rotations towards the identity (method notes)
    # drop video depth at jumps over this many pixel footprints (null: keep)
    depth_edge_footprints: Positive | None = 6.0
    beta: Rate = 2000.0  # dense-isometry falloff exp(-beta d^2), d in box diagonals
    dense_k: PositiveCount = 200  # neighbours of each Gaussian in the dense isometry
    coarse_fraction: UnitInterval = 0.01  # fraction of the Gaussians in the coarse set (coarse isometry, rigidity)
    coarse_min_points: PositiveCount = 64  # at least this many Gaussians in the coarse set
    coarse_k_fraction: UnitInterval = 0.01  # neighbours of a coarse anchor, as a fraction of the coarse set
    coarse_min_k: PositiveCount = 1  # at least this many neighbours
    track_scale: Positive | Literal["image"] = 1.0  # track errors in pixels / this (1: the paper); image: max(H, W)
    reference_refresh: Iterations = 10  # steps between recomputing the detached query-frame poses of the track losses
    # frames the fit draws: uniform (every frame, every step) | curriculum (frames admitted in order over the first
    # curriculum_fraction of the fit, each step drawn uniformly among those admitted, so earlier ones are replayed)
    frame_schedule: Literal["uniform", "curriculum"] = "uniform"
    curriculum_fraction: UnitInterval = 0.5  # frame_schedule curriculum: share of the fit admitting the frames
    opacity: UnitInterval = OPACITY  # the fixed canonical opacity (paper: 0.98) where the grids carry none of their own
    fit_splats: Literal["canonical", "nominal"] = "canonical"  # splats the fit renders: as refined | D/f·0.95, 0.98
    export_dedup_set: Count = 0  # the fixed de-duplication set of the exports and the evaluation
    backend: str = "auto"  # rasteriser: auto (CUDA: gsplat; CPU: cpp where built, else torch) | cpp | torch | gsplat

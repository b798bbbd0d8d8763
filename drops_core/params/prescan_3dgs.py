"""Params of stage ``prescan_3dgs`` (stages/prescan_3dgs.py). Learning rates, loss and densification follow 3DGS
(Kerbl et al. 2023); "extent" is the camera radius (drops_core.prescan.views.camera_extent)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from drops_core.bounds import Count, Fraction, Iterations, Positive, PositiveCount, Range, Rate, Seed, Steps, Threads


@dataclass(frozen=True, kw_only=True)
class Params:
    provider: str  # the pre-scan model: 3dgs (fit one) | ply (a trained 3DGS PLY at path, no fit)
    path: str | None  # provider ply: the trained 3DGS point_cloud.ply (INRIA layout)
    init: str  # initial Gaussians: auto (depth when every view has depth, else hull) | depth | hull
    init_points: PositiveCount  # number of initial Gaussians
    iterations: Iterations  # optimisation steps
    max_gaussians: Count  # densification budget on the number of Gaussians (0: unlimited)
    # init hull: voxels along the longest side of the hull's box
    hull_resolution: Annotated[int, Range(2, 4096, integer=True)] = 64
    hull_min_fraction: Fraction = 0.95  # init hull: a voxel stays if inside the mask in this fraction of its views
    batch_size: PositiveCount = 1  # views per iteration
    densify_from: Steps = 100  # first iteration of densification
    densify_until: Steps = 1500  # last iteration of densification (and of opacity resets)
    densify_every: Iterations = 100  # iterations between densifications
    opacity_reset_every: Steps = 1000  # iterations between opacity resets (0: never)
    grad_threshold: Rate = 0.0002  # clone / split above this mean view-space gradient (NDC units)
    percent_dense: Rate = 0.01  # clone if the largest scale is at most this × extent, else split
    min_opacity: Fraction = 0.005  # prune below this opacity
    max_world_scale: Positive = 0.1  # after the first opacity reset prune scales above this × extent
    max_screen_fraction: Rate = 0.15  # after the first reset also prune 3σ radii above this × max(W, H) px (0: off)
    lr_means: Rate = 0.00016  # position learning rate × extent, decays exponentially to lr_means_final × extent
    lr_means_final: Rate = 0.0000016  # final position learning rate × extent
    lr_scales: Rate = 0.005  # learning rate of the log-scales
    lr_quats: Rate = 0.001  # learning rate of the rotations
    lr_opacity: Rate = 0.05  # learning rate of the opacity logits
    lr_colors: Rate = 0.0025  # learning rate of the SH DC colour coefficients
    lr_fg: Rate = 0.025  # learning rate of the foreground logits
    ssim_weight: Fraction = 0.2  # λ of the RGB loss (1 − λ) L1 + λ (1 − SSIM)
    fg_weight: Rate = 0.1  # weight of the BCE between the rendered foreground and the masks
    holdout_every: Count = 10  # every this-th pre-scan view (0, 10, 20, …) is held out for evaluation (0: none)
    seed: Seed = 0  # random seed of the initialisation and the view sampling
    torch_threads: Threads = 1  # intra-op threads during the fit (1: no spin-wait on shared cores; 0: torch's default)
    backend: str = "auto"  # rasteriser: auto (gsplat on CUDA, the C++ kernel on CPU) | cpp | torch | gsplat

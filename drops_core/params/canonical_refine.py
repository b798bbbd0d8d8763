"""Params of stage ``canonical_refine`` (stages/canonical_refine.py; the method in drops_core.canonical.refine,
.colors and .dedup)."""

from __future__ import annotations

from dataclasses import dataclass

from drops_core.bounds import Count, Fraction, Positive, PositiveCount, Rate, Steps, Threads


@dataclass(frozen=True, kw_only=True)
class Params:
    iterations: Steps  # photometric refinement steps (Adam)
    batch_views: PositiveCount  # training pre-scan views rendered per refinement step
    lr_depth: Rate  # Adam step on the log-depth offset (depth D0 · exp(offset): a relative step)
    lr_color: Rate  # Adam step on the grid colours
    # lr_scale / lr_opacity > 0: a sharper canonical model, but a worse motion fit on the demo (method notes, issue 20)
    lr_scale: Rate  # Adam step on the per-Gaussian log-scale offset; 0: fixed scale D / f · 0.95 (the paper's)
    lr_opacity: Rate  # Adam step on the per-Gaussian opacity logit; 0: fixed opacity 0.98 (the paper's)
    lr_final_factor: Positive = 0.5  # every learning rate decays exponentially to this fraction of its start
    scale_range: tuple[Positive, Positive] = (0.5, 1.5)  # lr_scale > 0: refined scales stay within these × D / f · 0.95
    opacity_border: Count | None = None  # lr_opacity > 0: only mask pixels this close (px) to its edge (null: all)
    ssim_weight: Rate = 0.25  # weight of the (1 − SSIM) term of the photometric loss
    tv_weight: Rate = 0.01  # weight of the total variation of the log-depth and colour grids
    refine_dedup: bool = True  # refinement steps and colour solves render one de-duplication set per view batch
    ls_iterations: Steps = 0  # CG iterations of a least-squares colour solve before the refinement (0: none)
    ls_final_iterations: Steps = 8  # CG iterations of the least-squares colour solve for the final masks (0: none)
    ls_weights: str = "mask"  # pixels the colour solves fit: mask (the pre-scan mask's) | all
    oracle_iterations: Steps = 10  # CG iterations of the colour fit on the held-out views (a PSNR ceiling; 0: none)
    dedup_transmittance: Fraction = 0.1  # de-duplication: covered where the placed Gaussians leave less than this
    dedup_depth_tau: Positive = 0.05  # de-duplication: the same surface within this fraction of the depth (paper 0.01)
    # de-duplication: that band in pixel footprints D / f instead (null: off)
    dedup_depth_tau_px: Positive | None = None
    dedup_depth_test: str = "band"  # de-duplication depth test: band (per depth band) | expected (the literal rule)
    torch_threads: Threads = 1  # intra-op threads (1: no spin-wait on shared cores; 0: torch's default)

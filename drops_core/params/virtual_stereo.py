"""Params of stage ``virtual_stereo`` (stages/virtual_stereo.py). Lengths are fractions of the foreground box's
diagonal."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from drops_core.bounds import Fraction, Pixels, Positive, PositiveCount, Range, Rate, Threads


@dataclass(frozen=True, kw_only=True)
class Params:
    num_views: Annotated[int, Range(1, 1000, integer=True)]  # virtual stereo pairs around the foreground box
    placement: str  # where they look from: faces (box faces, ≤ 6) | corners (box corners, ≤ 8) | fibonacci (any number)
    resolution: Pixels  # width and height of each virtual view, pixels
    provider: str  # depth of the views: render (the Gaussians' depth) | sgbm | foundationstereo
    checkpoint: str | None  # FoundationStereo checkpoint (provider foundationstereo)
    baseline: Positive = 0.1  # stereo baseline
    render_depth: str = "median"  # provider render: median | expected (alpha-normalised mean) depth per ray
    fg_threshold: Fraction = 0.5  # pre-scan Gaussians with foreground probability above this are the object
    margin: Rate = 0.05  # the cameras frame the box grown by this
    distance: Positive = 1.0  # camera distance from the box surface
    alpha_threshold: Fraction = 0.5  # rendered alpha above this is in the view's mask
    # robust box: ignore this quantile of foreground means on each side
    bbox_quantile: Annotated[float, Range(0, 0.5)] = 0.0
    sgbm_block: Annotated[int, Range(1, 255, integer=True)] = 5  # provider sgbm: OpenCV SGBM block size, pixels
    dino_checkpoint: str | None = None  # DINOv2 weights for the per-pixel features (none: feature weights 1)
    dino_hub_dir: str | None = None  # a local torch.hub folder holding the DINOv2 code
    feature_dim: PositiveCount = 32  # PCA dimension of the DINO features
    torch_threads: Threads = 1  # intra-op threads (1: no spin-wait on shared cores; 0: torch's default)

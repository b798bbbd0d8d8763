"""Params of stage ``cameras`` (stages/cameras.py): intrinsics and poses from the scene or pycolmap SfM."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from drops_core.bounds import PositiveCount, Range, Scale, Threads


@dataclass(frozen=True, kw_only=True)
class Params:
    provider: str  # scene | colmap (pycolmap SfM on the pre-scan and video images) | auto (= scene)
    # provider colmap: enlarge images this many times before SIFT (helps small images)
    upsample: Annotated[int, Range(1, 16, integer=True)]
    threads: Threads  # provider colmap: threads of feature extraction, matching and mapping
    scale: Scale | None  # provider colmap: metres per SfM unit (e.g. from a known length); null: scale_from decides
    mapper: str = "global"  # provider colmap: global (GLOMAP) | incremental (COLMAP)
    max_features: PositiveCount = 4096  # provider colmap: SIFT features per image
    # provider colmap: fewest 2D-3D inliers that register an image (twice that start a model)
    min_inliers: PositiveCount = 20
    scale_from: str = "depth"  # provider colmap without scale: depth | auto (the scene's depth maps) | none
    align_to_scene: bool = False  # provider colmap: move the result into the scene's frame (evaluation only)

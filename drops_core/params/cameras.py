"""Params of stage ``cameras`` (stages/cameras.py): intrinsics and poses from the scene or pycolmap SfM."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, kw_only=True)
class Params:
    provider: str  # scene | colmap (pycolmap SfM on the pre-scan and video images) | auto (= scene)
    upsample: int  # provider colmap: enlarge images this many times before SIFT (helps small images)
    threads: int  # provider colmap: threads of feature extraction, matching and mapping
    scale: float | None  # provider colmap: metres per SfM unit (e.g. from a known length); null: scale_from decides
    mapper: str = "global"  # provider colmap: global (GLOMAP) | incremental (COLMAP)
    max_features: int = 4096  # provider colmap: SIFT features per image
    min_inliers: int = 20  # provider colmap: fewest 2D-3D inliers that register an image (twice that start a model)
    scale_from: str = "depth"  # provider colmap without scale: depth | auto (the scene's depth maps) | none
    align_to_scene: bool = False  # provider colmap: move the result into the scene's frame (evaluation only)

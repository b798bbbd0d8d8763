"""Pre-scan views as plain arrays, the hold-out split and the scene extent.

Conventions: OpenCV pinhole cameras (:class:`drops_core.cameras.Camera`, world-to-camera 4×4), metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drops_core.cameras import Camera


@dataclass
class PrescanView:
    """One pre-scan image: ``image`` [H, W, 3] float32 in [0, 1], ``mask`` [H, W] float32 in [0, 1] (foreground
    probability), ``depth`` [H, W] float32 metric z (0 = invalid) or None. ``key`` identifies the row
    (split, frame, view)."""

    camera: Camera
    image: np.ndarray
    mask: np.ndarray
    depth: np.ndarray | None = None
    key: tuple = ()


def split_holdout(views: list, every: int) -> tuple[list, list, list[int]]:
    """Every ``every``-th view (indices 0, every, 2·every, … of the given order) is held out for evaluation.

    Returns (train views, held-out views, held-out indices). ``every <= 0`` holds out nothing."""
    held_idx = list(range(0, len(views), every)) if every > 0 else []
    held = set(held_idx)
    return [v for i, v in enumerate(views) if i not in held], [views[i] for i in held_idx], held_idx


def camera_extent(cameras: list[Camera]) -> tuple[np.ndarray, float]:
    """(centre [3], radius) of the camera centres as in 3DGS (``getNerfppNorm``: 1.1 × the largest distance from
    their mean). Falls back to a tenth of the median camera–look-at distance when the cameras nearly coincide."""
    centres = np.stack([c.center for c in cameras])
    mean = centres.mean(0)
    radius = 1.1 * float(np.linalg.norm(centres - mean, axis=1).max())
    target, _ = look_at_point(cameras)
    dist = float(np.median(np.linalg.norm(centres - target, axis=1)))
    return mean, max(radius, 0.1 * dist, 1e-6)


def look_at_point(cameras: list[Camera]) -> tuple[np.ndarray, bool]:
    """The point nearest (least squares) to every optical axis, and whether that was well conditioned. Falls back
    to the point one median camera distance ahead of the mean camera."""
    centres = np.stack([c.center for c in cameras])  # [V, 3]
    dirs = np.stack([c.c2w[:3, 2] for c in cameras])  # [V, 3] optical axes (camera +z) in world
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    P = np.eye(3)[None] - dirs[:, :, None] * dirs[:, None, :]  # [V, 3, 3] projectors orthogonal to each axis
    A = P.sum(0)
    b = np.einsum("vij,vj->i", P, centres)
    w = np.linalg.eigvalsh(A)
    if len(cameras) >= 2 and w[0] > 1e-3 * w[-1]:
        p = np.linalg.solve(A, b)
        # a solution behind the cameras is no look-at point
        if np.median(np.einsum("vi,vi->v", p[None] - centres, dirs)) > 0:
            return p, True
    spread = np.linalg.norm(centres - centres.mean(0), axis=1).max()
    return centres.mean(0) + dirs.mean(0) / max(np.linalg.norm(dirs.mean(0)), 1e-9) * max(spread, 1.0), False

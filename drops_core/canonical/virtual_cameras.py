"""The foreground bounding box and the virtual cameras looking inward at it.

Conventions: world metres; the box is a :class:`drops_core.geometry.BBox`; cameras are
:class:`drops_core.cameras.Camera` (OpenCV axes, the centre of the top-left pixel at (0, 0), world-to-camera). Every
length is relative to the box diagonal, so scenes of any size work.

Placements: ``faces`` (one camera per box face, the paper's Sec. 3.1; up to 6), ``corners`` (one per box corner
direction; up to 8) and ``fibonacci`` (any count, evenly spread over the sphere). ``num_views`` takes the first
``num_views`` directions of the placement.
"""

from __future__ import annotations

import numpy as np

from drops_core.cameras import Camera, look_at
from drops_core.geometry import BBox

PLACEMENTS = ("faces", "corners", "fibonacci")


def foreground_bbox(means: np.ndarray, fg: np.ndarray, threshold: float, quantile: float) -> BBox:
    """Box of the Gaussians with ``fg > threshold`` (``means`` [N, 3], ``fg`` [N]). ``quantile`` > 0 trims that
    fraction of outliers (floaters) per axis and side."""
    p = np.asarray(means, np.float64)[np.asarray(fg) > threshold]
    if len(p) == 0:
        raise ValueError(f"no foreground Gaussians (fg > {threshold}) to build the bounding box from")
    lo, hi = np.quantile(p, [quantile, 1.0 - quantile], axis=0) if quantile > 0 else (p.min(0), p.max(0))
    return BBox(tuple(lo), tuple(hi))


def placement_directions(placement: str, num_views: int) -> np.ndarray:
    """Unit directions [V, 3] from the box centre to each camera."""
    if placement == "faces":
        dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], np.float64)
    elif placement == "corners":
        dirs = np.array([[i, j, k] for k in (1, -1) for j in (1, -1) for i in (1, -1)], np.float64) / np.sqrt(3)
    elif placement == "fibonacci":
        i = np.arange(num_views) + 0.5
        z = 1.0 - 2.0 * i / num_views
        r = np.sqrt(np.clip(1 - z * z, 0, None))
        phi = i * np.pi * (3.0 - np.sqrt(5.0))
        dirs = np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)
    else:
        raise ValueError(f"unknown placement {placement!r}; expected one of {PLACEMENTS}")
    if not 1 <= num_views <= len(dirs):
        raise ValueError(f"placement {placement!r} has {len(dirs)} cameras; num_views={num_views} is out of range")
    return dirs[:num_views]


def _up_for(direction: np.ndarray) -> np.ndarray:
    """World +z as image-up, or +y for cameras looking (almost) along z."""
    return np.array([0.0, 1.0, 0.0]) if abs(direction[2]) > 0.99 else np.array([0.0, 0.0, 1.0])


def inward_cameras(
    box: BBox,
    num_views: int,
    placement: str,
    resolution: int,
    distance: float,
    points: np.ndarray | None = None,
    margin: float = 0.0,
) -> list[Camera]:
    """Square ``resolution``² cameras at ``centre + distance·diagonal·dir`` (the first ``num_views`` directions of
    ``placement``) looking at the box centre. The focal length is the largest that keeps every box corner inside
    the image or, with ``points`` [N, 3] given (the foreground Gaussian centres), every point inside the image
    shrunk by ``margin`` (a fraction of its half-size) on each side, so the object (not its box) fills the view."""
    dirs = placement_directions(placement, num_views)
    c, diag = box.centre, box.diagonal
    if distance * diag <= 0.5 * diag:
        raise ValueError("distance must exceed 0.5 (the camera would be inside the box)")
    half = (resolution - 1) / 2.0
    cams = []
    for d in dirs:
        w2c = look_at(c + distance * diag * d, c, _up_for(d))
        pts = box.corners() if points is None else np.asarray(points, np.float64)
        pc = pts @ w2c[:3, :3].T + w2c[:3, 3]  # [N, 3] camera space
        tan = np.abs(pc[:, :2] / pc[:, 2:3]).max()
        f = half / tan * (1.0 if points is None else 1.0 - margin)
        cams.append(Camera(f, f, half, half, w2c, resolution, resolution))
    return cams


def stereo_right(left: Camera, baseline: float) -> Camera:
    """The rectified right camera: same K and rotation, centre moved ``baseline`` metres along the left camera's +x.
    A point at depth z then has disparity u_left − u_right = fx·baseline / z."""
    w2c = left.w2c.copy()
    w2c[0, 3] -= baseline
    return Camera(left.fx, left.fy, left.cx, left.cy, w2c, left.width, left.height)

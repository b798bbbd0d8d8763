"""Pinhole camera helpers (OpenCV convention: x right, y down, z forward; the centre of the top-left pixel is
(0, 0); extrinsics are world-to-camera 4×4 matrices; units are metres). Work on numpy or torch alike where noted."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Camera:
    """One pinhole camera: intrinsics in pixels, world-to-camera extrinsics, image size."""

    fx: float
    fy: float
    cx: float
    cy: float
    w2c: np.ndarray  # [4, 4] float64, world-to-camera
    width: int
    height: int

    @classmethod
    def from_row(cls, row) -> Camera:
        """The camera of one row of a camera table (columns fx, fy, cx, cy, w2c as 16 row-major values, width,
        height: the scene's cameras.parquet, the cameras artifact, views.parquet)."""
        return cls(
            float(row["fx"]),
            float(row["fy"]),
            float(row["cx"]),
            float(row["cy"]),
            np.asarray(row["w2c"], dtype=np.float64).reshape(4, 4),
            int(row["width"]),
            int(row["height"]),
        )

    @property
    def K(self) -> np.ndarray:  # [3, 3]
        return intrinsics_matrix(self.fx, self.fy, self.cx, self.cy)

    @property
    def c2w(self) -> np.ndarray:  # [4, 4]
        return invert_rigid(self.w2c)

    @property
    def center(self) -> np.ndarray:  # [3] camera centre in world coordinates
        return self.c2w[:3, 3]

    def scaled(self, factor: float) -> Camera:
        """The same camera for an image resized by ``factor`` (pixel-centre convention kept)."""
        w, h = int(round(self.width * factor)), int(round(self.height * factor))
        sx, sy = w / self.width, h / self.height
        return Camera(
            self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5, self.w2c, w, h
        )


def intrinsics_matrix(fx, fy, cx, cy) -> np.ndarray:
    """[3, 3] pinhole matrix."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)


def invert_rigid(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4×4 transform ([..., 4, 4])."""
    R = T[..., :3, :3]
    t = T[..., :3, 3:]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3:] = -Rt @ t
    out[..., 3, 3] = 1.0
    return out


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """World-to-camera 4×4 for a camera at ``eye`` looking at ``target`` (OpenCV axes; image 'up' ≈ world ``up``)."""
    eye = np.asarray(eye, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-8:  # looking along up: pick any perpendicular
        x = np.cross(z, np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=0)  # rows: camera axes in world
    w2c = np.eye(4)
    w2c[:3, :3] = R
    w2c[:3, 3] = -R @ eye
    return w2c


def project(points_world: np.ndarray, K: np.ndarray, w2c: np.ndarray):
    """Project world points [N, 3] → (pixels [N, 2], camera z [N])."""
    pc = points_world @ w2c[:3, :3].T + w2c[:3, 3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (pc[:, :2] / z[:, None]) * np.array([K[0, 0], K[1, 1]]) + np.array([K[0, 2], K[1, 2]])
    return uv, z


def pixel_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Camera-space rays at unit depth (z = 1) for every pixel centre: [H, W, 3]."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    x = (u - K[0, 2]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def backproject_depth(depth: np.ndarray, K: np.ndarray, w2c: np.ndarray, mask: np.ndarray | None = None):
    """World points [M, 3] of pixels with depth > 0 (and mask), plus their (row, col) indices [M, 2].

    ``depth`` is z along the optical axis in metres, [H, W].
    """
    h, w = depth.shape
    valid = depth > 0
    if mask is not None:
        valid &= mask
    rays = pixel_rays(K, w, h)
    pc = rays[valid] * depth[valid][:, None]
    c2w = invert_rigid(w2c)
    pw = pc @ c2w[:3, :3].T + c2w[:3, 3]
    rc = np.stack(np.nonzero(valid), axis=1)
    return pw, rc

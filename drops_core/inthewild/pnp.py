"""Pose from 2D–3D correspondences: lift render pixels to 3D with the render's depth, PnP + RANSAC, then
Levenberg–Marquardt refinement.

Conventions: OpenCV cameras (pixel centres at integer coordinates); a *pose* is a 4×4 rigid transform from mesh
(object) coordinates to the camera frame, ``x_cam = R X + t``; pixels (x, y).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from drops_core.cameras import Camera, invert_rigid


@dataclass
class PnPResult:
    pose: np.ndarray  # [4, 4] mesh → camera
    inliers: np.ndarray  # [N] bool
    errors_px: np.ndarray  # [N] reprojection error of every correspondence, pixels

    @property
    def num_inliers(self) -> int:
        return int(self.inliers.sum())

    @property
    def rms_px(self) -> float:
        e = self.errors_px[self.inliers]
        return float(np.sqrt(np.mean(e**2))) if len(e) else float("inf")

    @property
    def median_px(self) -> float:
        e = self.errors_px[self.inliers]
        return float(np.median(e)) if len(e) else float("inf")


def pose_from_rvec(rvec, tvec) -> np.ndarray:
    P = np.eye(4)
    P[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3))[0]
    P[:3, 3] = np.asarray(tvec, dtype=np.float64).reshape(3)
    return P


def lift_to_3d(xy: np.ndarray, depth: np.ndarray, camera: Camera, rel_tol: float = 0.02):
    """Pixels (x, y) [N, 2] of a render with metric-z ``depth`` [H, W] (0 = empty) → points [N, 3] in the frame
    that ``camera.w2c`` maps from, and valid [N] bool. Depth is bilinearly interpolated; a pixel whose four
    neighbours are not all on the surface or differ by more than ``rel_tol`` (a depth edge) is invalid."""
    h, w = depth.shape
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    x0 = np.floor(xy[:, 0]).astype(int)
    y0 = np.floor(xy[:, 1]).astype(int)
    inside = (x0 >= 0) & (y0 >= 0) & (x0 + 1 < w) & (y0 + 1 < h)
    x0c, y0c = np.clip(x0, 0, w - 2), np.clip(y0, 0, h - 2)
    d = np.stack([depth[y0c, x0c], depth[y0c, x0c + 1], depth[y0c + 1, x0c], depth[y0c + 1, x0c + 1]], 1)  # [N, 4]
    fx, fy = xy[:, 0] - x0c, xy[:, 1] - y0c
    wts = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], 1)
    z = (d * wts).sum(1)
    valid = inside & (d.min(1) > 0) & (d.max(1) - d.min(1) <= rel_tol * np.maximum(d.max(1), 1e-12))
    cam_pts = np.stack([(xy[:, 0] - camera.cx) / camera.fx * z, (xy[:, 1] - camera.cy) / camera.fy * z, z], 1)
    c2w = invert_rigid(np.asarray(camera.w2c, dtype=np.float64))
    return cam_pts @ c2w[:3, :3].T + c2w[:3, 3], valid


def reprojection_errors(pose: np.ndarray, X: np.ndarray, xy: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixel distance [N] between ``xy`` [N, 2] and the projection of mesh points ``X`` [N, 3] under ``pose``."""
    pc = X @ pose[:3, :3].T + pose[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = pc[:, :2] / pc[:, 2:3] * np.array([K[0, 0], K[1, 1]]) + np.array([K[0, 2], K[1, 2]])
    e = np.linalg.norm(uv - xy, axis=1)
    return np.where(pc[:, 2] > 0, e, np.inf)


def solve_pnp(
    X: np.ndarray,
    xy: np.ndarray,
    K: np.ndarray,
    guess: np.ndarray | None = None,
    ransac_px: float = 2.0,
    iterations: int = 5000,
    confidence: float = 0.9999,
) -> PnPResult | None:
    """Mesh pose from 2D–3D correspondences: ``cv2.solvePnPRansac`` (EPnP minimal solver, or the ``guess`` pose
    [4, 4] as a start), then ``cv2.solvePnPRefineLM`` on the inliers, twice (inliers re-selected in between).
    X [N, 3] mesh points, xy [N, 2] pixels, K [3, 3]. None with fewer than 6 correspondences or no solution."""
    X = np.ascontiguousarray(X, dtype=np.float64).reshape(-1, 3)
    xy = np.ascontiguousarray(xy, dtype=np.float64).reshape(-1, 2)
    if len(X) < 6:
        return None
    kw = dict(iterationsCount=iterations, reprojectionError=ransac_px, confidence=confidence, flags=cv2.SOLVEPNP_EPNP)
    if guess is not None:
        rv0 = cv2.Rodrigues(guess[:3, :3])[0]
        tv0 = guess[:3, 3].reshape(3, 1).copy()
        ok, rvec, tvec, inl = cv2.solvePnPRansac(
            X, xy, K, None, rv0, tv0, useExtrinsicGuess=True, **{**kw, "flags": cv2.SOLVEPNP_ITERATIVE}
        )
    else:
        ok, rvec, tvec, inl = cv2.solvePnPRansac(X, xy, K, None, **kw)
    if not ok or inl is None or len(inl) < 4:
        return None
    inliers = np.zeros(len(X), dtype=bool)
    inliers[inl.reshape(-1)] = True
    for _ in range(2):
        if inliers.sum() < 4:
            return None
        rvec, tvec = cv2.solvePnPRefineLM(
            X[inliers], xy[inliers], K, None, rvec, tvec, (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-10)
        )
        pose = pose_from_rvec(rvec, tvec)
        err = reprojection_errors(pose, X, xy, K)
        inliers = err < ransac_px
    return PnPResult(pose, inliers, err)

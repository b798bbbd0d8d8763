"""Metric depth from a calibrated stereo pair with OpenCV SGBM.

Cameras are :class:`~drops_core.cameras.Camera` (OpenCV pinholes, w2c 4×4, metres). Depth maps are [H, W] float32
z along the left camera's optical axis in metres, 0 = invalid.
"""

from __future__ import annotations

import cv2
import numpy as np

from drops_core.cameras import Camera


def sgbm_disparity(left_gray: np.ndarray, right_gray: np.ndarray, max_disparity: int = 64,
                   block: int = 5) -> np.ndarray:
    """Semi-global block matching on a rectified pair of [H, W] uint8 images → disparity [H, W] float32 in pixels
    (left view; ≤ 0 = invalid)."""
    nd = max(16, int(np.ceil(max_disparity / 16)) * 16)
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=nd, blockSize=block, P1=8 * block * block,
                                 P2=32 * block * block, disp12MaxDiff=1, uniquenessRatio=10, speckleWindowSize=50,
                                 speckleRange=2, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    return sgbm.compute(left_gray, right_gray).astype(np.float32) / 16.0


def stereo_depth(left: np.ndarray, right: np.ndarray, cam_l: Camera, cam_r: Camera, max_disparity: int = 64,
                 block: int = 5, disparity_fn=None) -> np.ndarray:
    """Depth [H, W] (metres, left view, 0 = invalid) from two [H, W, 3] uint8 images of calibrated cameras.

    The pair is rectified (cv2.stereoRectify), matched (SGBM, or ``disparity_fn(left_rect, right_rect)`` → disparity
    for a learned matcher), triangulated, and the points are z-buffered back into the original left camera."""
    h, w = left.shape[:2]
    rel = cam_r.w2c @ np.linalg.inv(cam_l.w2c)  # left-camera coords → right-camera coords
    R, T = rel[:3, :3].copy(), rel[:3, 3].reshape(3, 1).copy()
    dist = np.zeros(5)
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(cam_l.K, dist, cam_r.K, dist, (w, h), R, T, alpha=-1,
                                                flags=cv2.CALIB_ZERO_DISPARITY)
    m1 = cv2.initUndistortRectifyMap(cam_l.K, dist, R1, P1, (w, h), cv2.CV_32FC1)
    m2 = cv2.initUndistortRectifyMap(cam_r.K, dist, R2, P2, (w, h), cv2.CV_32FC1)
    lr = cv2.remap(left, *m1, cv2.INTER_LINEAR)
    rr = cv2.remap(right, *m2, cv2.INTER_LINEAR)
    if P2[0, 3] > 0:  # right camera is to the rectified left: swap roles so disparities are positive
        raise ValueError("stereo pair is ordered right-left; pass the left camera first")
    if disparity_fn is None:
        disp = sgbm_disparity(cv2.cvtColor(lr, cv2.COLOR_RGB2GRAY), cv2.cvtColor(rr, cv2.COLOR_RGB2GRAY),
                              max_disparity, block)
    else:
        disp = np.asarray(disparity_fn(lr, rr), np.float32)
    valid = disp > 0.5
    pts = cv2.reprojectImageTo3D(disp, Q)[valid]  # [M, 3] in the rectified left frame
    pts = pts @ R1  # rectified → original left camera (x_rect = R1 x)
    depth = np.zeros((h, w), np.float32)
    z = pts[:, 2]
    keep = z > 0
    pts, z = pts[keep], z[keep]
    u = np.round(pts[:, 0] / z * cam_l.fx + cam_l.cx).astype(np.int64)
    v = np.round(pts[:, 1] / z * cam_l.fy + cam_l.cy).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    u, v, z = u[inside], v[inside], z[inside]
    order = np.argsort(-z)  # far first, so the nearest point wins
    depth[v[order], u[order]] = z[order]
    return depth

"""Metric video depth: the ``depth`` stage's providers (:data:`DEPTH`) and depth from a calibrated stereo pair with
OpenCV SGBM (or a learned matcher).

Cameras are :class:`~drops_core.cameras.Camera` (OpenCV pinholes, w2c 4×4, metres). Depth maps are [H, W] float32
z along the left camera's optical axis in metres, 0 = invalid.
"""

from __future__ import annotations

import cv2
import numpy as np

from drops_core.cameras import Camera
from drops_core.errors import InputError
from drops_core.params.depth import Params as DepthParams
from drops_core.registry import Registry

SGBM_BLOCK = 5  # SGBM block size, pixels

DEPTH = Registry("depth")


def sgbm_disparity(
    left_gray: np.ndarray, right_gray: np.ndarray, max_disparity: int, block: int = SGBM_BLOCK
) -> np.ndarray:
    """Semi-global block matching on a rectified pair of [H, W] uint8 images → disparity [H, W] float32 in pixels
    (left view; ≤ 0 = invalid)."""
    nd = max(16, int(np.ceil(max_disparity / 16)) * 16)
    sgbm = cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=nd,
        blockSize=block,
        P1=8 * block * block,
        P2=32 * block * block,
        disp12MaxDiff=1,
        uniquenessRatio=10,
        speckleWindowSize=50,
        speckleRange=2,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    return sgbm.compute(left_gray, right_gray).astype(np.float32) / 16.0


def stereo_depth(
    left: np.ndarray,
    right: np.ndarray,
    cam_l: Camera,
    cam_r: Camera,
    max_disparity: int,
    block: int = SGBM_BLOCK,
    disparity_fn=None,
) -> np.ndarray:
    """Depth [H, W] (metres, left view, 0 = invalid) from two [H, W, 3] uint8 images of calibrated cameras.

    The pair is rectified (cv2.stereoRectify), matched (SGBM, or ``disparity_fn(left_rect, right_rect)`` → disparity
    for a learned matcher), triangulated, and the points are z-buffered back into the original left camera."""
    h, w = left.shape[:2]
    rel = cam_r.w2c @ np.linalg.inv(cam_l.w2c)  # left-camera coords → right-camera coords
    R, T = rel[:3, :3].copy(), rel[:3, 3].reshape(3, 1).copy()
    dist = np.zeros(5)
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
        cam_l.K, dist, cam_r.K, dist, (w, h), R, T, alpha=-1, flags=cv2.CALIB_ZERO_DISPARITY
    )
    m1 = cv2.initUndistortRectifyMap(cam_l.K, dist, R1, P1, (w, h), cv2.CV_32FC1)
    m2 = cv2.initUndistortRectifyMap(cam_r.K, dist, R2, P2, (w, h), cv2.CV_32FC1)
    lr = cv2.remap(left, *m1, cv2.INTER_LINEAR)
    rr = cv2.remap(right, *m2, cv2.INTER_LINEAR)
    if P2[0, 3] > 0:  # right camera is to the rectified left: swap roles so disparities are positive
        raise ValueError("stereo pair is ordered right-left; pass the left camera first")
    if disparity_fn is None:
        disp = sgbm_disparity(
            cv2.cvtColor(lr, cv2.COLOR_RGB2GRAY), cv2.cvtColor(rr, cv2.COLOR_RGB2GRAY), max_disparity, block
        )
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


# --- providers of the depth stage: (video views, stereo pairs, Params, device, log) → (provider used, depth of
# frame t as a function of t, or None for no depth) ----------------------------------------------------------------
def stereo_pairs(scene) -> dict:
    """{frame: (left view, right view)} of the video rows view 0 (left) and view 1 (right) of the same frame."""
    rows = {}
    for v in scene.split("video"):
        rows.setdefault(v.frame, {})[v.view] = v
    return {t: (r[0], r[1]) for t, r in rows.items() if 0 in r and 1 in r}


def _require_pairs(name: str, pairs: dict, num_frames: int) -> None:
    if len(pairs) < num_frames:
        raise InputError(
            f"depth provider '{name}' needs a stereo pair (video rows view 0 and view 1) for every "
            f"frame; the scene has {len(pairs)} of {num_frames}"
        )


def _pair_depth(pair, max_disparity: int, disparity_fn=None) -> np.ndarray:
    left, right = pair
    return stereo_depth(
        left.load_image(),
        right.load_image(),
        left.camera,
        right.camera,
        max_disparity=max_disparity,
        disparity_fn=disparity_fn,
    )


@DEPTH.register("scene")
def scene_depth(video, pairs, cfg: DepthParams, device, log):
    """The scene's depth maps (every video frame must have one)."""
    missing = sum(v.depth is None for v in video)
    if missing:
        raise InputError(
            "depth provider 'scene': the scene lacks depth for some video frames "
            f"({missing} of {len(video)}); use provider auto/stereo/none"
        )
    return "scene", lambda t: video[t].load_depth()


@DEPTH.register("stereo")
def sgbm_stereo_depth(video, pairs, cfg: DepthParams, device, log):
    """SGBM on the video's stereo pairs (disparities up to ``max_disparity``)."""
    _require_pairs("stereo", pairs, len(video))
    return "stereo", lambda t: _pair_depth(pairs[t], cfg.max_disparity)


@DEPTH.register("foundationstereo")
def foundationstereo_depth(video, pairs, cfg: DepthParams, device, log):
    """FoundationStereo (from ``checkpoint``) on the video's stereo pairs."""
    from drops_core.preprocess.adapters import foundationstereo_disparity, require_checkpoint

    _require_pairs("foundationstereo", pairs, len(video))
    require_checkpoint("foundationstereo", cfg.checkpoint)
    matcher = lambda left, right: foundationstereo_disparity(left, right, cfg.checkpoint, device)  # noqa: E731
    return "foundationstereo", lambda t: _pair_depth(pairs[t], cfg.max_disparity, matcher)


@DEPTH.register("none")
def no_depth(video, pairs, cfg: DepthParams, device, log):
    """No depth: the depth and reprojection losses are disabled downstream."""
    log.warning("depth: provider 'none': the depth and reprojection losses are DISABLED downstream")
    return "none", None


@DEPTH.register("auto")
def auto_depth(video, pairs, cfg: DepthParams, device, log):
    """``scene`` if every video frame has depth, else ``stereo`` if every frame has a stereo pair, else none (with a
    warning)."""
    if all(v.depth is not None for v in video):
        return scene_depth(video, pairs, cfg, device, log)
    if len(pairs) == len(video):
        return sgbm_stereo_depth(video, pairs, cfg, device, log)
    log.warning(
        "depth: the scene has neither video depth maps nor stereo pairs -> provider 'none': the "
        "depth and reprojection losses are DISABLED downstream"
    )
    return "none", None

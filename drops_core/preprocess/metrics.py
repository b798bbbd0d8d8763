"""Evaluation of preprocessing outputs against ground truth: 2D tracks, masks, cameras.

Pixels follow the OpenCV convention; cameras are world-to-camera 4×4 (metres).
"""

from __future__ import annotations

import numpy as np

from drops_core.cameras import invert_rigid, project
from drops_core.preprocess.masks import iou


def project_gt_tracks(xyz: np.ndarray, cameras) -> np.ndarray:
    """GT 3D tracks ``xyz`` [T, K, 3] (world, metres) projected into per-frame cameras (list of T
    :class:`~drops_core.cameras.Camera`) → [T, K, 2] pixels (NaN where xyz is NaN or behind the camera)."""
    out = np.full(xyz.shape[:2] + (2,), np.nan)
    for t, cam in enumerate(cameras):
        uv, z = project(xyz[t], cam.K, cam.w2c)
        uv[~(z > 0)] = np.nan
        out[t] = uv
    return out


def track_metrics(pred_xy, pred_vis, gt_xy, gt_vis, threshold_px: float = 3.0, skip_first: bool = True) -> dict:
    """Point-tracking figures. ``pred_xy``/``gt_xy`` [T, K, 2] pixels, ``pred_vis``/``gt_vis`` [T, K] bool.

    * ``median_px``: median end-point error over (frame, point) pairs visible in GT;
    * ``within_px``: fraction of those within ``threshold_px``;
    * ``visibility_accuracy``: fraction of all pairs whose predicted visibility equals GT's.
    Frame 0 (the query frame, trivially exact) is left out when ``skip_first``."""
    s = slice(1, None) if skip_first else slice(None)
    p, pv, g, gv = (np.asarray(a)[s] for a in (pred_xy, pred_vis, gt_xy, gt_vis))
    err = np.linalg.norm(p - g, axis=-1)  # [T, K]
    m = gv.astype(bool) & np.isfinite(err)
    e = err[m]
    return {
        "median_px": float(np.median(e)) if e.size else float("nan"),
        "mean_px": float(np.mean(e)) if e.size else float("nan"),
        f"within_{threshold_px:g}px": float((e <= threshold_px).mean()) if e.size else float("nan"),
        "visibility_accuracy": float((pv.astype(bool) == gv.astype(bool)).mean()),
        "pairs_visible": int(m.sum()),
        "pairs": int(gv.size),
    }


def mask_metrics(pred, gt) -> dict:
    """Mean / min IoU of paired masks (sequences of [H, W], > 0.5 = object)."""
    ious = np.array([iou(a, b) for a, b in zip(pred, gt)])
    return {"mean_iou": float(ious.mean()), "min_iou": float(ious.min()), "n": int(len(ious))}


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True):
    """Least-squares similarity dst ≈ s · R @ src + t for points [N, 3] (Umeyama 1991) → (s, R [3, 3], t [3])."""
    src, dst = np.asarray(src, np.float64), np.asarray(dst, np.float64)
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    var = (xs**2).sum() / len(src)
    s = float(np.trace(np.diag(D) @ S) / var) if with_scale and var > 0 else 1.0
    return s, R, mu_d - s * R @ mu_s


def apply_similarity_w2c(w2c: np.ndarray, s: float, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Re-express a world-to-camera 4×4 after the world moves by x' = s R x + t (camera scale follows)."""
    c2w = invert_rigid(w2c)
    out = np.eye(4)
    out[:3, :3] = R @ c2w[:3, :3]
    out[:3, 3] = s * R @ c2w[:3, 3] + t
    return invert_rigid(out)


def rotation_angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Geodesic angle between two rotations, degrees."""
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def camera_metrics(
    est_w2c: dict, gt_w2c: dict, rot_thresh_deg: float = 1.0, centre_thresh: float = 0.02, extent: float | None = None
) -> dict:
    """Pose accuracy of estimated cameras (``{key: w2c 4×4}``) against GT on their common keys, after the
    similarity (Umeyama on camera centres) that best aligns them. Centre errors are relative to the scene extent
    (default: the largest distance between GT centres). Images missing from ``est`` count as failures."""
    keys = [k for k in gt_w2c if k in est_w2c]
    ce = np.array([invert_rigid(est_w2c[k])[:3, 3] for k in keys])
    cg = np.array([invert_rigid(gt_w2c[k])[:3, 3] for k in keys])
    if len(keys) < 3:
        return {"registered": len(keys), "images": len(gt_w2c), "fraction_ok": 0.0}
    s, R, t = umeyama(ce, cg)
    if extent is None:
        extent = float(np.max(np.linalg.norm(cg[:, None] - cg[None], axis=2)))
    rot_err, cen_err = [], []
    for k, c_e, c_g in zip(keys, ce, cg):
        a = apply_similarity_w2c(est_w2c[k], s, R, t)
        rot_err.append(rotation_angle_deg(a[:3, :3], gt_w2c[k][:3, :3]))
        cen_err.append(float(np.linalg.norm(s * R @ c_e + t - c_g)) / extent)
    rot_err, cen_err = np.array(rot_err), np.array(cen_err)
    ok = (rot_err <= rot_thresh_deg) & (cen_err <= centre_thresh)
    return {
        "registered": len(keys),
        "images": len(gt_w2c),
        "scale": s,
        "extent": extent,
        "rot_err_median_deg": float(np.median(rot_err)),
        "rot_err_max_deg": float(rot_err.max()),
        "centre_err_median_rel": float(np.median(cen_err)),
        "centre_err_max_rel": float(cen_err.max()),
        "fraction_ok": float(ok.sum() / len(gt_w2c)),
    }

"""3D tracking metrics (the paper's protocol, "Tracking Evaluation Details"; metrics of Shape of Motion).

For each GT track, the query is its 3D position at its first defined frame (frame 0 for complete tracks); the
predicted track is the trajectory of the model Gaussian whose centre is nearest that query at that frame. Errors are
Euclidean distances in metres per (track, frame) cell where the GT is defined (not NaN):

* ``epe``: mean error; ``delta_0.05`` / ``delta_0.1``: fraction of cells with error < 0.05 m / < 0.1 m;
* ``*_all`` over all frames, occluded ones included (the paper's numbers); ``*_vis`` over the cells the GT marks
  visible (only when visibility is given).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

THRESHOLDS = (0.05, 0.1)


@dataclass
class TrackingResult:
    summary: dict  # {"epe_all", "delta_0.05_all", "delta_0.1_all", "epe_vis", ..., "num_tracks", "num_cells_all"}
    per_frame: dict  # columns: frame, epe_all, delta_0.05_all, delta_0.1_all, n_all (+ *_vis), numpy arrays [T]
    matched: np.ndarray  # [K] index of the Gaussian assigned to each GT track
    errors: np.ndarray  # [T, K] metres (NaN where the GT is missing)


def match_tracks(gt_xyz: np.ndarray, pred_means: np.ndarray, candidates: np.ndarray | None = None) -> np.ndarray:
    """For each GT track the Gaussian nearest its first defined GT position, at that frame.

    gt_xyz [T, K, 3] (NaN = missing), pred_means [T, N, 3]; ``candidates`` [N] bool restricts the search.
    Returns [K] int64 Gaussian indices (-1 for a track with no defined frame)."""
    T, K, _ = gt_xyz.shape
    defined = np.isfinite(gt_xyz).all(-1)  # [T, K]
    first = np.where(defined.any(0), defined.argmax(0), -1)  # [K]
    idx = np.arange(pred_means.shape[1]) if candidates is None else np.nonzero(candidates)[0]
    if len(idx) == 0:
        idx = np.arange(pred_means.shape[1])
    out = np.full(K, -1, dtype=np.int64)
    for t in np.unique(first[first >= 0]):
        ks = np.nonzero(first == t)[0]
        _, j = cKDTree(pred_means[t, idx]).query(gt_xyz[t, ks])
        out[ks] = idx[j]
    return out


def _stats(err: np.ndarray, sel: np.ndarray, suffix: str) -> dict:
    e = err[sel]
    n = int(e.size)
    d = {f"epe_{suffix}": float(e.mean()) if n else float("nan")}
    for th in THRESHOLDS:
        d[f"delta_{th}_{suffix}"] = float((e < th).mean()) if n else float("nan")
    d[f"num_cells_{suffix}"] = n
    return d


def tracking_metrics(
    gt_xyz: np.ndarray, gt_visible: np.ndarray | None, pred_means: np.ndarray, candidates: np.ndarray | None = None
) -> TrackingResult:
    """gt_xyz [T, K, 3] metres (NaN = missing), gt_visible [T, K] bool or None, pred_means [T', N, 3] with T' ≥ T
    (frames beyond the model's are missing). See the module docstring for the definitions."""
    gt_xyz = np.asarray(gt_xyz, np.float64)
    T = min(gt_xyz.shape[0], pred_means.shape[0])
    gt_xyz = gt_xyz[:T]
    pred = np.asarray(pred_means, np.float64)[:T]
    matched = match_tracks(gt_xyz, pred, candidates)
    ok = matched >= 0
    err = np.full(gt_xyz.shape[:2], np.nan)
    err[:, ok] = np.linalg.norm(pred[:, matched[ok]] - gt_xyz[:, ok], axis=-1)  # [T, K]
    defined = np.isfinite(err)
    summary = _stats(err, defined, "all")
    per_frame = {"frame": np.arange(T, dtype=np.int32)}
    sets = [("all", defined)]
    if gt_visible is not None:
        vis = defined & np.asarray(gt_visible, bool)[:T]
        summary.update(_stats(err, vis, "vis"))
        sets.append(("vis", vis))
    for name, sel in sets:
        rows = [_stats(err[t], sel[t], name) for t in range(T)]
        for k in rows[0] if rows else []:
            col = "n_" + name if k.startswith("num_cells") else k
            per_frame[col] = np.asarray([r[k] for r in rows])
    summary["num_tracks"] = int(ok.sum())
    return TrackingResult(summary, per_frame, matched, err)

"""Readers for the preprocessing artifacts that later stages consume (the contracts of stages/cameras.py,
stages/masks.py, stages/depth.py and stages/tracks.py). Keys are (split, frame, view) as in cameras.parquet.

* cameras/: ``cameras.parquet`` in scene-format camera columns.
* masks/:   ``masks.parquet`` (split, frame, view, file, confidence) + one EXR per row ([H, W] float in [0, 1]).
* depth/:   ``depth.parquet`` (frame, file or null, valid_fraction) + EXRs ([H, W] metric z, 0 = invalid).
* tracks/:  ``tracks.parquet`` (query, frame, x, y, visible, confidence) and ``queries.parquet`` (query, x, y).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drops_core.cameras import Camera
from drops_core.io import read_exr, read_table

Key = tuple  # (split, frame, view)


def read_cameras(folder) -> dict[Key, Camera]:
    """cameras/cameras.parquet → {(split, frame, view): Camera}."""
    rows = read_table(Path(folder) / "cameras.parquet").to_pylist()
    return {(r["split"], int(r["frame"]), int(r["view"])): Camera(
        float(r["fx"]), float(r["fy"]), float(r["cx"]), float(r["cy"]),
        np.asarray(r["w2c"], dtype=np.float64).reshape(4, 4), int(r["width"]), int(r["height"])) for r in rows}


def read_masks(folder, split: str | None = None) -> dict[Key, np.ndarray]:
    """masks/ → {(split, frame, view): [H, W] float32 in [0, 1]} (optionally one split only)."""
    folder = Path(folder)
    out = {}
    for r in read_table(folder / "masks.parquet").to_pylist():
        if split is not None and r["split"] != split:
            continue
        out[(r["split"], int(r["frame"]), int(r["view"]))] = read_exr(folder / r["file"]).astype(np.float32)
    return out


def read_depth(folder) -> dict[int, np.ndarray]:
    """depth/ → {frame: [H, W] float32 metric z (0 = invalid)}; empty when the provider was ``none``."""
    folder = Path(folder)
    p = folder / "depth.parquet"
    if not p.is_file():
        return {}
    out = {}
    for r in read_table(p).to_pylist():
        if r.get("file"):
            out[int(r["frame"])] = read_exr(folder / r["file"]).astype(np.float32)
    return out


@dataclass
class Tracks2D:
    """2D tracks from the reference frame (0). ``xy`` [T, K, 2] pixels (scene convention), ``visible`` [T, K] bool,
    ``confidence`` [T, K] float32, ``queries`` [K, 2] pixels at frame 0, ``ids`` [K] query ids."""

    xy: np.ndarray
    visible: np.ndarray
    confidence: np.ndarray
    queries: np.ndarray
    ids: np.ndarray


def read_tracks(folder, num_frames: int) -> Tracks2D:
    folder = Path(folder)
    q = read_table(folder / "queries.parquet").to_pydict()
    ids = np.asarray(q["query"], dtype=np.int64)
    index = {int(k): i for i, k in enumerate(ids)}
    queries = np.stack([q["x"], q["y"]], 1).astype(np.float32)
    t = read_table(folder / "tracks.parquet").to_pydict()
    K = len(ids)
    xy = np.zeros((num_frames, K, 2), np.float32)
    vis = np.zeros((num_frames, K), bool)
    conf = np.zeros((num_frames, K), np.float32)
    f = np.asarray(t["frame"], np.int64)
    i = np.asarray([index[int(k)] for k in t["query"]], np.int64)
    ok = (f >= 0) & (f < num_frames)
    xy[f[ok], i[ok], 0] = np.asarray(t["x"], np.float32)[ok]
    xy[f[ok], i[ok], 1] = np.asarray(t["y"], np.float32)[ok]
    vis[f[ok], i[ok]] = np.asarray(t["visible"], bool)[ok]
    conf[f[ok], i[ok]] = np.asarray(t["confidence"], np.float32)[ok]
    return Tracks2D(xy, vis, conf, queries, ids)

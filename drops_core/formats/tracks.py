"""The ``tracks`` artifact: ``tracks.parquet`` (query, frame, x, y, visible, confidence), one row per query and
frame, beside ``queries.parquet`` (drops_core.formats.queries). Pixels, OpenCV pixel centres; frame 0 is the
reference frame on which the queries are defined."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from drops_core.formats.queries import read_queries
from drops_core.io import read_table, write_table

TRACK_SCHEMA = pa.schema(
    [
        ("query", pa.int32()),
        ("frame", pa.int32()),
        ("x", pa.float32()),
        ("y", pa.float32()),
        ("visible", pa.bool_()),
        ("confidence", pa.float32()),
    ]
)


@dataclass
class Tracks2D:
    """2D tracks from the reference frame (0). ``xy`` [T, K, 2] pixels (scene convention), ``visible`` [T, K] bool,
    ``confidence`` [T, K] float32, ``queries`` [K, 2] pixels at frame 0, ``ids`` [K] query ids."""

    xy: np.ndarray
    visible: np.ndarray
    confidence: np.ndarray
    queries: np.ndarray
    ids: np.ndarray


def write_tracks(folder, xy: np.ndarray, visible: np.ndarray, confidence: np.ndarray) -> None:
    """xy [T, K, 2], visible [T, K], confidence [T, K] → ``folder/tracks.parquet`` (query ids 0 … K−1)."""
    num_frames, num_queries = visible.shape
    query = np.tile(np.arange(num_queries, dtype=np.int32), num_frames)
    frame = np.repeat(np.arange(num_frames, dtype=np.int32), num_queries)
    write_table(
        Path(folder) / "tracks.parquet",
        {
            "query": query,
            "frame": frame,
            "x": xy[..., 0].reshape(-1).astype(np.float32),
            "y": xy[..., 1].reshape(-1).astype(np.float32),
            "visible": visible.reshape(-1).astype(bool),
            "confidence": confidence.reshape(-1).astype(np.float32),
        },
        TRACK_SCHEMA,
    )


def read_tracks(folder, num_frames: int) -> Tracks2D:
    """``folder``'s tracks.parquet and queries.parquet → :class:`Tracks2D` of ``num_frames`` frames (rows of other
    frames are ignored; (query, frame) pairs without a row stay at 0 / not visible)."""
    folder = Path(folder)
    ids, queries = read_queries(folder)
    index = {int(k): i for i, k in enumerate(ids)}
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

"""The ``tracks`` artifact: ``tracks.parquet`` (query, frame, x, y, visible, confidence, query_frame), one row per
query and frame, beside ``queries.parquet`` (drops_core.formats.queries). Pixels, OpenCV pixel centres. Each query
is defined at its own query frame (``query_frame``) and tracked to both ends of the clip: its row at any frame,
before or after the query frame, is its position there.

Artifacts written before ``query_frame`` existed read as every query at frame 0 (what they were)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from drops_core.formats.queries import read_queries, write_queries
from drops_core.io import read_table, write_table

TRACK_SCHEMA = pa.schema(
    [
        ("query", pa.int32()),
        ("frame", pa.int32()),
        ("x", pa.float32()),
        ("y", pa.float32()),
        ("visible", pa.bool_()),
        ("confidence", pa.float32()),
        ("query_frame", pa.int32()),
    ]
)


@dataclass
class Tracks2D:
    """2D tracks of K queries through T frames. ``xy`` [T, K, 2] pixels (scene convention), ``visible`` [T, K] bool,
    ``confidence`` [T, K] float32, ``queries`` [K, 2] pixels, each at its own frame ``query_frame`` [K] int32 (None
    → all 0: the queries are frame 0's), ``ids`` [K] query ids."""

    xy: np.ndarray
    visible: np.ndarray
    confidence: np.ndarray
    queries: np.ndarray
    ids: np.ndarray
    query_frame: np.ndarray | None = None

    def __post_init__(self):
        num = len(self.queries)
        qf = np.zeros(num, np.int32) if self.query_frame is None else self.query_frame
        self.query_frame = np.asarray(qf, np.int32).reshape(num)

    def subset(self, keep: np.ndarray) -> Tracks2D:
        """The tracks of the queries ``keep`` ([K] bool, or indices), ids kept (e.g. ``tracks.subset(
        tracks.query_frame == 0)``: those queried at frame 0)."""
        return Tracks2D(
            self.xy[:, keep],
            self.visible[:, keep],
            self.confidence[:, keep],
            self.queries[keep],
            self.ids[keep],
            self.query_frame[keep],
        )


def concat_tracks(parts: list[Tracks2D]) -> Tracks2D:
    """Tracks of the same T frames side by side (queries in order), ids renumbered 0 … K−1."""
    queries = np.concatenate([p.queries for p in parts]).astype(np.float32).reshape(-1, 2)
    return Tracks2D(
        np.concatenate([p.xy for p in parts], axis=1),
        np.concatenate([p.visible for p in parts], axis=1),
        np.concatenate([p.confidence for p in parts], axis=1),
        queries,
        np.arange(len(queries), dtype=np.int64),
        np.concatenate([p.query_frame for p in parts]),
    )


def write_tracks(folder, tracks: Tracks2D) -> None:
    """``tracks`` → ``folder/tracks.parquet`` and ``folder/queries.parquet`` (query ids 0 … K−1)."""
    num_frames, num_queries = tracks.visible.shape
    query = np.tile(np.arange(num_queries, dtype=np.int32), num_frames)
    frame = np.repeat(np.arange(num_frames, dtype=np.int32), num_queries)
    write_table(
        Path(folder) / "tracks.parquet",
        {
            "query": query,
            "frame": frame,
            "x": tracks.xy[..., 0].reshape(-1).astype(np.float32),
            "y": tracks.xy[..., 1].reshape(-1).astype(np.float32),
            "visible": tracks.visible.reshape(-1).astype(bool),
            "confidence": tracks.confidence.reshape(-1).astype(np.float32),
            "query_frame": np.tile(tracks.query_frame.astype(np.int32), num_frames),
        },
        TRACK_SCHEMA,
    )
    write_queries(folder, np.asarray(tracks.queries, np.float32).reshape(num_queries, 2), tracks.query_frame)


def read_tracks(folder, num_frames: int) -> Tracks2D:
    """``folder``'s tracks.parquet and queries.parquet → :class:`Tracks2D` of ``num_frames`` frames (rows of other
    frames are ignored; (query, frame) pairs without a row stay at 0 / not visible). The query frames are
    queries.parquet's (0 for files without the column)."""
    folder = Path(folder)
    ids, queries, query_frame = read_queries(folder)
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
    return Tracks2D(xy, vis, conf, queries, ids, query_frame)

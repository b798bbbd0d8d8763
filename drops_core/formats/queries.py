"""The ``queries.parquet`` file of the ``tracks`` artifact: (query, x, y, query_frame), the K query pixels (OpenCV
pixel centres), each at its own query frame, whose tracks tracks.parquet holds (drops_core.formats.tracks).

Files written before ``query_frame`` existed read as every query at frame 0 (what they were)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from drops_core.io import read_table, write_table

QUERY_SCHEMA = pa.schema([("query", pa.int32()), ("x", pa.float32()), ("y", pa.float32()), ("query_frame", pa.int32())])


def write_queries(folder, queries: np.ndarray, query_frame: np.ndarray | None = None) -> None:
    """queries [K, 2] pixels at their query frames ``query_frame`` [K] (None: all 0) → ``folder/queries.parquet``
    (ids 0 … K−1)."""
    num = len(queries)
    qf = np.zeros(num, np.int32) if query_frame is None else np.asarray(query_frame, np.int32).reshape(num)
    write_table(
        Path(folder) / "queries.parquet",
        {
            "query": np.arange(num, dtype=np.int32),
            "x": queries[:, 0].astype(np.float32),
            "y": queries[:, 1].astype(np.float32),
            "query_frame": qf,
        },
        QUERY_SCHEMA,
    )


def read_queries(folder) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``folder/queries.parquet`` → (ids [K] int64, queries [K, 2] float32 pixels, query_frame [K] int32; 0 where
    the file has no such column)."""
    q = read_table(Path(folder) / "queries.parquet").to_pydict()
    ids = np.asarray(q["query"], dtype=np.int64)
    frames = np.asarray(q.get("query_frame", np.zeros(len(ids))), dtype=np.int32)
    return ids, np.stack([q["x"], q["y"]], 1).astype(np.float32).reshape(len(ids), 2), frames

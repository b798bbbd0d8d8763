"""The ``queries.parquet`` file of the ``tracks`` artifact: (query, x, y), the K query pixels on frame 0 (OpenCV pixel
centres) whose tracks tracks.parquet holds (drops_core.formats.tracks)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from drops_core.io import read_table, write_table

QUERY_SCHEMA = pa.schema([("query", pa.int32()), ("x", pa.float32()), ("y", pa.float32())])


def write_queries(folder, queries: np.ndarray) -> None:
    """queries [K, 2] pixels → ``folder/queries.parquet`` (ids 0 … K−1)."""
    write_table(
        Path(folder) / "queries.parquet",
        {
            "query": np.arange(len(queries), dtype=np.int32),
            "x": queries[:, 0].astype(np.float32),
            "y": queries[:, 1].astype(np.float32),
        },
        QUERY_SCHEMA,
    )


def read_queries(folder) -> tuple[np.ndarray, np.ndarray]:
    """``folder/queries.parquet`` → (ids [K] int64, queries [K, 2] float32 pixels)."""
    q = read_table(Path(folder) / "queries.parquet").to_pydict()
    return np.asarray(q["query"], dtype=np.int64), np.stack([q["x"], q["y"]], 1).astype(np.float32)

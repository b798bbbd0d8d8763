"""The ``depth`` artifact: ``depth.parquet`` (frame, file or null, valid_fraction) + one EXR per frame with depth,
``depth/<frame:04d>.exr`` ([H, W] float32 metric z, 0 = invalid). Every file is null when the provider was
``none`` (no depth: the depth and reprojection losses are disabled downstream)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from drops_core.io import read_exr, read_table, write_exr, write_table

DEPTH_SCHEMA = pa.schema([("frame", pa.int32()), ("file", pa.string()), ("valid_fraction", pa.float32())])


def write_depth(folder, maps) -> list[float]:
    """``maps``: (frame, [H, W] depth or None) pairs, in frame order (an iterator is consumed as it goes) → the EXRs
    and ``folder/depth.parquet``. Returns the valid fraction (depth > 0) of each frame, 0 for None."""
    folder = Path(folder)
    cols = {"frame": [], "file": [], "valid_fraction": []}
    for t, d in maps:
        rel = None
        valid = 0.0
        if d is not None:
            rel = f"depth/{t:04d}.exr"
            write_exr(folder / rel, np.asarray(d, np.float32))
            valid = float((d > 0).mean())
        cols["frame"].append(t)
        cols["file"].append(rel)
        cols["valid_fraction"].append(valid)
    write_table(folder / "depth.parquet", cols, DEPTH_SCHEMA)
    return cols["valid_fraction"]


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

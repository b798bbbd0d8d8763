"""The ``masks`` artifact: ``masks.parquet`` (split, frame, view, file, confidence) + one EXR per row,
``masks/<split>_<frame:04d>_<view:02d>.exr`` ([H, W] float32 in [0, 1], 1 = object). Keys are (split, frame, view)
as in cameras.parquet."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from drops_core.io import read_exr, read_table, write_exr, write_table

MASK_SCHEMA = pa.schema(
    [
        ("split", pa.string()),
        ("frame", pa.int32()),
        ("view", pa.int32()),
        ("file", pa.string()),
        ("confidence", pa.float32()),
    ]
)

Key = tuple  # (split, frame, view)


def write_masks(folder, rows) -> None:
    """``rows``: (split, frame, view, [H, W] mask, confidence) in row order → one EXR per row (clipped to [0, 1])
    and ``folder/masks.parquet``."""
    folder = Path(folder)
    cols = {f.name: [] for f in MASK_SCHEMA}
    for split, frame, view, mask, confidence in rows:
        rel = f"masks/{split}_{frame:04d}_{view:02d}.exr"
        write_exr(folder / rel, np.clip(np.asarray(mask, np.float32), 0.0, 1.0))
        for k, val in (
            ("split", split),
            ("frame", frame),
            ("view", view),
            ("file", rel),
            ("confidence", float(confidence)),
        ):
            cols[k].append(val)
    write_table(folder / "masks.parquet", cols, MASK_SCHEMA)


def read_masks(folder, split: str | None = None) -> dict[Key, np.ndarray]:
    """masks/ → {(split, frame, view): [H, W] float32 in [0, 1]} (optionally one split only)."""
    folder = Path(folder)
    out = {}
    for r in read_table(folder / "masks.parquet").to_pylist():
        if split is not None and r["split"] != split:
            continue
        out[(r["split"], int(r["frame"]), int(r["view"]))] = read_exr(folder / r["file"]).astype(np.float32)
    return out

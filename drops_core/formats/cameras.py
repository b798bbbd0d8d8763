"""The ``cameras`` artifact: ``cameras.parquet`` in scene-format camera columns (drops_core.scene.spec
CAMERA_SCHEMA), one row per posed image; image/mask/depth paths relative to the scene folder. Keys are
(split, frame, view)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drops_core.cameras import Camera
from drops_core.io import read_table, write_table
from drops_core.scene.spec import CAMERA_SCHEMA

Key = tuple  # (split, frame, view)


def camera_row(view, w2c, root) -> dict:
    """The row of scene view ``view`` posed at world-to-camera ``w2c`` (4×4); its files relative to ``root``."""
    c = view.camera
    rel = lambda p: None if p is None else str(Path(p).relative_to(root))  # noqa: E731
    return {
        "split": view.split,
        "frame": view.frame,
        "view": view.view,
        "image": rel(view.image),
        "mask": rel(view.mask),
        "depth": rel(view.depth),
        "width": c.width,
        "height": c.height,
        "fx": c.fx,
        "fy": c.fy,
        "cx": c.cx,
        "cy": c.cy,
        "w2c": [float(x) for x in np.asarray(w2c).reshape(16)],
    }


def write_cameras(folder, rows: list[dict]) -> None:
    """Rows of :func:`camera_row` → ``folder/cameras.parquet``."""
    cols = {f.name: [r[f.name] for r in rows] for f in CAMERA_SCHEMA}
    write_table(Path(folder) / "cameras.parquet", cols, CAMERA_SCHEMA)


def read_cameras(folder) -> dict[Key, Camera]:
    """``folder/cameras.parquet`` → {(split, frame, view): Camera}."""
    rows = read_table(Path(folder) / "cameras.parquet").to_pylist()
    return {(r["split"], int(r["frame"]), int(r["view"])): Camera.from_row(r) for r in rows}

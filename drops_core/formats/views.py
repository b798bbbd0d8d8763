"""The virtual views (stage ``virtual_stereo``; read by ``canonical_refine``, whose artifact shares the table).

* ``views.parquet``: one row per virtual left camera, columns :data:`VIEW_SCHEMA` (``w2c`` row-major 4×4,
  ``baseline`` the stereo baseline in metres, the same on every row). The canonical artifact writes the same table.
* ``view_{j:02d}.exr`` per view j: channels R, G, B (colour in [0, 1]), A (mask, 0 or 1) and Z (camera z in
  metres, 0 = no depth).
* ``features_{j:02d}.exr`` per view (only with DINO features): channels ``f000``, ``f001``, … (unit length per
  pixel on the mask, 0 elsewhere).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from drops_core.cameras import Camera
from drops_core.io import read_table, write_exr, write_table
from drops_core.io.exr import read_exr_channels

VIEW_SCHEMA = pa.schema(
    [
        ("view", pa.int32()),
        ("width", pa.int32()),
        ("height", pa.int32()),
        ("fx", pa.float64()),
        ("fy", pa.float64()),
        ("cx", pa.float64()),
        ("cy", pa.float64()),
        ("w2c", pa.list_(pa.float64())),
        ("baseline", pa.float64()),
    ]
)
VIEW_CHANNELS = ("R", "G", "B", "A", "Z")


def feature_channels(dim: int) -> tuple[str, ...]:
    """The channel names of a ``features_XX.exr`` with ``dim`` feature dimensions: f000, f001, …"""
    return tuple(f"f{k:03d}" for k in range(dim))


def write_views(path, cams: list[Camera], baseline: float) -> Path:
    """``views.parquet`` of the left cameras ``cams`` (row ``view`` = list index) and the stereo ``baseline``."""
    cols = {
        "view": list(range(len(cams))),
        "width": [c.width for c in cams],
        "height": [c.height for c in cams],
        "fx": [c.fx for c in cams],
        "fy": [c.fy for c in cams],
        "cx": [c.cx for c in cams],
        "cy": [c.cy for c in cams],
        "w2c": [[float(v) for v in c.w2c.reshape(16)] for c in cams],
        "baseline": [float(baseline)] * len(cams),
    }
    return write_table(path, cols, VIEW_SCHEMA)


def read_views(path) -> tuple[list[Camera], float]:
    """views.parquet → (cameras sorted by view, baseline; 0 for an empty table)."""
    rows = sorted(read_table(path).to_pylist(), key=lambda r: r["view"])
    cams = [Camera.from_row(r) for r in rows]
    return cams, float(rows[0]["baseline"]) if rows else 0.0


def write_view_images(
    folder, colors: np.ndarray, masks: np.ndarray, depths: np.ndarray, features: np.ndarray | None = None
) -> None:
    """``view_XX.exr`` from colours [V, H, W, 3], masks [V, H, W] bool and depths [V, H, W] (metres, 0 = none), and
    ``features_XX.exr`` from ``features`` [V, H, W, F] when given."""
    folder = Path(folder)
    for j in range(len(colors)):
        arr = np.concatenate([colors[j], masks[j][..., None], depths[j][..., None]], -1)
        write_exr(folder / f"view_{j:02d}.exr", arr, VIEW_CHANNELS)
        if features is not None:
            write_exr(folder / f"features_{j:02d}.exr", features[j], feature_channels(features.shape[-1]))


def read_view_channels(folder, prefix: str, num_views: int) -> tuple[list[dict[str, np.ndarray]], np.ndarray | None]:
    """Per view j the channels of ``{prefix}_{j:02d}.exr`` by name ([H, W] each), and the ``features_{j:02d}.exr``
    stack [V, H, W, F] (None unless every view has one)."""
    folder = Path(folder)
    chans, feats = [], []
    for j in range(num_views):
        a, names = read_exr_channels(folder / f"{prefix}_{j:02d}.exr")
        chans.append({n: a[..., i] for i, n in enumerate(names)})
        fp = folder / f"features_{j:02d}.exr"
        if fp.is_file():
            feats.append(read_exr_channels(fp)[0])
    return chans, (np.stack(feats) if feats and len(feats) == num_views else None)


def load_virtual_views(folder):
    """The ``virtual_stereo`` artifact → (left cameras, baseline m, colours [V, H, W, 3], masks [V, H, W] bool,
    depths [V, H, W] camera z metres (0 = none), features [V, H, W, F] or None)."""
    cams, baseline = read_views(Path(folder) / "views.parquet")
    chans, feats = read_view_channels(folder, "view", len(cams))
    return (
        cams,
        baseline,
        np.stack([np.stack([ch["R"], ch["G"], ch["B"]], -1) for ch in chans]),
        np.stack([ch["A"] > 0.5 for ch in chans]),
        np.stack([ch["Z"] for ch in chans]),
        feats,
    )

"""Scene format v1: reading and writing (the spec itself, constants and schemas, is drops_core.scene.spec).

A scene is a folder with ``scene.json``, ``cameras.parquet`` (one row per image) and optionally
``gt_tracks.parquet``. Cameras are OpenCV pinholes (the centre of the top-left pixel is (0, 0)), ``w2c`` is the
row-major world-to-camera 4×4, units are metres. See docs/scene-format.md for the full contract.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from drops_core.bounds import MAX_GT_TRACK_CELLS
from drops_core.cameras import Camera
from drops_core.errors import InputError
from drops_core.io import read_exr, read_image, read_mask, read_table, write_table
from drops_core.scene.spec import CAMERA_SCHEMA, FORMAT_NAME, FORMAT_VERSION, GT_TRACK_SCHEMA, SPLITS, UNITS
from drops_core.scene.validate import validate_scene


@dataclass(frozen=True)
class SceneView:
    """One row of cameras.parquet, with paths resolved against the scene folder."""

    split: str
    frame: int
    view: int
    camera: Camera
    image: Path
    mask: Path | None
    depth: Path | None

    def load_image(self) -> np.ndarray:
        """[H, W, 3] uint8 RGB."""
        return read_image(self.image)

    def load_image_float(self) -> np.ndarray:
        """[H, W, 3] float32 in [0, 1]."""
        return self.load_image().astype(np.float32) / 255.0

    def load_mask(self) -> np.ndarray | None:
        """[H, W] bool, or None when the row has no mask."""
        return None if self.mask is None else read_mask(self.mask)

    def load_depth(self) -> np.ndarray | None:
        """[H, W] float32 metric z (0 = invalid), or None when the row has no depth."""
        return None if self.depth is None else read_exr(self.depth)


@dataclass
class Scene:
    """A loaded scene folder. ``views`` are sorted by (split, frame, view)."""

    root: Path
    name: str
    fps: float
    num_frames: int
    background: tuple[float, float, float] | None
    views: list[SceneView]
    meta: dict = field(default_factory=dict)

    def split(self, name: str) -> list[SceneView]:
        """Rows of one split ("prescan" | "video" | "test"), sorted by (frame, view)."""
        return [v for v in self.views if v.split == name]

    def video_frame(self, t: int) -> SceneView:
        """The video row of frame ``t`` (the first view if there are several)."""
        for v in self.views:
            if v.split == "video" and v.frame == t:
                return v
        raise KeyError(f"scene {self.name} has no video row for frame {t}")

    @property
    def gt_tracks_path(self) -> Path | None:
        p = self.root / "gt_tracks.parquet"
        return p if p.is_file() else None

    def load_gt_tracks(self):
        """GT 3D tracks as numpy: (xyz [T, K, 3] float64, visible [T, K] bool or None, track ids [K]).

        Missing (track, frame) cells are NaN in xyz."""
        p = self.gt_tracks_path
        return None if p is None else read_gt_tracks(p, self.num_frames)


def read_gt_tracks(path, num_frames: int):
    """A long-format gt_tracks.parquet → (xyz [T, K, 3] float64, visible [T, K] bool or None, sorted track ids [K]);
    cells a track misses are NaN, rows with a frame outside 0..num_frames-1 are left out. Columns are read one at a
    time into the arrays (the memory is the [T, K, 3] result plus one column; the scene validator bounds T × K)."""
    path = Path(path)
    names = set(pq.read_schema(path).names)

    def col(name, dtype):
        return read_table(path, columns=[name]).column(0).to_numpy().astype(dtype, copy=False)

    ids, k = np.unique(col("track", np.int64), return_inverse=True)
    if num_frames * len(ids) > MAX_GT_TRACK_CELLS:
        raise InputError(
            f"{path}: {len(ids)} tracks × {num_frames} frames is more than {MAX_GT_TRACK_CELLS} track positions; "
            "keep a subset of the tracks (evaluation needs a few thousand)"
        )
    f = col("frame", np.int64)
    ok = (f >= 0) & (f < num_frames)
    f, k = f[ok], k[ok]
    xyz = np.full((num_frames, len(ids), 3), np.nan)
    for axis, name in enumerate("xyz"):
        xyz[f, k, axis] = col(name, np.float64)[ok]
    vis = None
    if "visible" in names:
        vis = np.zeros((num_frames, len(ids)), dtype=bool)
        vis[f, k] = col("visible", bool)[ok]
    return xyz, vis, ids


def scenes_root() -> Path:
    """Where scene names are looked up: $DROPS_SCENES, else ./scenes."""
    return Path(os.environ.get("DROPS_SCENES", "scenes"))


def resolve_scene(seq: str | os.PathLike) -> Path:
    """A scene name (looked up under $DROPS_SCENES or ./scenes) or a path → the scene folder."""
    p = Path(seq)
    if (p / "scene.json").is_file():
        return p
    named = scenes_root() / str(seq)
    if (named / "scene.json").is_file():
        return named
    hint = " (run `drops prepare demo` to create it)" if str(seq) == "demo" else ""
    raise InputError(f"no scene '{seq}': neither {p}/scene.json nor {named}/scene.json exists{hint}")


def _rel(root: Path, value) -> Path | None:
    if value is None or value == "":
        return None
    return root / value


def load_scene(seq, validate: bool = True) -> Scene:
    """Load a scene folder (name or path). With ``validate`` every problem is reported at once
    (:class:`drops_core.errors.SceneValidationError`)."""
    root = resolve_scene(seq)
    if validate:
        validate_scene(root, raise_on_error=True)
    meta = json.loads((root / "scene.json").read_text())
    tab = read_table(root / "cameras.parquet").to_pylist()
    views = []
    for r in tab:
        cam = Camera.from_row(r)
        views.append(
            SceneView(
                r["split"],
                int(r["frame"]),
                int(r["view"]),
                cam,
                root / r["image"],
                _rel(root, r.get("mask")),
                _rel(root, r.get("depth")),
            )
        )
    order = {s: i for i, s in enumerate(SPLITS)}
    views.sort(key=lambda v: (order.get(v.split, 99), v.frame, v.view))
    bg = meta.get("background")
    return Scene(
        root=root,
        name=str(meta.get("name", root.name)),
        fps=float(meta.get("fps", 30.0)),
        num_frames=int(meta["num_frames"]),
        background=None if bg is None else tuple(map(float, bg)),
        views=views,
        meta=meta,
    )


def write_scene(
    root,
    name: str,
    fps: float,
    num_frames: int,
    background,
    rows: list[dict],
    gt_tracks: dict | None = None,
    extra_meta: dict | None = None,
) -> Path:
    """Write scene.json, cameras.parquet (rows: dicts with the CAMERA_SCHEMA columns, ``w2c`` a 4×4 or 16 list)
    and optionally gt_tracks.parquet (dict of GT_TRACK_SCHEMA columns). Image files are the caller's."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    meta = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "name": name,
        "fps": float(fps),
        "units": UNITS,
        "num_frames": int(num_frames),
        "background": None if background is None else [float(c) for c in background],
    }
    if extra_meta:
        meta.update({k: v for k, v in extra_meta.items() if k not in meta})
    (root / "scene.json").write_text(json.dumps(meta, indent=2) + "\n")
    cols = {f.name: [] for f in CAMERA_SCHEMA}
    for r in rows:
        for f in CAMERA_SCHEMA:
            v = r.get(f.name)
            if f.name == "w2c":
                v = [float(x) for x in np.asarray(v, dtype=np.float64).reshape(16)]
            cols[f.name].append(v)
    write_table(root / "cameras.parquet", cols, CAMERA_SCHEMA)
    if gt_tracks is not None:
        cols = dict(gt_tracks)
        schema = (
            GT_TRACK_SCHEMA if "visible" in cols else pa.schema([f for f in GT_TRACK_SCHEMA if f.name != "visible"])
        )
        write_table(root / "gt_tracks.parquet", cols, schema)
    return root

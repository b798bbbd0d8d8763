"""Scene format v1, the one spec: its name and version, the splits, the files of a scene folder, the scene.json keys,
the column schemas of cameras.parquet and gt_tracks.parquet, and the safe-name rule. The reader and writer
(:mod:`drops_core.scene.format`) and the validator (:mod:`drops_core.scene.validate`) both read them from here; see
docs/scene-format.md for the full contract."""

from __future__ import annotations

import re

import pyarrow as pa

from drops_core.errors import InputError

FORMAT_NAME = "drops-scene"
FORMAT_VERSION = 1
SPLITS = ("prescan", "video", "test")
UNITS = "meters"  # scene.json "units": every length of a scene is in metres

# The files a scene folder holds besides its images (each may be a symlink only if it resolves inside the folder).
SCENE_FILES = ("scene.json", "cameras.parquet", "gt_tracks.parquet")
# The keys scene.json must have (it may have more, e.g. "generator").
SCENE_JSON_KEYS = ("format", "version", "name", "fps", "units", "num_frames", "background")

# Scene names (and split names of render camera tables) name folders in the artifact store and outputs: a safe slug.
_SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")
SAFE_NAME_RULE = "1-128 characters of letters, digits, '.', '_' or '-', starting with a letter or digit"


def is_safe_name(name) -> bool:
    """True when ``name`` is a slug (:data:`SAFE_NAME_RULE`) that is safe as a single folder name."""
    return isinstance(name, str) and _SAFE_NAME.fullmatch(name) is not None


def check_safe_name(name, what: str = "scene name") -> str:
    """``name`` if it is a safe slug, else InputError naming it (printable even when it is not valid text)."""
    if not is_safe_name(name):
        raise InputError(f"{what} {ascii(name)} is not allowed: use {SAFE_NAME_RULE} (it names a folder)")
    return name


CAMERA_SCHEMA = pa.schema(
    [
        ("split", pa.string()),
        ("frame", pa.int32()),
        ("view", pa.int32()),
        ("image", pa.string()),
        ("mask", pa.string()),
        ("depth", pa.string()),
        ("width", pa.int32()),
        ("height", pa.int32()),
        ("fx", pa.float64()),
        ("fy", pa.float64()),
        ("cx", pa.float64()),
        ("cy", pa.float64()),
        ("w2c", pa.list_(pa.float64())),
    ]
)
OPTIONAL_CAMERA_COLUMNS = ("mask", "depth")  # may be missing entirely or null (= no mask / no depth for the row)
REQUIRED_CAMERA_COLUMNS = tuple(f.name for f in CAMERA_SCHEMA if f.name not in OPTIONAL_CAMERA_COLUMNS)
CAMERA_FILE_COLUMNS = ("image", "mask", "depth")  # paths relative to the scene folder

GT_TRACK_SCHEMA = pa.schema(
    [
        ("track", pa.int32()),
        ("frame", pa.int32()),
        ("x", pa.float64()),
        ("y", pa.float64()),
        ("z", pa.float64()),
        ("visible", pa.bool_()),
    ]
)
OPTIONAL_GT_TRACK_COLUMNS = ("visible",)  # may be missing (= visibility unknown)

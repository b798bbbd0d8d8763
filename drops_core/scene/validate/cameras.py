"""cameras.parquet: columns and types (from :data:`drops_core.scene.spec.CAMERA_SCHEMA`), every row's values, the
table as a whole (unique keys, prescan and video rows, frame coverage), then the files the rows name."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pyarrow as pa

from drops_core import bounds
from drops_core.bounds import MAX_CAMERA_ROWS, MAX_IMAGE_SIDE
from drops_core.scene.spec import (
    CAMERA_FILE_COLUMNS,
    CAMERA_SCHEMA,
    OPTIONAL_CAMERA_COLUMNS,
    REQUIRED_CAMERA_COLUMNS,
    SPLITS,
)
from drops_core.scene.validate.common import KIND_ORDER, inside, is_int, kind_ok, outside, read_or_report, schema_kind
from drops_core.scene.validate.files import depth_problems, image_problems

ROTATION_TOLERANCE = 1e-4


_DESCRIPTIONS = {
    "int": "an integer (int32)",
    "float": "a float (float64)",
    "string": "a string",
    "path": "a string or null",
    "matrix": "a list of 16 float64",
}
# Each column of the spec's CAMERA_SCHEMA: (kind, what it must hold), kind by kind in KIND_ORDER.
_KINDS = {f.name: schema_kind(f.type, optional=f.name in OPTIONAL_CAMERA_COLUMNS) for f in CAMERA_SCHEMA}
_EXPECTED = {c: (k, _DESCRIPTIONS[k]) for c, k in sorted(_KINDS.items(), key=lambda ck: KIND_ORDER.index(ck[1]))}
_INTRINSIC_COLUMNS = tuple(c for c, k in _KINDS.items() if k == "float")  # fx, fy, cx, cy


def check_cameras(root: Path, num_frames: int | None, check_files: bool, problems: list[str]) -> None:
    """Validate cameras.parquet: columns and types, then every row's values, then the table as a whole (unique
    keys, prescan and video rows, frame coverage), then the files the rows name."""
    where = "cameras.parquet"
    table = _read_cameras(root, where, problems)
    if table is None:
        return
    usable = _usable_camera_columns(table, where, problems)
    n = table.num_rows
    if n == 0:
        problems.append(f"{where}: has no rows (expected at least one prescan and one video row)")
        return
    if n > MAX_CAMERA_ROWS:
        problems.append(f"{where}: has {n} rows, more than the {MAX_CAMERA_ROWS} a scene may have")
        return
    cols = {c: table.column(c).to_pylist() for c in usable}
    known_before_rows = len(problems)
    row_label = _row_labeller(cols, where)
    _check_nulls(cols, row_label, problems)
    _check_keys(cols, num_frames, n, row_label, problems)
    _check_intrinsics(cols, row_label, problems)
    _check_poses(cols, row_label, problems)
    _check_unique_keys(cols, usable, row_label, problems)
    _check_splits_present(cols, num_frames, where, known_before_rows, problems)
    _check_camera_files(root, cols, n, check_files, row_label, problems)


def _read_cameras(root: Path, where: str, problems: list[str]):
    """The cameras table, or None with the reason (missing, unreadable) appended to ``problems``."""
    path = root / where
    if outside(root, where):
        return None
    if not path.is_file():
        problems.append(f"{where}: missing (expected one row per image, see docs/scene-format.md)")
        return None
    return read_or_report(path, where, problems)


def _usable_camera_columns(table: pa.Table, where: str, problems: list[str]) -> set[str]:
    """Report missing required columns and columns of the wrong type; return the columns present with the
    expected type (only those are checked row by row)."""
    names = set(table.column_names)
    for col in REQUIRED_CAMERA_COLUMNS:
        if col not in names:
            problems.append(f"{where}: missing column '{col}' ({_EXPECTED[col][1]})")
    usable = set()
    for col, (kind, desc) in _EXPECTED.items():
        if col in names:
            typ = table.schema.field(col).type
            if kind_ok(typ, kind):
                usable.add(col)
            else:
                problems.append(f"{where}: column '{col}' has type {typ}, expected {desc}")
    return usable


def _row_labeller(cols: dict, where: str):
    """``row_label(i)``: 'cameras.parquet row i (split=…, frame=…, view=…)' with the key columns that exist."""

    def row_label(i: int) -> str:
        parts = [f"{k}={cols[k][i]}" for k in ("split", "frame", "view") if k in cols]
        return f"{where} row {i} ({', '.join(parts)})" if parts else f"{where} row {i}"

    return row_label


def _check_nulls(cols: dict, row_label, problems: list[str]) -> None:
    """Nulls in every column except the optional mask/depth paths."""
    for col in cols:
        if col in OPTIONAL_CAMERA_COLUMNS:
            continue
        for i, v in enumerate(cols[col]):
            if v is None:
                problems.append(f"{row_label(i)}: '{col}' is null, expected {_EXPECTED[col][1]}")


def _check_keys(cols: dict, num_frames: int | None, n: int, row_label, problems: list[str]) -> None:
    """split is a known split, frame in 0..num_frames-1 (0 for prescan rows), view >= 0."""
    if "split" in cols:
        for i, s in enumerate(cols["split"]):
            if s is not None and s not in SPLITS:
                problems.append(f"{row_label(i)}: split {s!r} is not one of {', '.join(SPLITS)}")
    if "frame" in cols:
        for i, f in enumerate(cols["frame"]):
            if f is None:
                continue
            if num_frames is not None and not 0 <= f < num_frames:
                problems.append(f"{row_label(i)}: frame {f} is outside 0..{num_frames - 1} (scene.json num_frames)")
            elif f < 0:
                problems.append(f"{row_label(i)}: frame {f} is negative")
            if cols.get("split", [None] * n)[i] == "prescan" and f != 0:
                problems.append(
                    f"{row_label(i)}: prescan rows must have frame 0 (the object at rest in the pose "
                    f"of video frame 0), got {f}"
                )
    if "view" in cols:
        for i, v in enumerate(cols["view"]):
            if v is not None and v < 0:
                problems.append(f"{row_label(i)}: view {v} is negative")


def _check_intrinsics(cols: dict, row_label, problems: list[str]) -> None:
    """width/height in 1..MAX_IMAGE_SIDE; fx, fy, cx, cy finite; focal lengths and principal points physical for
    the row's image size (:func:`drops_core.bounds.focal_problem`, :func:`~drops_core.bounds.principal_point_problem`;
    checked when the row's size is valid)."""
    for col in ("width", "height"):
        for i, v in enumerate(cols.get(col, [])):
            if v is not None and not 0 < v <= MAX_IMAGE_SIDE:
                problems.append(f"{row_label(i)}: {col} {v} must be > 0 (and at most {MAX_IMAGE_SIDE})")
    n = len(next(iter(cols.values()), []))
    widths, heights = cols.get("width", [None] * n), cols.get("height", [None] * n)
    for col in _INTRINSIC_COLUMNS:
        for i, v in enumerate(cols.get(col, [])):
            if v is None:
                continue
            problem = _intrinsic_problem(col, v, widths[i], heights[i])
            if problem is not None:
                problems.append(f"{row_label(i)}: {col} {problem}")


def _intrinsic_problem(col: str, v: float, w, h) -> str | None:
    """The problem of one intrinsic ``col`` = ``v`` of a ``w`` × ``h`` row, or None."""
    if not math.isfinite(v):
        return f"is {v}, expected a finite number"
    if col in ("fx", "fy") and v <= 0:
        return f"is {v}, expected > 0 (focal length in pixels)"
    if not (is_int(w) and is_int(h) and 0 < w <= MAX_IMAGE_SIDE and 0 < h <= MAX_IMAGE_SIDE):
        return None  # the size is already reported
    if col in ("fx", "fy"):
        return bounds.focal_problem(v, w, h)
    return bounds.principal_point_problem(v, w if col == "cx" else h, max(w, h))


def _check_poses(cols: dict, row_label, problems: list[str]) -> None:
    """Each w2c is a rigid row-major 4×4 (see :func:`_matrix_problems`)."""
    if "w2c" in cols:
        for i, m in enumerate(cols["w2c"]):
            if m is not None:
                for msg in _matrix_problems(m):
                    problems.append(f"{row_label(i)}: w2c {msg}")


def _check_unique_keys(cols: dict, usable: set[str], row_label, problems: list[str]) -> None:
    """No two rows share (split, frame, view)."""
    if {"split", "frame", "view"} <= usable:
        seen: dict[tuple, int] = {}
        for i, key in enumerate(zip(cols["split"], cols["frame"], cols["view"])):
            if None in key:
                continue
            if key in seen:
                problems.append(f"{row_label(i)}: duplicate of row {seen[key]} (split, frame, view must be unique)")
            else:
                seen[key] = i


def _check_splits_present(
    cols: dict, num_frames: int | None, where: str, known_before_rows: int, problems: list[str]
) -> None:
    """At least one prescan and one video row, and a video row for every frame (checked only when no row
    problem was found, so that a bad row is not reported twice)."""
    if "split" in cols:
        present = set(cols["split"])
        for need in ("prescan", "video"):
            if need not in present:
                problems.append(f"{where}: no '{need}' rows (a scene needs at least one prescan and one video row)")
        if "video" in present and "frame" in cols and num_frames is not None and len(problems) == known_before_rows:
            problems.extend(_frame_coverage(cols, num_frames, where))


def _check_camera_files(root: Path, cols: dict, n: int, check_files: bool, row_label, problems: list[str]) -> None:
    """Every image/mask/depth path stays inside the scene and exists; with ``check_files`` (and a valid row
    size) its header or, for depth, its pixels are checked too."""
    root_real = root.resolve()
    for col in CAMERA_FILE_COLUMNS:
        if col not in cols:
            continue
        for i, rel in enumerate(cols[col]):
            if rel is None or (col != "image" and rel == ""):
                continue
            label = f"{row_label(i)}: {col} '{rel}'"
            file = inside(root, root_real, rel, label, problems)
            if file is None:
                continue
            if not file.is_file():
                problems.append(f"{label} does not exist")
                continue
            if not check_files:
                continue
            w = cols.get("width", [None] * n)[i]
            h = cols.get("height", [None] * n)[i]
            if not (isinstance(w, int) and isinstance(h, int) and 0 < w <= MAX_IMAGE_SIDE and 0 < h <= MAX_IMAGE_SIDE):
                continue  # the row's size is already reported; its file is not opened
            if col == "depth":
                msgs = depth_problems(file, w, h)
            else:
                msgs = image_problems(file, w, h, mask=(col == "mask"))
            problems.extend(f"{label}: {m}" for m in msgs)


def _frame_coverage(cols: dict, num_frames: int, where: str) -> list[str]:
    """Every frame 0..num_frames-1 needs a video row (the stages read one image per frame); ``num_frames`` is
    within :data:`MAX_NUM_FRAMES`."""
    have = {f for s, f in zip(cols["split"], cols["frame"]) if s == "video" and isinstance(f, int)}
    missing = [t for t in range(num_frames) if t not in have]
    if not missing:
        return []
    shown = ", ".join(map(str, missing[:10])) + (f", … ({len(missing)} in all)" if len(missing) > 10 else "")
    return [
        f"{where}: no video row for frame(s) {shown} of num_frames={num_frames} (scene.json); every frame "
        f"0..{num_frames - 1} needs at least one video row"
    ]


def _matrix_problems(m) -> list[str]:
    """Problems of a row-major world-to-camera 4×4 given as a flat list."""
    if len(m) != 16:
        return [f"has {len(m)} values, expected 16 (row-major 4×4)"]
    if any(v is None for v in m):
        return ["contains null values"]
    T = np.asarray(m, dtype=np.float64).reshape(4, 4)
    if not np.all(np.isfinite(T)):
        return ["contains NaN or inf"]
    out = []
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9):
        out.append(f"last row is {T[3].tolist()}, expected [0, 0, 0, 1]")
    t_max = float(np.abs(T[:3, 3]).max())
    if t_max > bounds.MAX_COORDINATE:
        out.append(
            f"translation has a component of {t_max:.3g}, more than {bounds.MAX_COORDINATE:g} scene units "
            "(metres) from the origin; move the world origin near the object"
        )
    R = T[:3, :3]
    err = np.abs(R @ R.T - np.eye(3)).max()
    if err > ROTATION_TOLERANCE:
        out.append(f"rotation is not orthonormal (max |R Rᵀ − I| = {err:.2g}, tolerance {ROTATION_TOLERANCE:g})")
    det = np.linalg.det(R)
    if det < 0:
        out.append(f"rotation has determinant {det:.4g}, expected +1 (a reflection, not a rotation)")
    elif abs(det - 1.0) > ROTATION_TOLERANCE and err <= ROTATION_TOLERANCE:  # scale is already reported above
        out.append(f"rotation has determinant {det:.4g}, expected +1")
    return out

"""Scene format v1 validation: every problem of a scene folder at once, one line each, naming file and row.

Checks scene.json (exact v1 keys and types), cameras.parquet (columns, types, values, duplicates, paths that
stay inside the scene, files that exist and decode with the declared size) and gt_tracks.parquet when present.
Every number is checked against the physical bounds of :mod:`drops_core.bounds` (focal lengths and principal
points relative to the image size, coordinates, fps, frame and row counts), and one link policy holds for every
file, the scene's own three included: a symlink may not resolve outside the scene folder.
Image and mask files are checked without decoding their pixels (PNG/JPEG signature and intact end marker, then
OpenImageIO reads the header: size, bit depth, channels); depth EXRs are decoded in full because their values are
checked (float, finite, >= 0).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from drops_core import bounds
from drops_core.bounds import MAX_CAMERA_ROWS, MAX_IMAGE_SIDE, MAX_NUM_FRAMES
from drops_core.errors import InputError, SceneValidationError
from drops_core.io import read_table
from drops_core.scene.format import FORMAT_NAME, FORMAT_VERSION, SAFE_NAME_RULE, SCENE_FILES, SPLITS, is_safe_name

ROTATION_TOLERANCE = 1e-4
MAX_NAME_BYTES = 255  # the longest file or folder name (one path component) ext4, XFS, APFS and NTFS store
MAX_PATH_BYTES = 4095  # the longest path Linux opens (PATH_MAX less the terminating NUL)

_INT_COLUMNS = ("frame", "view", "width", "height")
_FLOAT_COLUMNS = ("fx", "fy", "cx", "cy")
_STRING_COLUMNS = ("split", "image")
_OPTIONAL_PATH_COLUMNS = ("mask", "depth")  # may be missing entirely (= all null)
_REQUIRED_CAMERA_COLUMNS = ("split", "frame", "view", "image", "width", "height", "fx", "fy", "cx", "cy", "w2c")


def validate_scene(root, raise_on_error: bool = False, check_files: bool = True) -> list[str]:
    """Check a scene folder against scene format v1 and return the list of problems ([] = valid).

    With ``raise_on_error`` a non-empty list raises :class:`SceneValidationError`. ``check_files=False`` skips
    opening the image/mask/depth files (paths are still checked to stay inside the scene)."""
    root = Path(root)
    problems: list[str] = []
    if not root.is_dir():
        problems.append(f"{root}: scene folder does not exist (expected a folder with scene.json and cameras.parquet)")
    else:
        _check_scene_files_inside(root, problems)
        meta = _check_scene_json(root, problems)
        n = meta.get("num_frames")
        num_frames = n if _is_int(n) and 0 < n <= MAX_NUM_FRAMES else None  # (out of bounds: already reported)
        _check_cameras(root, num_frames, check_files, problems)
        _check_gt_tracks(root, num_frames, problems)
    if raise_on_error and problems:
        raise SceneValidationError(root, problems)
    return problems


# ---------------------------------------------------------------------------------------------------- scene.json


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_scene_files_inside(root: Path, problems: list[str]) -> None:
    """The link policy, for the scene's own files as for the images: scene.json, cameras.parquet and
    gt_tracks.parquet may be symlinks only when they resolve inside the scene folder (one that leaves it is a
    problem, and is then not read)."""
    root_real = root.resolve()
    for name in SCENE_FILES:
        if (root / name).is_symlink():
            _inside(root, root_real, name, name, problems)


def _outside(root: Path, name: str) -> bool:
    """Whether the scene file ``name`` is a symlink that resolves outside ``root`` (reported by
    :func:`_check_scene_files_inside`; such a file is not read)."""
    p = root / name
    try:
        return p.is_symlink() and not p.resolve().is_relative_to(root.resolve())
    except (OSError, RuntimeError):  # a link loop: reported as unresolvable
        return True


def _check_scene_json(root: Path, problems: list[str]) -> dict:
    """Validate scene.json; returns the parsed dict ({} when unusable)."""
    path = root / "scene.json"
    where = "scene.json"
    if _outside(root, where):
        return {}
    if not path.is_file():
        problems.append(
            f'{where}: missing (expected {{"format": "{FORMAT_NAME}", "version": {FORMAT_VERSION}, '
            f'"name", "fps", "units": "meters", "num_frames", "background"}})'
        )
        return {}
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        problems.append(f"{where}: not valid JSON ({e})")
        return {}
    if not isinstance(meta, dict):
        problems.append(f"{where}: expected a JSON object, got {type(meta).__name__}")
        return {}
    required = ("format", "version", "name", "fps", "units", "num_frames", "background")
    for key in required:
        if key not in meta:
            problems.append(f"{where}: missing key '{key}'")
    if "format" in meta and meta["format"] != FORMAT_NAME:
        problems.append(f"{where}: 'format' is {meta['format']!r}, expected {FORMAT_NAME!r}")
    if "version" in meta and not (_is_int(meta["version"]) and meta["version"] == FORMAT_VERSION):
        problems.append(f"{where}: 'version' is {meta['version']!r}, expected the integer {FORMAT_VERSION}")
    if "name" in meta and not isinstance(meta["name"], str):
        problems.append(f"{where}: 'name' is {meta['name']!r}, expected a string")
    elif "name" in meta and not is_safe_name(meta["name"]):
        problems.append(
            f"{where}: 'name' is {ascii(meta['name'])}, expected {SAFE_NAME_RULE} (it names the scene's "
            "folders in the artifact store and outputs)"
        )
    if "units" in meta and meta["units"] != "meters":
        problems.append(f"{where}: 'units' is {meta['units']!r}, expected 'meters'")
    for key, rng in (("fps", bounds.FPS), ("num_frames", bounds.NUM_FRAMES)):
        problem = rng.problem(meta[key]) if key in meta else None
        if problem is not None:
            problems.append(f"{where}: '{key}' {problem}")
    _check_generator(meta, where, problems)
    if "background" in meta:
        bg = meta["background"]
        ok = bg is None or (
            isinstance(bg, list)
            and len(bg) == 3
            and all(_is_number(c) and math.isfinite(c) and 0.0 <= c <= 1.0 for c in bg)
        )
        if not ok:
            problems.append(f"{where}: 'background' is {bg!r}, expected null or [r, g, b] with values in 0..1")
    return meta


def _check_generator(meta: dict, where: str, problems: list[str]) -> None:
    """The optional ``generator`` block is an object; its ``scale`` (metres per unit of the source, read by
    prescan_3dgs to scale a trained PLY) is, when present and not null, a number within :data:`bounds.SCALE`."""
    if "generator" not in meta:
        return
    gen = meta["generator"]
    if not isinstance(gen, dict):
        problems.append(
            f"{where}: 'generator' is {_short(gen)}, expected an object describing how the scene was made "
            '(e.g. {"tool": "..."}) or no \'generator\' key'
        )
        return
    scale = gen.get("scale")
    problem = None if scale is None else bounds.SCALE.problem(scale)
    if problem is not None:
        problems.append(f"{where}: 'generator.scale' {problem}")


def _short(value) -> str:
    """``repr(value)`` cut to 60 characters (a problem is one line)."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


# ------------------------------------------------------------------------------------------------ cameras.parquet


def _kind_ok(typ: pa.DataType, kind: str) -> bool:
    """Whether an Arrow column type is acceptable for ``kind`` (int, float, string, path, matrix)."""
    if pa.types.is_null(typ):
        return kind == "path"  # an all-null optional column
    if kind == "int":
        return pa.types.is_integer(typ)
    if kind == "float":
        return pa.types.is_floating(typ) or pa.types.is_integer(typ)
    if kind in ("string", "path"):
        return pa.types.is_string(typ) or pa.types.is_large_string(typ)
    if kind == "matrix":
        return (pa.types.is_list(typ) or pa.types.is_large_list(typ) or pa.types.is_fixed_size_list(typ)) and (
            pa.types.is_floating(typ.value_type) or pa.types.is_integer(typ.value_type)
        )
    raise ValueError(kind)


_EXPECTED = {
    **{c: ("int", "an integer (int32)") for c in _INT_COLUMNS},
    **{c: ("float", "a float (float64)") for c in _FLOAT_COLUMNS},
    **{c: ("string", "a string") for c in _STRING_COLUMNS},
    **{c: ("path", "a string or null") for c in _OPTIONAL_PATH_COLUMNS},
    "w2c": ("matrix", "a list of 16 float64"),
}


def _read_or_report(path: Path, where: str, problems: list[str]):
    """The Parquet table at ``path``, or None with the reason appended to ``problems``."""
    try:
        return read_table(path)
    except InputError as e:
        problems.append(f"{where}: cannot be read ({e})")
        return None


def _check_cameras(root: Path, num_frames: int | None, check_files: bool, problems: list[str]) -> None:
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
    if _outside(root, where):
        return None
    if not path.is_file():
        problems.append(f"{where}: missing (expected one row per image, see docs/scene-format.md)")
        return None
    return _read_or_report(path, where, problems)


def _usable_camera_columns(table: pa.Table, where: str, problems: list[str]) -> set[str]:
    """Report missing required columns and columns of the wrong type; return the columns present with the
    expected type (only those are checked row by row)."""
    names = set(table.column_names)
    for col in _REQUIRED_CAMERA_COLUMNS:
        if col not in names:
            problems.append(f"{where}: missing column '{col}' ({_EXPECTED[col][1]})")
    usable = set()
    for col, (kind, desc) in _EXPECTED.items():
        if col in names:
            typ = table.schema.field(col).type
            if _kind_ok(typ, kind):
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
        if col in _OPTIONAL_PATH_COLUMNS:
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
    for col in _FLOAT_COLUMNS:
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
    if not (_is_int(w) and _is_int(h) and 0 < w <= MAX_IMAGE_SIDE and 0 < h <= MAX_IMAGE_SIDE):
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
    for col in ("image", "mask", "depth"):
        if col not in cols:
            continue
        for i, rel in enumerate(cols[col]):
            if rel is None or (col != "image" and rel == ""):
                continue
            label = f"{row_label(i)}: {col} '{rel}'"
            file = _inside(root, root_real, rel, label, problems)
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
                msgs = _depth_problems(file, w, h)
            else:
                msgs = _image_problems(file, w, h, mask=(col == "mask"))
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


def _inside(root: Path, root_real: Path, rel: str, label: str, problems: list[str]) -> Path | None:
    """Resolve a scene-relative path; None (and a problem) if it is absolute, uses '..' or leaves the scene."""
    if rel == "":
        problems.append(f"{label}: path is empty")
        return None
    pure = Path(rel)
    if pure.is_absolute() or rel.startswith(("/", "\\")) or (len(rel) > 1 and rel[1] == ":"):
        problems.append(f"{label} is an absolute path; paths must be relative to the scene folder")
        return None
    if ".." in pure.parts or ".." in rel.replace("\\", "/").split("/"):
        problems.append(f"{label} uses '..'; paths must stay inside the scene folder")
        return None
    too_long = [c for c in pure.parts if len(os.fsencode(c)) > MAX_NAME_BYTES]
    if too_long or len(os.fsencode(str(root / pure))) > MAX_PATH_BYTES:
        what = f"a {len(os.fsencode(too_long[0]))}-byte name" if too_long else "a path too long"
        problems.append(
            f"{label[:160]}{'...' if len(label) > 160 else ''} has {what} (at most {MAX_NAME_BYTES} bytes per "
            f"name, {MAX_PATH_BYTES} per path); rename the file"
        )
        return None
    file = root / pure
    try:
        real = file.resolve()
    except (OSError, RuntimeError) as e:
        problems.append(f"{label} cannot be resolved ({e})")
        return None
    if not real.is_relative_to(root_real):
        problems.append(
            f"{label} resolves to {real}, outside the scene folder (a symlink out of the scene); copy the file "
            "into the scene folder"
        )
        return None
    return file


# ------------------------------------------------------------------------------------------------------- files

_SIGNATURES = {"PNG": b"\x89PNG\r\n\x1a\n", "JPEG": b"\xff\xd8"}  # how each file starts
_TAIL_BYTES = 32  # how much of a file's end is searched for its end marker


def _image_header(path: Path):
    """(width, height, bit depth, channels) of a PNG/JPEG without decoding its pixels: the file's first bytes say
    which of the two it is, its last bytes must hold the format's end marker (else it is truncated), and
    OpenImageIO reads the header. Raises ValueError naming what is wrong."""
    import OpenImageIO as oiio

    with open(path, "rb") as f:
        head = f.read(8)
        f.seek(0, 2)
        f.seek(max(0, f.tell() - _TAIL_BYTES))
        tail = f.read()
    kind = next((name for name, signature in _SIGNATURES.items() if head.startswith(signature)), None)
    if kind is None:
        raise ValueError("not a PNG or JPEG file")
    if kind == "PNG" and not tail.endswith(b"IEND\xaeB`\x82"):  # the IEND chunk and its CRC
        raise ValueError("truncated PNG (no IEND chunk at the end)")
    if kind == "JPEG" and b"\xff\xd9" not in tail:  # end-of-image, possibly followed by padding
        raise ValueError("truncated JPEG (no end-of-image marker)")
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        reason = " ".join(oiio.geterror().split())  # (one line: a problem is one line)
        raise ValueError(f"corrupt {kind} ({reason})")
    try:
        spec = inp.spec()
    finally:
        inp.close()
    return spec.width, spec.height, spec.format.size() * 8, spec.nchannels


def _image_problems(path: Path, width, height, mask: bool) -> list[str]:
    """Problems of an image (or, with ``mask``, a mask) file: not a PNG/JPEG or truncated, not 8-bit, or a size
    other than the row's ``width`` × ``height``."""
    what = "8-bit PNG mask (>127 = object)" if mask else "8-bit RGB PNG/JPEG"
    try:
        w, h, depth, channels = _image_header(path)
    except (OSError, ValueError) as e:
        return [f"cannot be decoded as an {what}: {e}"]
    out = []
    if depth != 8:
        out.append(f"has {depth}-bit channels, expected an {what}")
    if channels not in (1, 2, 3, 4):
        out.append(f"has an unsupported colour type, expected an {what}")
    if width is not None and height is not None and (w, h) != (width, height):
        out.append(f"is {w}×{h} pixels but the row says width={width}, height={height}")
    return out


def _depth_problems(path: Path, width, height) -> list[str]:
    """Problems of a depth file: not a one-channel float OpenEXR of the row's size, or values that are not
    finite or negative (the pixels are decoded, after the size check)."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        return [f"cannot be decoded as a float32 EXR ({oiio.geterror()})"]
    try:
        spec = inp.spec()
        fmt = str(spec.format)
        file_format = inp.format_name()
        if (spec.width, spec.height) != (width, height):  # checked before decoding: a header may claim any size
            return [f"is {spec.width}×{spec.height} pixels but the row says width={width}, height={height}"]
        data = inp.read_image(0, 0, 0, 1, "float")
    finally:
        inp.close()
    out = []
    if file_format != "openexr":
        out.append(f"is a {file_format} file, expected a float32 OpenEXR")
    if fmt not in ("float", "half"):
        out.append(f"has pixel type {fmt}, expected float32")
    if spec.nchannels != 1:
        out.append(f"has {spec.nchannels} channels, expected 1 (metric z)")
    if data is None:
        out.append("pixel data cannot be decoded")
        return out
    d = np.asarray(data, dtype=np.float32)
    bad = ~np.isfinite(d)
    if bad.any():
        out.append(f"has {int(bad.sum())} non-finite values (NaN/inf); use 0 for invalid pixels")
    neg = np.sum(d[~bad] < 0)
    if neg:
        out.append(f"has {int(neg)} negative values; depth is metric z >= 0 (0 = invalid)")
    far = np.sum(d[~bad] > bounds.MAX_COORDINATE)
    if far:
        out.append(f"has {int(far)} values beyond {bounds.MAX_COORDINATE:g} (metres); use 0 for invalid pixels")
    return out


# --------------------------------------------------------------------------------------------- gt_tracks.parquet


def _check_gt_tracks(root: Path, num_frames: int | None, problems: list[str]) -> None:
    """Validate gt_tracks.parquet when present: its size, columns and types, no nulls, x/y/z finite and within
    :data:`drops_core.bounds.MAX_COORDINATE`, frames in range, unique (track, frame). Columns are read one or two
    at a time (:class:`_Columns`), so the check holds a fraction of the table."""
    where = "gt_tracks.parquet"
    path = root / where
    if not path.exists() or _outside(root, where):
        return
    table = _gt_track_table(path, where, problems)
    if table is None:
        return
    try:
        usable = _gt_track_columns(table, where, problems)
        _check_gt_track_values(table, usable, num_frames, where, problems)
        _check_gt_track_duplicates(table, usable, where, problems)
        _check_gt_track_cells(table, usable, num_frames, where, problems)
    except InputError as e:  # a column that does not decode
        problems.append(f"{where}: cannot be read ({e})")


class _Columns:
    """The columns of a Parquet file, each read when first asked for; only the last two are held."""

    def __init__(self, path: Path, schema: pa.Schema):
        self.path, self.schema, self.column_names = path, schema, schema.names
        self._held: dict = {}

    def column(self, name: str) -> pa.ChunkedArray:
        if name not in self._held:
            if len(self._held) >= 2:
                self._held.pop(next(iter(self._held)))
            self._held[name] = read_table(self.path, columns=[name]).column(0)
        return self._held[name]


def _gt_track_table(path: Path, where: str, problems: list[str]) -> _Columns | None:
    """The table's columns, lazily, once its footer reads and its row count is within
    :data:`drops_core.bounds.MAX_GT_TRACK_ROWS` (nothing decoded yet); else a problem and None."""
    import pyarrow.parquet as pq

    try:
        meta = pq.ParquetFile(path)
        rows, schema = meta.metadata.num_rows, meta.schema_arrow
    except (OSError, pa.ArrowException) as e:
        problems.append(f"{where}: cannot be read (not a Parquet table: {' '.join(str(e).split())})")
        return None
    if rows > bounds.MAX_GT_TRACK_ROWS:
        problems.append(
            f"{where}: has {rows} rows, more than the {bounds.MAX_GT_TRACK_ROWS} (track, frame) rows a scene may "
            "hold; keep a subset of the tracks (evaluation needs a few thousand)"
        )
        return None
    return _Columns(path, schema)


def _gt_track_columns(table: _Columns, where: str, problems: list[str]) -> set:
    """Report missing or mistyped track/frame/x/y/z columns and a non-bool or null 'visible'; returns the
    columns among track/frame/x/y/z that are present with the right type."""
    expected = {"track": "int", "frame": "int", "x": "float", "y": "float", "z": "float"}
    names = set(table.column_names)
    usable = set()
    for col, kind in expected.items():
        if col not in names:
            problems.append(
                f"{where}: missing column '{col}' "
                f"({'an integer (int32)' if kind == 'int' else 'a float (float64), world metres'})"
            )
            continue
        typ = table.schema.field(col).type
        if _kind_ok(typ, kind):
            usable.add(col)
        else:
            problems.append(
                f"{where}: column '{col}' has type {typ}, expected "
                f"{'an integer (int32)' if kind == 'int' else 'a float (float64)'}"
            )
    if "visible" in names and not pa.types.is_boolean(table.schema.field("visible").type):
        problems.append(f"{where}: column 'visible' has type {table.schema.field('visible').type}, expected bool")
    elif "visible" in names and table.column("visible").null_count:
        problems.append(f"{where}: column 'visible' has {table.column('visible').null_count} null values")
    return usable


def _check_gt_track_values(
    table: _Columns, usable: set, num_frames: int | None, where: str, problems: list[str]
) -> None:
    """Report nulls in the usable columns, non-finite x/y/z and frames outside 0..num_frames-1 (negative ones
    when num_frames is None)."""
    for col in usable:
        arr = table.column(col)
        if arr.null_count:
            problems.append(f"{where}: column '{col}' has {arr.null_count} null values")
            continue
        v = arr.to_numpy()
        if col in ("x", "y", "z"):
            v = v.astype(np.float64, copy=False)
            bad = np.nonzero(~np.isfinite(v))[0]
            far = np.nonzero(np.abs(np.where(np.isfinite(v), v, 0.0)) > bounds.MAX_COORDINATE)[0]
            if len(bad):
                problems.append(f"{where}: column '{col}' has {len(bad)} non-finite values (first at row {bad[0]})")
            if len(far):
                problems.append(
                    f"{where}: column '{col}' has {len(far)} values beyond ±{bounds.MAX_COORDINATE:g} scene units "
                    f"(metres; first at row {far[0]}: {float(v[far[0]]):g}); move the world origin near the object"
                )
        elif col == "frame":
            upper = num_frames if num_frames is not None else np.iinfo(np.int64).max
            out = np.nonzero((v < 0) | (v >= upper))[0]
            if len(out):
                allowed = f"0..{num_frames - 1}" if num_frames is not None else ">= 0"
                problems.append(
                    f"{where}: {len(out)} rows have a frame outside {allowed} (first: row {out[0]}, frame {v[out[0]]})"
                )


def _check_gt_track_cells(table: _Columns, usable: set, num_frames: int | None, where: str, problems: list) -> None:
    """num_frames × distinct tracks (the [T, K, 3] array the evaluation holds) is within
    :data:`drops_core.bounds.MAX_GT_TRACK_CELLS`."""
    if "track" not in usable or num_frames is None or table.column("track").null_count:
        return
    k = len(pc.unique(table.column("track")))
    if k * num_frames > bounds.MAX_GT_TRACK_CELLS:
        problems.append(
            f"{where}: {k} distinct tracks × {num_frames} frames is more than {bounds.MAX_GT_TRACK_CELLS} track "
            "positions; keep a subset of the tracks (evaluation needs a few thousand)"
        )


def _check_gt_track_duplicates(table: _Columns, usable: set, where: str, problems: list[str]) -> None:
    """Report (track, frame) pairs that occur more than once (when both columns are usable and null-free). The
    pair is one int64 key, sorted once (no per-row objects: a 10-million-row table costs a few hundred MB)."""
    if {"track", "frame"} <= usable and not table.column("track").null_count and not table.column("frame").null_count:
        t = table.column("track").to_numpy().astype(np.int64)
        f = table.column("frame").to_numpy().astype(np.int64)
        key = (t - t.min()) * (int(f.max() - f.min()) + 1) + (f - f.min())  # (frames are bounded, tracks int32)
        order = np.argsort(key, kind="stable")
        repeat = np.nonzero(key[order][1:] == key[order][:-1])[0]
        if len(repeat):
            i = int(order[repeat].min())
            problems.append(f"{where}: {len(repeat)} duplicate (track, frame) rows (first: track {t[i]}, frame {f[i]})")

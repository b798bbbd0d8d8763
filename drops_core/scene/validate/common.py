"""What the validator's checks share: JSON value types, Arrow column kinds, the link policy (paths stay inside the
scene folder) and reading a table with the reason it cannot be read."""

from __future__ import annotations

import os
from pathlib import Path

import pyarrow as pa

from drops_core.errors import InputError
from drops_core.io import read_table

MAX_NAME_BYTES = 255  # the longest file or folder name (one path component) ext4, XFS, APFS and NTFS store
MAX_PATH_BYTES = 4095  # the longest path Linux opens (PATH_MAX less the terminating NUL)


def is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def short(value) -> str:
    """``repr(value)`` cut to 60 characters (a problem is one line)."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


KIND_ORDER = ("int", "float", "string", "path", "matrix", "bool")  # the order columns are checked in, kind by kind


def schema_kind(typ: pa.DataType, optional: bool = False) -> str:
    """The kind (see :func:`kind_ok`) a column whose spec type is ``typ`` is checked as: int, float, string, matrix
    (a list) or bool; an ``optional`` string column is a "path" (it may also be all null)."""
    if pa.types.is_integer(typ):
        return "int"
    if pa.types.is_floating(typ):
        return "float"
    if pa.types.is_string(typ):
        return "path" if optional else "string"
    if pa.types.is_list(typ):
        return "matrix"
    if pa.types.is_boolean(typ):
        return "bool"
    raise ValueError(f"no column kind for {typ}")


def kind_ok(typ: pa.DataType, kind: str) -> bool:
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


def outside(root: Path, name: str) -> bool:
    """Whether the scene file ``name`` is a symlink that resolves outside ``root`` (reported by
    :func:`check_scene_files_inside`; such a file is not read)."""
    p = root / name
    try:
        return p.is_symlink() and not p.resolve().is_relative_to(root.resolve())
    except (OSError, RuntimeError):  # a link loop: reported as unresolvable
        return True


def inside(root: Path, root_real: Path, rel: str, label: str, problems: list[str]) -> Path | None:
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


def read_or_report(path: Path, where: str, problems: list[str]):
    """The Parquet table at ``path``, or None with the reason appended to ``problems``."""
    try:
        return read_table(path)
    except InputError as e:
        problems.append(f"{where}: cannot be read ({e})")
        return None

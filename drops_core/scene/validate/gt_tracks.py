"""gt_tracks.parquet (when present): its size, columns and types (from
:data:`drops_core.scene.spec.GT_TRACK_SCHEMA`), no nulls, coordinates finite and bounded, frames in range, unique
(track, frame)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from drops_core import bounds
from drops_core.errors import InputError
from drops_core.io import read_table
from drops_core.scene.spec import GT_TRACK_SCHEMA, OPTIONAL_GT_TRACK_COLUMNS
from drops_core.scene.validate.common import kind_ok, outside, schema_kind

# The required columns of the spec's GT_TRACK_SCHEMA and their kinds (track, frame: int; x, y, z: float).
_KINDS = {f.name: schema_kind(f.type) for f in GT_TRACK_SCHEMA if f.name not in OPTIONAL_GT_TRACK_COLUMNS}
_COORDINATE_COLUMNS = tuple(c for c, k in _KINDS.items() if k == "float")  # x, y, z (world metres)


def check_gt_tracks(root: Path, num_frames: int | None, problems: list[str]) -> None:
    """Validate gt_tracks.parquet when present: its size, columns and types, no nulls, x/y/z finite and within
    :data:`drops_core.bounds.MAX_COORDINATE`, frames in range, unique (track, frame). Columns are read one or two
    at a time (:class:`_Columns`), so the check holds a fraction of the table."""
    where = "gt_tracks.parquet"
    path = root / where
    if not path.exists() or outside(root, where):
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
    expected = _KINDS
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
        if kind_ok(typ, kind):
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
        if col in _COORDINATE_COLUMNS:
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

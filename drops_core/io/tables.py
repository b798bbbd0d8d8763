"""Parquet tables through pyarrow. Tables are written with an explicit schema so column types are a contract."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from drops_core.errors import InputError
from drops_core.io.checked import checked_write


def write_table(path, table: pa.Table | dict, schema: pa.Schema | None = None) -> Path:
    """Write a pyarrow Table (or a dict of columns, cast to ``schema``) to Parquet (a failed write raises
    DiskWriteError and leaves no partial file)."""
    path = Path(path)
    if isinstance(table, dict):
        table = pa.table(table, schema=schema) if schema is not None else pa.table(table)
    elif schema is not None:
        table = table.cast(schema)
    path.parent.mkdir(parents=True, exist_ok=True)
    with checked_write(path):
        pq.write_table(table, str(path))
    return path


def read_table(path, columns=None) -> pa.Table:
    """Read a Parquet file; a missing or corrupt file raises InputError naming it."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"table not found: {path}")
    try:
        return pq.read_table(str(path), columns=columns)
    except Exception as e:  # pyarrow raises several types for corrupt files
        raise InputError(f"cannot read Parquet table {path}: {e}") from e

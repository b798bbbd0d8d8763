"""File formats used between stages: EXR (images, depth, grids), PNG (previews), Parquet (tables).

Every reader raises :class:`drops_core.errors.InputError` naming the file and the fix, never a bare traceback.
"""

from drops_core.io.exr import read_exr, write_exr
from drops_core.io.images import read_image, read_mask, write_png
from drops_core.io.tables import read_table, write_table

__all__ = ["read_exr", "write_exr", "read_image", "read_mask", "write_png", "read_table", "write_table"]

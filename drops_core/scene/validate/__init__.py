"""Scene format v1 validation: every problem of a scene folder at once, one line each, naming file and row.

Modules by concern: ``scene_json``, ``cameras`` (cameras.parquet), ``files`` (the images, masks and depth maps
the rows name), ``gt_tracks``, ``common`` (types, the link policy); the columns and constants they check come from
:mod:`drops_core.scene.spec`.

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

from pathlib import Path

from drops_core.bounds import MAX_NUM_FRAMES
from drops_core.errors import SceneValidationError
from drops_core.scene.validate.cameras import check_cameras
from drops_core.scene.validate.common import is_int
from drops_core.scene.validate.gt_tracks import check_gt_tracks
from drops_core.scene.validate.scene_json import check_scene_files_inside, check_scene_json

__all__ = ["validate_scene"]


def validate_scene(root, raise_on_error: bool = False, check_files: bool = True) -> list[str]:
    """Check a scene folder against scene format v1 and return the list of problems ([] = valid).

    With ``raise_on_error`` a non-empty list raises :class:`SceneValidationError`. ``check_files=False`` skips
    opening the image/mask/depth files (paths are still checked to stay inside the scene)."""
    root = Path(root)
    problems: list[str] = []
    if not root.is_dir():
        problems.append(f"{root}: scene folder does not exist (expected a folder with scene.json and cameras.parquet)")
    else:
        check_scene_files_inside(root, problems)
        meta = check_scene_json(root, problems)
        n = meta.get("num_frames")
        num_frames = n if is_int(n) and 0 < n <= MAX_NUM_FRAMES else None  # (out of bounds: already reported)
        check_cameras(root, num_frames, check_files, problems)
        check_gt_tracks(root, num_frames, problems)
    if raise_on_error and problems:
        raise SceneValidationError(root, problems)
    return problems

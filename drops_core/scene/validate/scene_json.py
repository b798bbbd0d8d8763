"""scene.json (exact v1 keys and types) and the link policy for the scene's own three files."""

from __future__ import annotations

import json
import math
from pathlib import Path

from drops_core import bounds
from drops_core.scene.spec import (
    FORMAT_NAME,
    FORMAT_VERSION,
    SAFE_NAME_RULE,
    SCENE_FILES,
    SCENE_JSON_KEYS,
    UNITS,
    is_safe_name,
)
from drops_core.scene.validate.common import inside, is_int, is_number, outside, short


def check_scene_files_inside(root: Path, problems: list[str]) -> None:
    """The link policy, for the scene's own files as for the images: scene.json, cameras.parquet and
    gt_tracks.parquet may be symlinks only when they resolve inside the scene folder (one that leaves it is a
    problem, and is then not read)."""
    root_real = root.resolve()
    for name in SCENE_FILES:
        if (root / name).is_symlink():
            inside(root, root_real, name, name, problems)


def check_scene_json(root: Path, problems: list[str]) -> dict:
    """Validate scene.json; returns the parsed dict ({} when unusable)."""
    path = root / "scene.json"
    where = "scene.json"
    if outside(root, where):
        return {}
    if not path.is_file():
        problems.append(
            f'{where}: missing (expected {{"format": "{FORMAT_NAME}", "version": {FORMAT_VERSION}, '
            f'"name", "fps", "units": "{UNITS}", "num_frames", "background"}})'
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
    for key in SCENE_JSON_KEYS:
        if key not in meta:
            problems.append(f"{where}: missing key '{key}'")
    if "format" in meta and meta["format"] != FORMAT_NAME:
        problems.append(f"{where}: 'format' is {meta['format']!r}, expected {FORMAT_NAME!r}")
    if "version" in meta and not (is_int(meta["version"]) and meta["version"] == FORMAT_VERSION):
        problems.append(f"{where}: 'version' is {meta['version']!r}, expected the integer {FORMAT_VERSION}")
    if "name" in meta and not isinstance(meta["name"], str):
        problems.append(f"{where}: 'name' is {meta['name']!r}, expected a string")
    elif "name" in meta and not is_safe_name(meta["name"]):
        problems.append(
            f"{where}: 'name' is {ascii(meta['name'])}, expected {SAFE_NAME_RULE} (it names the scene's "
            "folders in the artifact store and outputs)"
        )
    if "units" in meta and meta["units"] != UNITS:
        problems.append(f"{where}: 'units' is {meta['units']!r}, expected {UNITS!r}")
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
            and all(is_number(c) and math.isfinite(c) and 0.0 <= c <= 1.0 for c in bg)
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
            f"{where}: 'generator' is {short(gen)}, expected an object describing how the scene was made "
            '(e.g. {"tool": "..."}) or no \'generator\' key'
        )
        return
    scale = gen.get("scale")
    problem = None if scale is None else bounds.SCALE.problem(scale)
    if problem is not None:
        problems.append(f"{where}: 'generator.scale' {problem}")

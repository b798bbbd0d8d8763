"""``bbox.json`` (stage ``virtual_stereo``; read by ``canonical_refine``): the foreground box of the pre-scan
Gaussians and the margin-expanded box the virtual cameras frame.

One JSON object: ``min``, ``max``, ``centre`` (each [3], world metres) and ``diagonal`` (metres) of the foreground
box, and ``camera_box`` with the same four fields for the expanded box. ``centre`` and ``diagonal`` follow from
``min`` and ``max``; the reader rebuilds both boxes from those.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from drops_core.errors import InputError
from drops_core.geometry import BBox

FILE = "bbox.json"


@dataclass(frozen=True)
class ForegroundBoxes:
    box: BBox  # the foreground Gaussians' box
    camera_box: BBox  # that box grown by virtual_stereo.margin: what the virtual cameras frame


def box_json(box: BBox) -> dict:
    """One box as ``{min, max, centre, diagonal}`` (plain floats)."""
    return {
        "min": [float(v) for v in box.min],
        "max": [float(v) for v in box.max],
        "centre": [float(v) for v in box.centre],
        "diagonal": box.diagonal,
    }


def write_bbox(path, box: BBox, camera_box: BBox) -> Path:
    """Write ``bbox.json`` (indented) for the foreground ``box`` and the ``camera_box``."""
    path = Path(path)
    doc = box_json(box)
    doc["camera_box"] = box_json(camera_box)
    path.write_text(json.dumps(doc, indent=2) + "\n")
    return path


def read_bbox(folder) -> ForegroundBoxes:
    """The boxes of ``folder/bbox.json``; a missing file or one without ``min``/``max`` raises InputError."""
    path = Path(folder) / FILE
    if not path.is_file():
        raise InputError(f"{path} not found: the virtual_stereo artifact writes it; re-run virtual_stereo")
    doc = json.loads(path.read_text())
    try:
        return ForegroundBoxes(_box(doc), _box(doc["camera_box"]))
    except (KeyError, TypeError, ValueError):
        raise InputError(
            f"{path}: not a virtual_stereo bbox.json (min, max and camera_box.min/max, each 3 numbers)"
        ) from None


def _box(doc: dict) -> BBox:
    lo, hi = tuple(float(v) for v in doc["min"]), tuple(float(v) for v in doc["max"])
    if len(lo) != 3 or len(hi) != 3:
        raise ValueError("a box corner has 3 coordinates")
    return BBox(lo, hi)

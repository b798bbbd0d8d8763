"""``holdout.json`` (stage ``prescan_3dgs``; read by ``canonical_refine``): the pre-scan views held out for evaluation.

One JSON object ``{"every": N, "indices": [0, N, 2N, …], "keys": [[split, frame, view], …]}``: every N-th view
(``every``, 0 = none) of the pre-scan list sorted by (frame, view), as indices into that list and as scene rows.
"""

from __future__ import annotations

import json
from pathlib import Path

from drops_core.errors import InputError

FILE = "holdout.json"
FIELDS = ("every", "indices", "keys")


def write_holdout(path, every: int, indices: list[int], keys: list[tuple]) -> Path:
    """Write ``holdout.json``: the hold-out rule ``every``, the held-out ``indices`` and their row ``keys``."""
    path = Path(path)
    path.write_text(json.dumps({"every": int(every), "indices": list(indices), "keys": [list(k) for k in keys]}) + "\n")
    return path


def read_holdout(folder, num_views: int) -> list[int]:
    """The held-out indices (sorted) from ``folder/holdout.json`` as :func:`write_holdout` writes it, into a
    pre-scan list of ``num_views`` views. A missing file, another layout or an index outside that list raises
    :class:`InputError`."""
    path = Path(folder) / FILE
    if not path.is_file():
        raise InputError(f"{path} not found: the prescan_3dgs artifact writes it; re-run prescan_3dgs")
    doc = json.loads(path.read_text())
    if (
        not isinstance(doc, dict)
        or sorted(doc) != sorted(FIELDS)
        or not isinstance(doc["indices"], list)
        or not all(type(i) is int for i in doc["indices"])
    ):
        raise InputError(
            f"{path}: not a prescan_3dgs holdout.json (expected an object with {', '.join(FIELDS)}, "
            f"indices a list of integers)"
        )
    outside = [i for i in doc["indices"] if not 0 <= i < num_views]
    if outside:
        raise InputError(
            f"{path}: held-out indices {outside} are outside the {num_views} pre-scan views (an "
            f"artifact of another scene?)"
        )
    return sorted(doc["indices"])

"""drops world axes → the exported files' axes: +Y up, metres, right-handed (glTF 2.0's convention; the USD file
uses the same and says ``upAxis = "Y"``).

The drops world frame is any right-handed frame (scene format v1); its up axis is a signed world axis: given
(``+x`` .. ``-z``), or ``auto``: the signed axis nearest to minus the mean image-down axis of the scene's
reference cameras (the test views, else the video; the orbit video's up). The conversion is a proper rotation that
sends that axis to +Y (a permutation with signs, so it is exact in floating point); for ``+z`` (the demo's):
``(x, y, z) → (x, z, −y)``.
"""

from __future__ import annotations

import numpy as np

from drops_core.errors import InputError

AXES = {"+x": (0, 1.0), "-x": (0, -1.0), "+y": (1, 1.0), "-y": (1, -1.0), "+z": (2, 1.0), "-z": (2, -1.0)}

# world up → rotation [3, 3] (rows: the file's x, y, z in world coordinates); each sends up to +Y, det = +1
_TO_Y_UP = {
    "+x": ((0, -1, 0), (1, 0, 0), (0, 0, 1)),
    "-x": ((0, 1, 0), (-1, 0, 0), (0, 0, 1)),
    "+y": ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
    "-y": ((1, 0, 0), (0, -1, 0), (0, 0, -1)),
    "+z": ((1, 0, 0), (0, 0, 1), (0, -1, 0)),
    "-z": ((1, 0, 0), (0, 0, -1), (0, 1, 0)),
}


def up_axis(world_up: str, scene=None) -> str:
    """The signed world axis that is up: ``world_up`` itself, or for ``auto`` the one nearest the cameras' up."""
    if world_up in AXES:
        return world_up
    if world_up != "auto":
        raise InputError(f"export.world_up {world_up!r}: expected auto or one of {', '.join(AXES)}")
    from drops_core.viz.orbit import reference_cameras

    cams = reference_cameras(scene) if scene is not None else []
    if not cams:
        return "+z"
    up = -np.mean([np.linalg.inv(c.w2c)[:3, 1] for c in cams], 0)  # minus the mean image-down axis, world
    i = int(np.argmax(np.abs(up)))
    return f"{'+' if up[i] >= 0 else '-'}{'xyz'[i]}"


def to_y_up(world_up: str) -> np.ndarray:
    """[3, 3] rotation R with ``file = R @ world`` (see the module docstring); ``world_up`` a signed axis."""
    return np.asarray(_TO_Y_UP[world_up], dtype=np.float64)


def convert(points: np.ndarray, R: np.ndarray) -> np.ndarray:
    """[..., 3] world points → the file's axes (float32)."""
    return (np.asarray(points, np.float64) @ R.T).astype(np.float32)

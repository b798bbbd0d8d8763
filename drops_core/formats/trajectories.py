"""``trajectories.parquet``: every exported Gaussian's pose at every frame (written by dmp_fit and export, read by
evaluate, export, the viewer and drops_core.dynamic.DynamicModel).

Columns (TRAJECTORY_SCHEMA), frame-major rows: ``gaussian`` int32 (row of canonical_gaussians.parquet), ``frame``
int32, ``x``, ``y``, ``z`` float32 (world metres), ``qw``, ``qx``, ``qy``, ``qz`` float32 (the Gaussian's world
orientation at that frame).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import torch

from drops_core.bounds import MAX_COUNT, MAX_NUM_FRAMES
from drops_core.errors import InputError
from drops_core.io import read_table, write_table

TRAJECTORY_SCHEMA = pa.schema(
    [
        ("gaussian", pa.int32()),
        ("frame", pa.int32()),
        ("x", pa.float32()),
        ("y", pa.float32()),
        ("z", pa.float32()),
        ("qw", pa.float32()),
        ("qx", pa.float32()),
        ("qy", pa.float32()),
        ("qz", pa.float32()),
    ]
)


def write_trajectories(path, means: torch.Tensor, quats: torch.Tensor) -> Path:
    """means [T, N, 3], quats [T, N, 4] → trajectories.parquet (frame-major rows)."""
    T, N, _ = means.shape
    m = means.detach().cpu().numpy().astype(np.float32).reshape(T * N, 3)
    q = quats.detach().cpu().numpy().astype(np.float32).reshape(T * N, 4)
    cols = {
        "gaussian": np.tile(np.arange(N, dtype=np.int32), T),
        "frame": np.repeat(np.arange(T, dtype=np.int32), N),
        "x": m[:, 0],
        "y": m[:, 1],
        "z": m[:, 2],
        "qw": q[:, 0],
        "qx": q[:, 1],
        "qy": q[:, 2],
        "qz": q[:, 3],
    }
    return write_table(path, cols, TRAJECTORY_SCHEMA)


def read_trajectories(path, num_gaussians: int | None = None):
    """trajectories.parquet → (means [T, N, 3], quats [T, N, 4]) float32 tensors; N is ``num_gaussians``, else one
    more than the largest ``gaussian`` id. The ids are checked before anything is allocated (:func:`_extent`)."""
    t = read_table(path)
    g = t.column("gaussian").to_numpy().astype(np.int64)
    f = t.column("frame").to_numpy().astype(np.int64)
    T, N = _extent(path, f, g, num_gaussians)
    means = np.zeros((T, N, 3), np.float32)
    quats = np.zeros((T, N, 4), np.float32)
    means[f, g] = np.stack([t.column(k).to_numpy() for k in ("x", "y", "z")], 1)
    quats[f, g] = np.stack([t.column(k).to_numpy() for k in ("qw", "qx", "qy", "qz")], 1)
    if not (np.isfinite(means).all() and np.isfinite(quats).all()):
        raise InputError(f"{path}: non-finite positions or orientations (NaN / inf)")
    return torch.from_numpy(means), torch.from_numpy(quats)


def _extent(path, f: np.ndarray, g: np.ndarray, num_gaussians: int | None) -> tuple[int, int]:
    """(T, N) of a trajectories table: frames in 0..MAX_NUM_FRAMES-1, Gaussian ids in 0..N-1 (N at most
    MAX_COUNT), and a row for every frame of every Gaussian that has rows (extra Gaussians of ``num_gaussians`` stay
    at zero) — so the arrays are about the table's size (a frame id of 10⁹ would otherwise allocate terabytes).
    Else InputError naming the file."""
    if len(f) == 0:
        raise InputError(f"{path}: no rows (re-run the stage that wrote it)")
    T = int(f.max()) + 1
    N = int(num_gaussians if num_gaussians is not None else g.max() + 1)
    if f.min() < 0 or T > MAX_NUM_FRAMES:
        raise InputError(f"{path}: frame ids {f.min()}..{f.max()} are outside 0..{MAX_NUM_FRAMES - 1}")
    if g.min() < 0 or g.max() >= N or N > MAX_COUNT:
        raise InputError(f"{path}: Gaussian ids {g.min()}..{g.max()} are outside 0..{min(N, MAX_COUNT) - 1}")
    present = int(g.max()) + 1
    if T * present > len(f):
        raise InputError(
            f"{path}: {len(f)} rows cannot hold {T} frames × {present} Gaussians (every Gaussian needs a row at "
            "every frame); the file is truncated or was not written by drops"
        )
    return T, N

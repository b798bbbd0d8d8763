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
    more than the largest ``gaussian`` id."""
    t = read_table(path)
    g = t.column("gaussian").to_numpy().astype(np.int64)
    f = t.column("frame").to_numpy().astype(np.int64)
    N = int(num_gaussians if num_gaussians is not None else g.max() + 1)
    T = int(f.max() + 1)
    means = np.zeros((T, N, 3), np.float32)
    quats = np.zeros((T, N, 4), np.float32)
    means[f, g] = np.stack([t.column(k).to_numpy() for k in ("x", "y", "z")], 1)
    quats[f, g] = np.stack([t.column(k).to_numpy() for k in ("qw", "qx", "qy", "qz")], 1)
    return torch.from_numpy(means), torch.from_numpy(quats)

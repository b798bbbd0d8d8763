"""A fitted dynamic model as files: the exported canonical Gaussians plus their per-frame trajectories.

This is the contract between the DMP fit and everything that renders or evaluates the result (evaluate, render,
export). A ``dmp_fit`` artifact holds:

* ``canonical_gaussians.parquet``: the N exported Gaussians (GaussianSet; the fixed, documented de-duplication
  mask set applied, so every surface point is one Gaussian); row i is Gaussian i.
* ``trajectories.parquet``: ``gaussian`` int32, ``frame`` int32, ``x``, ``y``, ``z`` float32 (world metres),
  ``qw``, ``qx``, ``qy``, ``qz`` float32 (the Gaussian's world orientation at that frame).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import torch

from drops_core.gaussians import GaussianSet
from drops_core.io import read_table, write_table

TRAJECTORY_SCHEMA = pa.schema([("gaussian", pa.int32()), ("frame", pa.int32()), ("x", pa.float32()),
                               ("y", pa.float32()), ("z", pa.float32()), ("qw", pa.float32()),
                               ("qx", pa.float32()), ("qy", pa.float32()), ("qz", pa.float32())])


@dataclass
class DynamicModel:
    canonical: GaussianSet  # N Gaussians
    means: torch.Tensor  # [T, N, 3] world positions per frame
    quats: torch.Tensor  # [T, N, 4] world orientations per frame (w, x, y, z)

    @property
    def num_frames(self) -> int:
        return int(self.means.shape[0])

    def gaussians_at(self, frame: int) -> GaussianSet:
        """The Gaussians posed at ``frame`` (scale, opacity, colour are those of the canonical model)."""
        c = self.canonical
        return GaussianSet(self.means[frame], self.quats[frame], c.scales, c.opacities, c.colors, c.fg)

    def save(self, folder) -> Path:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        self.canonical.save(folder / "canonical_gaussians.parquet")
        write_trajectories(folder / "trajectories.parquet", self.means, self.quats)
        return folder

    @classmethod
    def load(cls, folder, device="cpu") -> "DynamicModel":
        folder = Path(folder)
        canonical = GaussianSet.load(folder / "canonical_gaussians.parquet", device=device)
        means, quats = read_trajectories(folder / "trajectories.parquet", len(canonical))
        return cls(canonical, means.to(device), quats.to(device))


def write_trajectories(path, means: torch.Tensor, quats: torch.Tensor) -> Path:
    """means [T, N, 3], quats [T, N, 4] → trajectories.parquet (frame-major rows)."""
    T, N, _ = means.shape
    m = means.detach().cpu().numpy().astype(np.float32).reshape(T * N, 3)
    q = quats.detach().cpu().numpy().astype(np.float32).reshape(T * N, 4)
    cols = {"gaussian": np.tile(np.arange(N, dtype=np.int32), T), "frame": np.repeat(np.arange(T, dtype=np.int32), N),
            "x": m[:, 0], "y": m[:, 1], "z": m[:, 2], "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3]}
    return write_table(path, cols, TRAJECTORY_SCHEMA)


def read_trajectories(path, num_gaussians: int | None = None):
    """trajectories.parquet → (means [T, N, 3], quats [T, N, 4]) float32 tensors."""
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

"""A fitted dynamic model as files: the exported canonical Gaussians plus their per-frame trajectories.

This is the contract between the DMP fit and everything that renders or evaluates the result (evaluate, render,
export). A ``dmp_fit`` artifact holds:

* ``canonical_gaussians.parquet``: the N exported Gaussians (GaussianSet; the fixed, documented de-duplication
  mask set applied, so every surface point is one Gaussian); row i is Gaussian i.
* ``trajectories.parquet``: the pose of Gaussian i at every frame (format, writer and reader:
  drops_core.formats.trajectories).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from drops_core.formats.trajectories import read_trajectories, write_trajectories
from drops_core.gaussians import GaussianSet


@dataclass
class DynamicModel:
    """N canonical Gaussians and their pose at each of T frames; ``save`` / ``load`` a folder as above."""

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
    def load(cls, folder, device="cpu") -> DynamicModel:
        folder = Path(folder)
        canonical = GaussianSet.load(folder / "canonical_gaussians.parquet", device=device)
        means, quats = read_trajectories(folder / "trajectories.parquet", len(canonical))
        return cls(canonical, means.to(device), quats.to(device))

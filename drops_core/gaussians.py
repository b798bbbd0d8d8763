"""A set of 3D Gaussians as plain tensors, with Parquet save/load and the standard 3DGS PLY export.

Conventions: world metres; ``quats`` (w, x, y, z) normalised; ``scales`` are standard deviations in metres (not
log); ``opacities`` in [0, 1]; ``colors`` linear RGB in [0, 1] (view-independent, the SH DC term); ``fg`` the
distilled foreground probability in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import pyarrow as pa
import torch

from drops_core.io import read_table, write_table
from drops_core.io.checked import checked_write

SH_C0 = 0.28209479177387814  # Y_0^0; 3DGS stores colour as f_dc = (rgb - 0.5) / SH_C0

GAUSSIAN_SCHEMA = pa.schema(
    [
        (n, pa.float32())
        for n in ("x", "y", "z", "qw", "qx", "qy", "qz", "sx", "sy", "sz", "opacity", "r", "g", "b", "fg")
    ]
)


# The INRIA 3DGS PLY vertex fields drops writes (``nx ny nz`` are zero; readers need every other one).
PLY_FIELDS = tuple(
    "x y z nx ny nz f_dc_0 f_dc_1 f_dc_2 opacity scale_0 scale_1 scale_2 rot_0 rot_1 rot_2 rot_3".split()
)
PLY_NORMALS = ("nx", "ny", "nz")


@dataclass
class GaussianSet:
    means: torch.Tensor  # [N, 3]
    quats: torch.Tensor  # [N, 4] (w, x, y, z)
    scales: torch.Tensor  # [N, 3] std-devs, metres
    opacities: torch.Tensor  # [N]
    colors: torch.Tensor  # [N, 3] RGB in [0, 1]
    fg: torch.Tensor  # [N] foreground probability

    def __len__(self):
        return int(self.means.shape[0])

    def subset(self, keep: torch.Tensor) -> GaussianSet:
        return GaussianSet(**{f.name: getattr(self, f.name)[keep] for f in fields(self)})

    def to(self, device) -> GaussianSet:
        return GaussianSet(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})

    def detach(self) -> GaussianSet:
        return GaussianSet(**{f.name: getattr(self, f.name).detach() for f in fields(self)})

    # -- Parquet --------------------------------------------------------------------------------------------------
    def save(self, path) -> Path:
        g = self.detach().to("cpu")
        cols = np.concatenate([g.means, g.quats, g.scales, g.opacities[:, None], g.colors, g.fg[:, None]], 1)
        cols = cols.astype(np.float32)
        return write_table(path, {n: cols[:, i] for i, n in enumerate(GAUSSIAN_SCHEMA.names)}, GAUSSIAN_SCHEMA)

    @classmethod
    def load(cls, path, device="cpu") -> GaussianSet:
        t = read_table(path)
        a = np.stack([t.column(n).to_numpy() for n in GAUSSIAN_SCHEMA.names], 1).astype(np.float32)
        a = torch.from_numpy(a).to(device)
        return cls(
            means=a[:, 0:3], quats=a[:, 3:7], scales=a[:, 7:10], opacities=a[:, 10], colors=a[:, 11:14], fg=a[:, 14]
        )

    # -- PLY (the layout common 3DGS viewers open) ----------------------------------------------------------------
    def save_ply(self, path) -> Path:
        """x y z nx ny nz f_dc_0..2 opacity (logit) scale_0..2 (log) rot_0..3 (w, x, y, z), binary little-endian."""
        from plyfile import PlyData, PlyElement

        g = self.detach().to("cpu")
        n = len(g)
        arr = np.zeros(n, dtype=[(k, "f4") for k in PLY_FIELDS])
        m = g.means.numpy()
        arr["x"], arr["y"], arr["z"] = m[:, 0], m[:, 1], m[:, 2]
        dc = (g.colors.numpy() - 0.5) / SH_C0
        arr["f_dc_0"], arr["f_dc_1"], arr["f_dc_2"] = dc[:, 0], dc[:, 1], dc[:, 2]
        o = np.clip(g.opacities.numpy(), 1e-6, 1 - 1e-6)
        arr["opacity"] = np.log(o / (1 - o))
        s = np.log(np.clip(g.scales.numpy(), 1e-12, None))
        arr["scale_0"], arr["scale_1"], arr["scale_2"] = s[:, 0], s[:, 1], s[:, 2]
        q = torch.nn.functional.normalize(g.quats, dim=-1).numpy()
        for i in range(4):
            arr[f"rot_{i}"] = q[:, i]
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with checked_write(path):  # a full disk: one line naming the file, the partial file removed
            PlyData([PlyElement.describe(arr, "vertex")]).write(str(path))
        return path

    @classmethod
    def load_ply(cls, path, device="cpu") -> GaussianSet:
        """Read a 3DGS PLY (degree-0 colour; higher SH bands are ignored). fg is 1 for every Gaussian."""
        from plyfile import PlyData

        v = PlyData.read(str(path))["vertex"].data
        f = lambda *ks: torch.from_numpy(np.stack([np.asarray(v[k], np.float32) for k in ks], 1))  # noqa: E731
        means = f("x", "y", "z")
        colors = (f("f_dc_0", "f_dc_1", "f_dc_2") * SH_C0 + 0.5).clamp(0, 1)
        opac = torch.sigmoid(f("opacity")[:, 0])
        scales = torch.exp(f("scale_0", "scale_1", "scale_2"))
        quats = torch.nn.functional.normalize(f("rot_0", "rot_1", "rot_2", "rot_3"), dim=-1)
        return cls(means, quats, scales, opac, colors, torch.ones(len(means))).to(device)

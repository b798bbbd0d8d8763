"""The common motion-model interface (the variants: dmp.py, mlp.py, direct.py; registered in factory.py).

Every variant is a :class:`MotionModel` over the flat list of N canonical Gaussians
(``CanonicalGrids`` order): ``forward_frame(t_index) -> (dq [N,4], dt [N,3])`` and
``deformed(t_index) -> (means_t [N,3], quats_t [N,4])``.  Frames are indexed 0..T-1 and
mapped to t_norm = t / (T - 1) in [0, 1] for the networks.  Rotations act about the
canonical bbox centre (see :func:`drops_core.motion.deform.deform`).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from drops_core.quaternion import identity_quats

from .deform import deform


class MotionModel(nn.Module):
    """Base class: holds canonical means/quats [N,...], the centre [3] and scale (metres)."""

    kind = "base"

    def __init__(
        self,
        means: Tensor,
        num_frames: int,
        center: Tensor | None = None,
        scale: float | None = None,
        quats: Tensor | None = None,
    ):
        super().__init__()
        means = torch.as_tensor(means, dtype=torch.float32)
        self.num_frames = int(num_frames)
        self.num_gaussians = int(means.shape[0])
        if center is None or scale is None:
            if means.shape[0] > 0:
                lo, hi = means.min(0).values, means.max(0).values
            else:
                lo = hi = torch.zeros(3)
            center = 0.5 * (lo + hi) if center is None else center
            if scale is None:
                diag = float((hi - lo).norm())
                scale = 0.5 * diag if diag > 0 else 1.0
        self.scale = float(scale)
        self.register_buffer("center", torch.as_tensor(center, dtype=torch.float32).reshape(3).clone())
        self.register_buffer("canon_means", means.clone())
        self.register_buffer(
            "canon_quats",
            identity_quats(self.num_gaussians)
            if quats is None
            else torch.as_tensor(quats, dtype=torch.float32).clone(),
        )

    def t_norm(self, t_index: int) -> float:
        return float(t_index) / max(self.num_frames - 1, 1)

    def forward_frame(self, t_index: int) -> tuple[Tensor, Tensor]:
        """(dq [N,4] unit (w,x,y,z), dt [N,3] metres) for frame ``t_index``."""
        raise NotImplementedError

    def load_motion(self, dq: Tensor, dt: Tensor) -> bool:
        """Set the motion of every frame to dq [T, N, 4], dt [T, N, 3] exactly, if this model can hold any motion
        (True); networks cannot and return False (they are fitted to it by regression instead)."""
        return False

    def forward(self, t_index: int) -> tuple[Tensor, Tensor]:
        return self.forward_frame(t_index)

    def deformed(self, t_index: int) -> tuple[Tensor, Tensor]:
        """(means_t [N,3], quats_t [N,4]) = rigid motion of frame t applied to the canonical Gaussians."""
        dq, translation = self.forward_frame(t_index)
        return deform(self.canon_means, self.canon_quats, dq, translation, center=self.center)

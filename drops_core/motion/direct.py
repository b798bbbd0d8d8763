"""Ablation ``direct``: free per-Gaussian, per-frame rotation and translation."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .base import MotionModel


class DirectMotion(MotionModel):
    """One (quat [N,4], trans [N,3]) parameter pair per frame; identity at init.

    Each frame is its own ``nn.Parameter`` (ParameterLists ``quats``/``trans``), so with
    ``zero_grad(set_to_none=True)`` Adam only updates the frame that was trained (frames
    without a gradient are skipped, no momentum drift).  Translations are stored in
    normalised units (metres / ``scale``), like the networks' outputs.  Memory:
    7 N T floats (plus Adam's 2x) -- the paper's 8 x 512^2 grids x 150 frames is large.
    """

    kind = "direct"

    def __init__(self, means: Tensor, num_frames: int, center=None, scale=None):
        super().__init__(means, num_frames, center=center, scale=scale)
        N = self.num_gaussians
        q0 = torch.zeros(N, 4)
        q0[:, 0] = 1.0
        self.quats = nn.ParameterList([nn.Parameter(q0.clone()) for _ in range(self.num_frames)])
        self.trans = nn.ParameterList([nn.Parameter(torch.zeros(N, 3)) for _ in range(self.num_frames)])

    def forward_frame(self, t_index: int) -> tuple[Tensor, Tensor]:
        q = self.quats[t_index]
        quat = q / q.norm(dim=-1, keepdim=True).clamp(min=1e-12)  # [N, 4]
        return quat, self.trans[t_index] * self.scale  # [N, 3]

    @torch.no_grad()
    def load_motion(self, dq: Tensor, dt: Tensor) -> bool:
        for t in range(self.num_frames):
            self.quats[t].copy_(dq[t])
            self.trans[t].copy_(dt[t] / self.scale)
        return True

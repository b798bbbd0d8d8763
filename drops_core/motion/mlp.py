"""Ablation ``mlp``: a per-Gaussian MLP on (PE(mu), gamma(t)) with the DMP's outputs."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from drops_core.params.dmp_fit import MLPOptions

from .base import MotionModel
from .encoding import positional_encoding, time_encoding


class MotionMLP(MotionModel):
    """MLP(PE((mu - c) / scale), gamma(t)) -> (quat, trans) per Gaussian; identity at init.

    ``options`` (drops_core.params.dmp_fit.MLPOptions): ``pos_freqs`` NeRF frequencies on the normalised position
    (plus the raw input), ``num_freqs`` for time, ``depth`` hidden layers of width ``hidden`` with ReLU.
    The last layer is zero, so quat = (1, 0, 0, 0) and trans = 0 at init; trans is in
    normalised units times ``scale`` (metres).  ``chunk`` bounds the Gaussians per pass.
    """

    kind = "mlp"

    def __init__(self, means: Tensor, num_frames: int, options: MLPOptions, center=None, scale=None):
        super().__init__(means, num_frames, center=center, scale=scale)
        self.pos_freqs, self.num_freqs, self.chunk = options.pos_freqs, options.num_freqs, options.chunk
        cin = 3 * (1 + 2 * self.pos_freqs) + 2 * self.num_freqs
        layers: list[nn.Module] = []
        for _ in range(options.depth):
            layers += [nn.Linear(cin, options.hidden), nn.ReLU(inplace=True)]
            cin = options.hidden
        self.body = nn.Sequential(*layers)
        self.head = nn.Linear(cin, 7)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def _run(self, pos_enc: Tensor, g: Tensor) -> Tensor:
        x = torch.cat([pos_enc, g.expand(pos_enc.shape[0], -1)], dim=-1)  # [n, cin]
        return self.head(self.body(x))  # [n, 7]

    def forward_frame(self, t_index: int) -> tuple[Tensor, Tensor]:
        x = (self.canon_means - self.center) / self.scale  # [N, 3]
        pe = positional_encoding(x, self.pos_freqs)  # [N, 3 + 6F]
        g = time_encoding(self.t_norm(t_index), self.num_freqs, device=x.device, dtype=x.dtype)[None]
        if self.chunk is None or self.chunk >= pe.shape[0]:
            out = self._run(pe, g)
        else:
            out = torch.cat([self._run(p, g) for p in pe.split(self.chunk)], dim=0)
        q = out[:, :4] + out.new_tensor([1.0, 0.0, 0.0, 0.0])
        quat = q / q.norm(dim=-1, keepdim=True).clamp(min=1e-12)  # [N, 4]
        return quat, out[:, 4:] * self.scale  # [N, 3]

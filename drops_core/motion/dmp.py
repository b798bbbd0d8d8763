"""Motion variant ``dmp``: the Deep Motion Prior (paper Sec. 3.2), the partial-convolution U-Net of
drops_core.motion.unet over the V virtual-view grids, as a :class:`~drops_core.motion.base.MotionModel`."""

from __future__ import annotations

from torch import Tensor

from drops_core.canonical_grids import CanonicalGrids
from drops_core.params.dmp_fit import DMPOptions

from .base import MotionModel
from .unet import DeepMotionPrior


class DMPMotion(MotionModel):
    """The Deep Motion Prior (U-Net over the V virtual-view grids, ``options``: its architecture) as a
    MotionModel; ``center`` / ``scale`` default to the grids' bbox centre and half diagonal."""

    kind = "dmp"

    def __init__(
        self,
        grids: CanonicalGrids,
        num_frames: int,
        options: DMPOptions,
        center: Tensor | None = None,
        scale: float | None = None,
    ):
        c, diag = grids.bbox()
        center = c if center is None else center
        scale = 0.5 * diag if scale is None else scale
        super().__init__(grids.flat_positions(), num_frames, center=center, scale=scale)
        # grid buffers are derived from ``grids``: not saved in state_dict (canon_means is)
        self.register_buffer(
            "pos_grid", grids.positions.permute(0, 3, 1, 2).contiguous().float(), persistent=False
        )  # [V,3,H,W]
        self.register_buffer("mask_grid", grids.mask[:, None].float(), persistent=False)  # [V,1,H,W]
        self.register_buffer("valid", grids.mask.clone(), persistent=False)  # [V,H,W]
        self.net = DeepMotionPrior(options, in_pos=3, center=self.center, scale=self.scale)
        self._mask_plan = None  # the partial convolutions' mask terms of mask_grid, recorded by the first pass

    def forward_grid(self, t_index: int) -> tuple[Tensor, Tensor]:
        """(quat [V,4,H,W], trans [V,3,H,W]) on the grids (the mask terms of the grids' fixed mask are computed by
        the first pass and reused: a new plan whenever mask_grid is another tensor, e.g. after ``.to(device)``)."""
        if self._mask_plan is None or self._mask_plan.source is not self.mask_grid:
            self._mask_plan = self.net.mask_plan(self.mask_grid)
        return self.net(self.pos_grid, self.mask_grid, self.t_norm(t_index), plan=self._mask_plan)

    def forward_frame(self, t_index: int) -> tuple[Tensor, Tensor]:
        quat, trans = self.forward_grid(t_index)
        q = quat.permute(0, 2, 3, 1)[self.valid]  # [N, 4]
        d = trans.permute(0, 2, 3, 1)[self.valid]  # [N, 3]
        return q, d

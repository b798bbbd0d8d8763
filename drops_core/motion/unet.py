"""The Deep Motion Prior: a partial-convolution U-Net over the virtual-view grids.

Architecture (paper Appendix "Architecture"):
  input  = [normalised positions (3), mask (1), gamma(t) (2F, broadcast)]   -> 4 + 2F channels
  encoder blocks e_i, i = 0..3, widths enc (the paper's 16, 32, 128, 128):
      3x3 PartialConv (stride 1 for e_0, stride 2 for e_1..e_3) -> MaskedBatchNorm -> LeakyReLU
  skips s_i = 1x1 PartialConv(e_i -> skip) -> MaskedBatchNorm -> LeakyReLU
  decoder, deepest first: d_i = block(enc[i]) of the (upsampled) previous decoder output,
      then concatenated with s_i; nearest-neighbour upsampling between levels
  head   = 1x1 PartialConv(enc[0] + skip -> 7), weights and bias zero (identity at init).

Choices:
  * Downsampling is the stride-2 3x3 partial conv itself (its mask rule gives the coarse
    mask); sizes need not be powers of two (upsampling goes to the skip's exact size).
  * Concatenated tensors carry a per-channel validity (decoder mask for the decoder channels,
    the level's encoder mask for the skip channels), so the partial-conv renormalisation
    counts exactly the valid inputs; as every block's output is zero outside its mask, it is
    passed as the per-pixel count of valid channels (``PartialConv2d(..., count=)``).
  * BatchNorm statistics are computed over valid pixels of all V views only
    (:class:`MaskedBatchNorm2d`), in train and eval mode alike (no running stats): the
    batch is always the V views of one timestep, so the network is one deterministic
    function of (grids, t).  Empty pixels (mask 0 in the input) never influence valid outputs.
  * Time conditioning: gamma(t) is concatenated to the input (paper) *and*, by default
    (``time_film=True``), modulates every block after its BatchNorm (FiLM, zero-initialised).
    Reason: the batch is one timestep, so gamma(t) is a per-batch constant; after a conv it
    is a per-channel constant at every pixel whose window is fully valid, and batch
    normalisation subtracts exactly such constants -- only mask-border pixels would carry
    time.  ``time_film=False`` gives the paper-literal network.
  * Inputs: positions are normalised as (mu - center) / scale (scale = half the canonical
    bbox diagonal by default), so they lie in the unit ball; the translation output is
    multiplied back by ``scale`` (metres).
  * Outputs: quat = normalise((1, 0, 0, 0) + head[:4]) (w, x, y, z), trans = scale * head[4:].
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from drops_core.params.dmp_fit import DMPOptions

from .encoding import time_encoding
from .fused_norm import masked_norm_film_act
from .pconv import MaskedBatchNorm2d, MaskPlan, PartialConv2d


class PConvBlock(nn.Module):
    """PartialConv -> MaskedBatchNorm [-> FiLM(gamma(t))] -> LeakyReLU;
    ``forward(x, mask, cond=None) -> (y, mask')``.

    With ``cond_dim`` > 0 the normalised activations are modulated by the time encoding,
    y = BN(x) (1 + s(t)) + b(t), with (s, b) a zero-initialised linear map of gamma(t)
    (conditional BatchNorm, de Vries et al. 2017).
    """

    def __init__(
        self, cin: int, cout: int, kernel: int = 3, stride: int = 1, *, negative_slope: float, cond_dim: int = 0
    ):
        super().__init__()
        # no bias: a per-channel constant before the BatchNorm cancels exactly (issue 29; motion_model.pt files of
        # earlier versions hold one per block, which load with strict=False and change nothing)
        self.conv = PartialConv2d(cin, cout, kernel, stride=stride, padding=kernel // 2, bias=False)
        self.bn = MaskedBatchNorm2d(cout)
        self.negative_slope = negative_slope
        self.fused = True  # normalisation, FiLM and activation in one autograd node (False: forward_plain)
        self.film = None
        if cond_dim > 0:
            self.film = nn.Linear(cond_dim, 2 * cout)
            nn.init.zeros_(self.film.weight)
            nn.init.zeros_(self.film.bias)

    def forward(
        self,
        x: Tensor,
        mask: Tensor | None,
        cond: Tensor | None = None,
        count: Tensor | None = None,
        plan: MaskPlan | None = None,
    ) -> tuple[Tensor, Tensor]:
        if not self.fused:
            return self.forward_plain(x, mask, cond, count, plan)
        y, m = self.conv.renormalised(x, mask, count, plan)
        if self.film is not None and cond is not None:
            s, b = self.film(cond).chunk(2)  # [C] each
        else:
            s = b = y.new_zeros(y.shape[1])
        y = masked_norm_film_act(y, m, self.bn.weight, self.bn.bias, s, b, self.bn.eps, self.negative_slope)
        return y, m

    def forward_plain(
        self,
        x: Tensor,
        mask: Tensor | None,
        cond: Tensor | None = None,
        count: Tensor | None = None,
        plan: MaskPlan | None = None,
    ) -> tuple[Tensor, Tensor]:
        """The block as separate modules (the reference of the fused :func:`masked_norm_film_act` path)."""
        y, m = self.conv(x, mask, count=count, plan=plan)
        y = self.bn(y, m)
        if self.film is not None and cond is not None:
            s, b = self.film(cond).view(1, -1, 1, 1).chunk(2, dim=1)  # [1, C, 1, 1] each
            y = y * (1 + s) + b
        y = F.leaky_relu(y, self.negative_slope) * m
        return y, m


def _up(x: Tensor, size) -> Tensor:
    return F.interpolate(x, size=size, mode="nearest")


class DeepMotionPrior(nn.Module):
    """Partial-conv U-Net mapping canonical grids + time to per-pixel rigid motions.

    ``options``: the architecture (drops_core.params.dmp_fit.DMPOptions: num_freqs, enc, skip, negative_slope,
    time_film); ``center`` [in_pos] and ``scale`` normalise the input positions (see the module docstring).

    forward(pos_grid [V,3,H,W] world, mask [V,1,H,W], t_norm float/0-dim tensor in [0,1], plan=None)
        -> quat [V,4,H,W] (w,x,y,z, unit), trans [V,3,H,W] (world units).
    ``plan``: a :class:`~drops_core.motion.pconv.MaskPlan` of ``mask`` (:meth:`mask_plan`), to record the partial
    convolutions' mask terms on the first call and replay them on the next (the same result; the mask terms are
    a function of the mask alone).
    """

    def __init__(self, options: DMPOptions, in_pos: int = 3, center=None, scale: float = 1.0):
        super().__init__()
        enc = tuple(int(c) for c in options.enc)
        num_freqs, skip, negative_slope = options.num_freqs, options.skip, options.negative_slope
        time_film = options.time_film
        self.num_freqs = num_freqs
        self.enc_widths = enc
        self.register_buffer(
            "center",
            torch.zeros(in_pos)
            if center is None
            else torch.as_tensor(center, dtype=torch.float32).reshape(in_pos).clone(),
        )
        self.scale = float(scale)
        cin = in_pos + 1 + 2 * num_freqs
        cd = 2 * num_freqs if time_film else 0
        self.time_film = bool(time_film)
        self.encoder = nn.ModuleList()
        self.skips = nn.ModuleList()
        for i, c in enumerate(enc):
            self.encoder.append(
                PConvBlock(cin, c, 3, stride=1 if i == 0 else 2, negative_slope=negative_slope, cond_dim=cd)
            )
            self.skips.append(PConvBlock(c, skip, 1, negative_slope=negative_slope, cond_dim=cd))
            cin = c
        self.decoder = nn.ModuleList()
        L = len(enc)
        for i in reversed(range(L)):
            dcin = enc[-1] if i == L - 1 else enc[i + 1] + skip
            self.decoder.append(PConvBlock(dcin, enc[i], 3, negative_slope=negative_slope, cond_dim=cd))
        self.head = PartialConv2d(enc[0] + skip, 7, 1, bias=True)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)
        self.memory_format = torch.channels_last  # of the activations and conv weights (CPU convs are faster so)
        self.to(memory_format=self.memory_format)

    def set_memory_format(self, memory_format: torch.memory_format) -> None:
        """Run the network in ``memory_format`` (torch.contiguous_format: the plain layout, for comparisons)."""
        self.memory_format = memory_format
        self.to(memory_format=memory_format)

    @staticmethod
    def mask_plan(mask: Tensor) -> MaskPlan:
        """An empty plan for passes over the input mask ``mask`` [V, 1, H, W]."""
        return MaskPlan(mask)

    def forward(self, pos_grid: Tensor, mask: Tensor, t_norm, plan: MaskPlan | None = None) -> tuple[Tensor, Tensor]:
        if plan is not None:
            if plan.source is not mask:
                raise ValueError("DeepMotionPrior: the mask plan belongs to another input mask")
            plan.begin()
        V, _, H, W = pos_grid.shape
        m = mask.to(pos_grid.dtype)  # [V, 1, H, W]
        pos = (pos_grid - self.center.view(1, -1, 1, 1).to(pos_grid)) / self.scale
        g = time_encoding(t_norm, self.num_freqs, device=pos.device, dtype=pos.dtype)  # [2F]
        cond = g if self.time_film else None
        g = g.reshape(1, -1, 1, 1).expand(V, -1, H, W)
        x = (torch.cat([pos, m, g], dim=1) * m).contiguous(memory_format=self.memory_format)  # [V, 4 + 2F, H, W]

        feats, masks, skips = [], [], []
        for blk, sk in zip(self.encoder, self.skips):
            x, m = blk(x, m, cond, plan=plan)
            feats.append(x)
            masks.append(m)
            skips.append(sk(x, m, cond, plan=plan)[0])

        # decoder: each concatenation [decoder output, skip] is zero outside its own channels' masks, so the
        # partial convs need only the per-pixel count of valid channels (mc), not a per-channel mask
        L = len(self.encoder)
        d, md, mc = feats[-1], masks[-1], None
        for k, blk in enumerate(self.decoder):
            i = L - 1 - k
            if k > 0:  # upsample the previous level's concatenated output to level i
                size = feats[i].shape[-2:]
                d, mc = _up(d, size), _up(mc, size)
            d, dm = blk(d, md if mc is None else None, cond, count=mc, plan=plan)  # [V, enc[i], h, w]
            mc = d.shape[1] * dm + skips[i].shape[1] * masks[i]  # [V, 1, h, w]
            d = torch.cat([d, skips[i]], dim=1)
        out, _ = self.head(d, count=mc, plan=plan)  # [V, 7, H, W]
        if plan is not None:
            plan.end()
        ident = out.new_tensor([1.0, 0.0, 0.0, 0.0]).view(1, 4, 1, 1)
        q = out[:, :4] + ident
        quat = q * torch.rsqrt(q.square().sum(dim=1, keepdim=True).clamp(min=1e-24))  # unit (a strided norm is slow)
        trans = out[:, 4:] * self.scale
        return quat, trans

"""3DGS adaptive density control (Kerbl et al. 2023, §5): clone / split on the view-space positional gradient,
prune transparent and huge Gaussians, periodic opacity reset — operating on a dict of per-Gaussian
``torch.nn.Parameter`` s and the Adam optimiser that owns them (one param group per name, ``group["name"]``).

Gradient units follow 3DGS: ‖∂L/∂(NDC xy)‖ = ‖∂L/∂(pixel xy) · (W/2, H/2)‖, averaged over the iterations in which
the Gaussian was visible, so a ``grad_threshold`` means the same at any resolution.
"""

from __future__ import annotations

import torch

from drops_core.params.prescan_3dgs import Params
from drops_core.quaternion import unit_quat_to_matrix

# parameter names and their meaning: means [N,3] metres, log_scales [N,3] log-std metres, quats [N,4] wxyz,
# opacity_logits [N], colors [N,3] (SH DC), fg_logits [N]
PARAM_NAMES = ("means", "log_scales", "quats", "opacity_logits", "colors", "fg_logits")
SPLIT_COUNT = 2  # a split Gaussian becomes this many samples of itself


class DensityController:
    """Accumulates view-space gradients and applies clone / split / prune / opacity reset with the thresholds of
    ``cfg`` (grad_threshold, percent_dense, min_opacity, max_world_scale, max_screen_fraction, max_gaussians)."""

    def __init__(self, n: int, extent: float, cfg: Params, device="cpu"):
        self.extent = float(extent)
        self.cfg = cfg
        self.device = device
        self._reset_stats(n)

    def _reset_stats(self, n: int):
        self.grad_accum = torch.zeros(n, device=self.device)  # [N] sum of NDC gradient norms
        self.denom = torch.zeros(n, device=self.device)  # [N] number of visible iterations
        self.max_radii = torch.zeros(n, device=self.device)  # [N] largest 3σ radius seen, pixels

    @torch.no_grad()
    def accumulate(self, means2d_grad: torch.Tensor, radii: torch.Tensor, width: int, height: int):
        """Add one iteration's statistics: ``means2d_grad`` [C, N, 2] (∂L/∂pixel), ``radii`` [C, N, 2] px (3σ)."""
        rad = radii.max(-1).values if radii.dim() == 3 else radii  # [C, N] (gsplat may give [C, N])
        vis = rad > 0  # [C, N]
        g = means2d_grad * torch.tensor([width / 2.0, height / 2.0], device=means2d_grad.device)
        norm = g.norm(dim=-1) * vis  # [C, N]
        self.grad_accum += norm.sum(0).to(self.grad_accum.dtype)
        self.denom += vis.sum(0).to(self.denom.dtype)
        r = (rad * vis).max(0).values.to(self.max_radii.dtype)
        self.max_radii = torch.maximum(self.max_radii, r)

    @torch.no_grad()
    def densify_and_prune(
        self, params: dict, opt: torch.optim.Optimizer, width: int, height: int, prune_big: bool
    ) -> dict:
        """Clone, split, then prune; returns counts {cloned, split, pruned, n}."""
        cfg = self.cfg
        n = params["means"].shape[0]
        avg = self.grad_accum / self.denom.clamp(min=1)
        big_grad = avg >= cfg.grad_threshold
        max_scale = params["log_scales"].exp().max(-1).values
        small = max_scale <= cfg.percent_dense * self.extent
        clone = big_grad & small
        split = big_grad & ~small
        if cfg.max_gaussians > 0:  # keep the strongest candidates within the budget
            room = max(cfg.max_gaussians - n, 0)
            cost = clone.long() + split.long() * (SPLIT_COUNT - 1)
            if int(cost.sum()) > room:
                order = torch.argsort(torch.where(clone | split, avg, torch.full_like(avg, -1)), descending=True)
                take = torch.cumsum(cost[order], 0) <= room
                chosen = torch.zeros_like(clone)
                chosen[order[take]] = True
                clone &= chosen
                split &= chosen

        # clone: a copy at the same place (the optimiser moves them apart)
        new = {k: params[k][clone] for k in PARAM_NAMES}
        # split: SPLIT_COUNT samples from the Gaussian, scales / (0.8 · SPLIT_COUNT)
        k = SPLIT_COUNT
        if split.any():
            s = params["log_scales"][split].exp()  # [S, 3]
            q = torch.nn.functional.normalize(params["quats"][split], dim=-1)
            R = unit_quat_to_matrix(q)  # [S, 3, 3]
            samples = torch.randn(k, *s.shape, device=s.device) * s  # [k, S, 3]
            offs = torch.einsum("sij,ksj->ksi", R, samples)
            sp = {name: params[name][split].repeat(k, *([1] * (params[name].dim() - 1))) for name in PARAM_NAMES}
            sp["means"] = (params["means"][split][None] + offs).reshape(-1, 3)
            sp["log_scales"] = (s / (0.8 * k)).log().repeat(k, 1)
            new = {name: torch.cat([new[name], sp[name]]) for name in PARAM_NAMES}
        n_clone, n_split = int(clone.sum()), int(split.sum())
        n_new = new["means"].shape[0]
        append_params(params, opt, new)
        # the split originals go; so do transparent (and, later, huge) Gaussians
        opac = torch.sigmoid(params["opacity_logits"])
        prune = opac < cfg.min_opacity
        prune[:n] |= split
        if prune_big:
            scale_all = params["log_scales"].exp().max(-1).values
            big = scale_all > cfg.max_world_scale * self.extent
            if cfg.max_screen_fraction > 0:
                radii = torch.cat([self.max_radii, torch.zeros(n_new, device=self.max_radii.device)])
                big |= radii > cfg.max_screen_fraction * max(width, height)
            prune |= big
        if bool(prune.all()):  # never prune everything: keep the most opaque one
            prune[torch.argmax(opac)] = False
        n_pruned = int(prune.sum()) - n_split
        keep_params(params, opt, ~prune)
        self._reset_stats(params["means"].shape[0])
        return {"cloned": n_clone, "split": n_split, "pruned": n_pruned, "n": int(params["means"].shape[0])}

    @torch.no_grad()
    def reset_opacity(self, params: dict, opt: torch.optim.Optimizer, value: float = 0.01):
        """Clamp every opacity to at most ``value`` and zero its Adam moments (3DGS ``reset_opacity``)."""
        lim = torch.logit(torch.tensor(value)).item()
        params["opacity_logits"].data.clamp_(max=lim)
        for g in opt.param_groups:
            if g["name"] == "opacity_logits":
                st = opt.state.get(g["params"][0])
                if st:
                    st["exp_avg"].zero_()
                    st["exp_avg_sq"].zero_()


def _swap(opt: torch.optim.Optimizer, name: str, params: dict, new_tensor: torch.Tensor, state_fn):
    """Replace the parameter ``name`` by ``new_tensor`` in ``params`` and ``opt``, mapping Adam moments by
    ``state_fn(old_moment) -> new_moment``."""
    for g in opt.param_groups:
        if g["name"] != name:
            continue
        old = g["params"][0]
        p = torch.nn.Parameter(new_tensor.contiguous().requires_grad_(True))
        st = opt.state.pop(old, None)
        if st:
            st["exp_avg"] = state_fn(st["exp_avg"])
            st["exp_avg_sq"] = state_fn(st["exp_avg_sq"])
            opt.state[p] = st
        g["params"][0] = p
        params[name] = p
        return
    params[name] = torch.nn.Parameter(new_tensor.contiguous())


def append_params(params: dict, opt: torch.optim.Optimizer, new: dict):
    """Append rows ``new[name]`` to every parameter (Adam moments of the new rows start at zero)."""
    for name in PARAM_NAMES:
        add = new[name].detach()
        _swap(
            opt,
            name,
            params,
            torch.cat([params[name].detach(), add]),
            lambda m, a=add: torch.cat([m, torch.zeros_like(a)]),
        )


def keep_params(params: dict, opt: torch.optim.Optimizer, keep: torch.Tensor):
    """Keep the rows where ``keep`` [N] is true in every parameter and its Adam moments."""
    for name in PARAM_NAMES:
        _swap(opt, name, params, params[name].detach()[keep], lambda m: m[keep])

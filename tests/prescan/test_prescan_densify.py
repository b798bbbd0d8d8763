"""3DGS adaptive density control on a hand-made set of Gaussians."""

from __future__ import annotations

import torch

from drops_core.pipeline.config import stage_config
from drops_core.prescan.densify import PARAM_NAMES, DensityController


def _setup(max_gaussians=0):
    # G0 small + high grad (clone), G1 large + high grad (split), G2 small + low grad (kept),
    # G3 transparent (pruned), G4 huge (pruned once prune_big)
    means = torch.tensor([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [4, 0, 0]])
    scales = torch.tensor([0.005, 0.05, 0.005, 0.005, 0.5])[:, None].repeat(1, 3)
    opac = torch.tensor([0.5, 0.5, 0.5, 0.001, 0.5])
    quats = torch.zeros(5, 4)
    quats[:, 0] = 1
    t = {
        "means": means,
        "log_scales": scales.log(),
        "quats": quats,
        "opacity_logits": torch.logit(opac),
        "colors": torch.arange(5.0)[:, None].repeat(1, 3),
        "fg_logits": torch.zeros(5),
    }
    params = {k: torch.nn.Parameter(v.clone()) for k, v in t.items()}
    opt = torch.optim.Adam([{"params": [params[k]], "lr": 1e-3, "name": k} for k in PARAM_NAMES])
    for p in params.values():  # one step so that Adam has moments to carry along
        p.grad = torch.ones_like(p)
    opt.step()
    cfg = stage_config("prescan_3dgs", max_gaussians=max_gaussians)  # grad_threshold 2e-4, percent_dense 0.01, …
    ctl = DensityController(5, extent=1.0, cfg=cfg)
    W = H = 100
    # pixel gradients: NDC norm = |g_px| * W/2 -> 1e-3 for G0, 5e-4 for G1, 1e-5 for the rest
    g = torch.tensor([[2e-5, 0], [1e-5, 0], [2e-7, 0], [2e-7, 0], [2e-7, 0]])[None]
    radii = torch.full((1, 5, 2), 3, dtype=torch.int32)
    ctl.accumulate(g, radii, W, H)
    return params, opt, ctl, W, H


def _check_optimizer(params, opt):
    for grp in opt.param_groups:
        p = grp["params"][0]
        assert p is params[grp["name"]]
        st = opt.state[p]
        assert st["exp_avg"].shape == p.shape and st["exp_avg_sq"].shape == p.shape


def test_clone_split_prune():
    params, opt, ctl, W, H = _setup()
    counts = ctl.densify_and_prune(params, opt, W, H, prune_big=True)
    assert counts == {"cloned": 1, "split": 1, "pruned": 2, "n": 5}
    ids = params["colors"][:, 0].detach().round()  # the colour carries the original index
    assert sorted(ids.tolist()) == [0, 0, 1, 1, 2]
    m = params["means"].detach()
    assert torch.allclose(m[ids == 0][0], m[ids == 0][1])  # the clone sits on the original
    kids = ids == 1
    assert torch.allclose(params["log_scales"][kids].exp(), torch.full((2, 3), 0.05 / 1.6), rtol=3e-3)
    assert (m[kids] - torch.tensor([1.0, 0, 0])).norm(dim=1).max() < 0.05 * 6
    _check_optimizer(params, opt)
    # new rows start with zero Adam moments, kept rows keep theirs
    st = opt.state[params["means"]]
    assert float(st["exp_avg"][ids == 2].abs().sum()) > 0
    assert float(st["exp_avg"][len(ids) - 1].abs().sum()) == 0
    assert ctl.grad_accum.shape == (5,) and float(ctl.grad_accum.sum()) == 0


def test_no_big_prune_before_reset_and_budget_cap():
    params, opt, ctl, W, H = _setup()
    counts = ctl.densify_and_prune(params, opt, W, H, prune_big=False)
    assert counts["n"] == 6 and counts["pruned"] == 1  # only the transparent one
    assert 4.0 in params["colors"][:, 0].detach().round().tolist()
    # budget of 6 with 5 present: room for one new Gaussian -> only the strongest candidate (G0's clone)
    params, opt, ctl, W, H = _setup(max_gaussians=6)
    counts = ctl.densify_and_prune(params, opt, W, H, prune_big=True)
    assert counts["cloned"] == 1 and counts["split"] == 0
    assert sorted(params["colors"][:, 0].detach().round().tolist()) == [0, 0, 1, 2]
    _check_optimizer(params, opt)


def test_opacity_reset():
    params, opt, ctl, W, H = _setup()
    ctl.reset_opacity(params, opt, 0.01)
    o = torch.sigmoid(params["opacity_logits"]).detach()
    assert torch.all(o <= 0.01 + 1e-6) and abs(float(o[3]) - 0.001) < 1e-6
    st = opt.state[params["opacity_logits"]]
    assert float(st["exp_avg"].abs().sum()) == 0

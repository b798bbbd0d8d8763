"""The motion step's fast paths against their plain references (issue 29): the isometry kernel, the recorded
partial-convolution mask terms, the fused normalisation of the U-Net blocks."""

from __future__ import annotations

import pytest
import torch

from drops_core.motion.dmp import DMPMotion
from drops_core.motion.fused_norm import masked_norm_film_act
from drops_core.motion.isometry_kernel import KERNEL, isometry_sum, usable
from drops_core.motion.losses import dense_isometry_loss, isometry_sum_torch, neighbour_distances
from drops_core.motion.neighbours import build_coarse_neighbours, build_dense_neighbours
from drops_core.motion.unet import DeepMotionPrior, PConvBlock
from drops_core.params.dmp_fit import DMPOptions

needs_kernel = pytest.mark.skipif(not KERNEL.available(), reason=f"isometry kernel: {KERNEL.error()}")


def _cloud(n=300, dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    canon = torch.rand(n, 3, generator=g, dtype=dtype)
    posed = canon + 0.05 * torch.randn(n, 3, generator=g, dtype=dtype)
    return canon, posed


def _sum_and_grad(fn, posed, nb, d0):
    x = posed.clone().requires_grad_(True)
    total = fn(x, nb, d0)
    total.backward()
    return total.detach(), x.grad


@needs_kernel
@pytest.mark.parametrize("structure", ["dense", "coarse"])
def test_isometry_kernel_matches_the_torch_sum_and_its_gradient(structure):
    canon, posed = _cloud()
    if structure == "dense":
        nb = build_dense_neighbours(canon, k=12, beta=5.0)
    else:  # a subset of anchors (not every Gaussian is one), feature weights
        feats = torch.rand(canon.shape[0], 8, generator=torch.Generator().manual_seed(1))
        nb = build_coarse_neighbours(canon, feats, fraction=0.2, min_points=10, k_fraction=0.2, min_k=3)
        assert nb.anchors.numel() < canon.shape[0]
    nb.weight = nb.weight.double()
    d0 = neighbour_distances(canon, nb)
    fast, fast_grad = _sum_and_grad(isometry_sum, posed, nb, d0)
    ref, ref_grad = _sum_and_grad(isometry_sum_torch, posed, nb, d0)
    assert torch.allclose(fast, ref, rtol=1e-12, atol=0)
    assert torch.allclose(fast_grad, ref_grad, rtol=1e-10, atol=1e-12)
    x = posed.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda y: isometry_sum(y, nb, d0), (x,))


@needs_kernel
def test_isometry_kernel_float32_and_thread_count_independence():
    canon, posed = _cloud(2000, torch.float32)
    nb = build_dense_neighbours(canon, k=30, beta=20.0)
    d0 = neighbour_distances(canon, nb)
    assert usable(posed) and not usable(posed.half())
    ref, ref_grad = _sum_and_grad(isometry_sum_torch, posed, nb, d0)
    threads = torch.get_num_threads()
    try:
        runs = []
        for n in (1, 2, 3):
            torch.set_num_threads(n)
            runs.append(_sum_and_grad(isometry_sum, posed, nb, d0))
    finally:
        torch.set_num_threads(threads)
    for total, grad in runs[1:]:  # the same bits for any thread count
        assert torch.equal(total, runs[0][0]) and torch.equal(grad, runs[0][1])
    assert torch.allclose(runs[0][0], ref, rtol=1e-5)
    assert torch.allclose(runs[0][1], ref_grad, rtol=1e-4, atol=1e-5 * float(ref_grad.abs().max()))


@needs_kernel
def test_isometry_kernel_kinks_have_torch_derivatives():
    """A pair at its canonical distance (d|u|/du = 0 at 0) and a pair of coincident points (no direction)."""
    canon = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0]], dtype=torch.float64)
    posed = canon.clone()
    posed[2] = posed[0]  # Gaussian 2 on top of Gaussian 0
    nb = build_dense_neighbours(canon, k=2, beta=0.1)
    nb.weight = nb.weight.double()
    d0 = neighbour_distances(canon, nb)
    fast, fast_grad = _sum_and_grad(isometry_sum, posed, nb, d0)
    ref, ref_grad = _sum_and_grad(isometry_sum_torch, posed, nb, d0)
    assert torch.allclose(fast, ref) and torch.isfinite(fast_grad).all()
    assert torch.allclose(fast_grad, ref_grad)


def test_dense_isometry_loss_is_the_same_with_and_without_the_kernel(monkeypatch):
    canon, posed = _cloud(500, torch.float32)
    nb = build_dense_neighbours(canon, k=20, beta=10.0, length_scale=2.0)
    d0 = neighbour_distances(canon, nb)
    with_kernel = dense_isometry_loss(canon, posed, nb, d0)
    monkeypatch.setattr("drops_core.motion.isometry_kernel.usable", lambda means: False)
    without = dense_isometry_loss(canon, posed, nb, d0)
    assert torch.allclose(with_kernel, without, rtol=1e-5)
    assert float(without) > 0


def _grid_inputs(views=2, size=24, seed=0, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    yy, xx = torch.meshgrid(torch.linspace(-1, 1, size), torch.linspace(-1, 1, size), indexing="ij")
    mask = ((yy**2 + xx**2) < 0.5).to(dtype)[None, None].expand(views, 1, size, size).contiguous()
    pos = torch.randn(views, 3, size, size, generator=g, dtype=dtype) * mask
    return pos, mask


def _net(dtype=torch.float32, seed=0):
    torch.manual_seed(seed)
    net = DeepMotionPrior(DMPOptions(enc=(4, 6, 8), skip=2)).to(dtype)
    for p in net.parameters():  # away from the identity init, so every path carries gradient
        torch.nn.init.normal_(p, std=0.3)
    return net


def _pass(net, pos, mask, plan=None):
    net.zero_grad()
    quat, trans = net(pos, mask, 0.4, plan=plan)
    (quat[:, 1:].sum() + trans.square().sum()).backward()
    grads = {n: p.grad.clone() for n, p in net.named_parameters() if p.grad is not None}
    return quat.detach(), trans.detach(), grads


def test_recorded_mask_terms_give_the_same_bits():
    net, (pos, mask) = _net(), _grid_inputs()
    plain = _pass(net, pos, mask)
    plan = net.mask_plan(mask)
    recording, replaying = _pass(net, pos, mask, plan), _pass(net, pos, mask, plan)
    for run in (recording, replaying):
        assert torch.equal(run[0], plain[0]) and torch.equal(run[1], plain[1])
        assert run[2].keys() == plain[2].keys()
        assert all(torch.equal(run[2][n], plain[2][n]) for n in plain[2])
    with pytest.raises(ValueError, match="another input mask"):
        net(pos, mask.clone(), 0.4, plan=plan)


def test_dmp_motion_records_its_plan_once_and_renews_it_for_a_new_mask_tensor():
    from drops_core.canonical_grids import CanonicalGrids

    pos, mask = _grid_inputs(views=2, size=16)
    grids = CanonicalGrids(positions=pos.permute(0, 2, 3, 1).contiguous(), mask=mask[:, 0] > 0)
    model = DMPMotion(grids, num_frames=3, options=DMPOptions(enc=(4, 6), skip=2))
    first = model.forward_frame(1)
    plan = model._mask_plan
    assert plan is not None and plan.source is model.mask_grid
    again = model.forward_frame(1)
    assert model._mask_plan is plan and all(torch.equal(a, b) for a, b in zip(first, again))
    model.mask_grid = model.mask_grid.clone()  # e.g. after .to(device)
    model.forward_frame(2)
    assert model._mask_plan is not plan and model._mask_plan.source is model.mask_grid


def _set_fused(net, fused: bool):
    for m in net.modules():
        if isinstance(m, PConvBlock):
            m.fused = fused


@pytest.mark.parametrize("dtype,rtol", [(torch.float32, 2e-4), (torch.float64, 1e-9)])
def test_fused_block_normalisation_matches_the_plain_modules(dtype, rtol):
    net, (pos, mask) = _net(dtype), _grid_inputs(dtype=dtype)
    _set_fused(net, False)
    plain = _pass(net, pos, mask)
    _set_fused(net, True)
    fused = _pass(net, pos, mask)
    for out_fused, out_plain in zip(fused[:2], plain[:2]):  # float rounding, relative to the output's magnitude
        assert torch.allclose(out_fused, out_plain, rtol=rtol, atol=rtol * float(out_plain.abs().max()))
    assert fused[2].keys() == plain[2].keys()
    for name, grad in plain[2].items():
        scale = float(grad.abs().max()) + 1e-12
        assert torch.allclose(fused[2][name], grad, rtol=rtol, atol=rtol * scale), name


def test_fused_normalisation_gradcheck_and_mask():
    g = torch.Generator().manual_seed(3)
    mask = (torch.rand(2, 1, 5, 6, generator=g) > 0.4).double()
    conv = (torch.randn(2, 3, 5, 6, generator=g, dtype=torch.float64) * mask).requires_grad_(True)
    params = [torch.randn(3, generator=g, dtype=torch.float64).requires_grad_(True) for _ in range(4)]
    # the input is zero outside the mask (the block's convolution guarantees it): so is the checked function's
    assert torch.autograd.gradcheck(lambda c, *p: masked_norm_film_act(c * mask, mask, *p, 1e-5, 0.2), (conv, *params))
    out = masked_norm_film_act(conv, mask, *params, 1e-5, 0.2)
    assert torch.all(out[mask.expand_as(out) == 0] == 0)


def test_unet_quaternions_are_unit():
    net, (pos, mask) = _net(), _grid_inputs()
    quat, _ = net(pos, mask, 0.2)
    assert torch.allclose(quat.norm(dim=1), torch.ones_like(quat[:, 0]), atol=1e-6)


def test_channels_last_network_matches_the_contiguous_one():
    net, (pos, mask) = _net(), _grid_inputs()
    assert net.memory_format == torch.channels_last
    fast = _pass(net, pos, mask)
    net.set_memory_format(torch.contiguous_format)
    plain = _pass(net, pos, mask)
    assert torch.allclose(fast[0], plain[0], atol=1e-5) and torch.allclose(fast[1], plain[1], rtol=1e-4, atol=1e-5)
    for name, grad in plain[2].items():
        assert torch.allclose(fast[2][name], grad, rtol=1e-3, atol=1e-4 * (float(grad.abs().max()) + 1e-12)), name

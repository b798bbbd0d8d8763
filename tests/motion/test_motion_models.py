"""drops_core.motion: partial conv, U-Net, MLP/direct variants, deformation."""

import math

import pytest
import torch

from drops_core.canonical_grids import CanonicalGrids
from drops_core.errors import DropsError
from drops_core.motion import DeepMotionPrior, MaskedBatchNorm2d, PartialConv2d, build_motion_model, time_encoding
from drops_core.motion.deform import deform
from drops_core.motion.factory import MOTION_MODELS
from drops_core.params.dmp_fit import DMPOptions, ModelOptions
from drops_core.quaternion import quat_multiply, quat_normalize, quat_rotate, quat_to_matrix

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tiny tensors (tests/conftest.py)


ID = torch.tensor([1.0, 0.0, 0.0, 0.0])


def toy_grids(V=2, H=16, W=16, seed=0, dedup=False):
    g = torch.Generator().manual_seed(seed)
    ys, xs = torch.meshgrid(torch.linspace(-1, 1, H), torch.linspace(-1, 1, W), indexing="ij")
    pos = torch.stack([xs, ys, 0.1 * torch.sin(3 * xs)], -1)[None].repeat(V, 1, 1, 1)
    pos = pos + torch.tensor([2.0, -1.0, 5.0]) + 0.01 * torch.randn(V, H, W, 3, generator=g)
    mask = (xs**2 + ys**2 < 0.8)[None].repeat(V, 1, 1)
    mask[1, :3] = False
    dm = (torch.rand(3, V, H, W, generator=g) > 0.2) if dedup else None
    return CanonicalGrids.from_tensors(
        pos, mask, colors=torch.rand(V, H, W, 3, generator=g), scales=torch.full((V, H, W), 0.02), dedup_masks=dm
    )


# -- partial convolution -------------------------------------------------------------------
def direct_pconv(x, mask, weight, bias, stride, pad):
    """Loop implementation of out = W*(X.M) sum(1)/S + b (S>0), else 0; mask' = S>0."""
    B, C, H, W = x.shape
    O, _, kh, kw = weight.shape
    multi = mask.shape[1] == C
    Ho, Wo = (H + 2 * pad - kh) // stride + 1, (W + 2 * pad - kw) // stride + 1
    out = torch.zeros(B, O, Ho, Wo, dtype=torch.float64)
    newm = torch.zeros(B, 1, Ho, Wo, dtype=torch.float64)
    win = (C if multi else 1) * kh * kw
    for b in range(B):
        for i in range(Ho):
            for j in range(Wo):
                acc = torch.zeros(O, dtype=torch.float64)
                S = 0.0
                for u in range(kh):
                    for v in range(kw):
                        y, z = i * stride - pad + u, j * stride - pad + v
                        if not (0 <= y < H and 0 <= z < W):
                            continue
                        m = mask[b, :, y, z].double()  # [C] or [1]
                        S += float(m.sum())
                        acc += weight[:, :, u, v].double() @ (x[b, :, y, z].double() * m.expand(C))
                if S > 0:
                    out[b, :, i, j] = acc * win / S + bias.double()
                    newm[b, 0, i, j] = 1.0
    return out, newm


@pytest.mark.parametrize("stride,multi", [(1, False), (2, False), (1, True)])
def test_partial_conv_matches_direct_rule(stride, multi):
    torch.manual_seed(0)
    C, O, H, W = 3, 5, 7, 6
    conv = PartialConv2d(C, O, 3, stride=stride, padding=1).double()
    x = torch.randn(2, C, H, W, dtype=torch.float64)
    mask = (torch.rand(2, C if multi else 1, H, W) > 0.4).double()
    mask[:, :, :4, :4] = 0.0  # a window that is all-empty -> output 0, mask 0
    out, nm = conv(x, mask)
    ref, refm = direct_pconv(x, mask, conv.weight.detach(), conv.bias.detach(), stride, 1)
    torch.testing.assert_close(out, ref)
    torch.testing.assert_close(nm, refm)
    if stride == 1:
        assert nm[0, 0, 1, 1] == 0 and out[0, :, 1, 1].abs().max() == 0


def test_partial_conv_ignores_masked_values():
    torch.manual_seed(1)
    conv = PartialConv2d(2, 3, 3, padding=1)
    x = torch.randn(1, 2, 8, 8)
    m = (torch.rand(1, 1, 8, 8) > 0.5).float()
    x2 = torch.where(m.bool(), x, torch.randn_like(x) * 100)
    torch.testing.assert_close(conv(x, m)[0], conv(x2, m)[0])


def test_partial_conv_count_equals_per_channel_mask():
    """The U-Net's fast path (valid-channel count for an already-masked concatenation) equals the per-channel mask."""
    g = torch.Generator().manual_seed(3)
    ma = (torch.rand(2, 1, 9, 11, generator=g) > 0.4).float()
    mb = (torch.rand(2, 1, 9, 11, generator=g) > 0.6).float()
    x = torch.cat([torch.randn(2, 3, 9, 11, generator=g) * ma, torch.randn(2, 2, 9, 11, generator=g) * mb], 1)
    per_channel = torch.cat([ma.expand(-1, 3, -1, -1), mb.expand(-1, 2, -1, -1)], 1)
    conv = PartialConv2d(5, 4, 3, stride=2, padding=1)
    out_m, new_m = conv(x, per_channel)
    out_c, new_c = conv(x, count=3 * ma + 2 * mb)
    assert torch.allclose(out_m, out_c, atol=1e-6) and torch.equal(new_m, new_c)
    with pytest.raises(ValueError, match="exactly one"):
        conv(x)


def test_masked_batchnorm_stats_over_valid_pixels():
    torch.manual_seed(2)
    bn = MaskedBatchNorm2d(3)
    x = torch.randn(2, 3, 5, 5)
    m = (torch.rand(2, 1, 5, 5) > 0.5).float()
    y = bn(x, m)
    vals = x.permute(1, 0, 2, 3)[:, m[:, 0].bool()]  # [3, n]
    ref = (vals - vals.mean(1, keepdim=True)) / torch.sqrt(vals.var(1, unbiased=False, keepdim=True) + 1e-5)
    torch.testing.assert_close(y.permute(1, 0, 2, 3)[:, m[:, 0].bool()], ref)
    assert y[m.expand_as(y) == 0].abs().max() == 0


# -- models --------------------------------------------------------------------------------
def test_time_encoding():
    g = time_encoding(0.25, 4)
    ref = []
    for k in range(4):
        ref += [math.sin(2**k * math.pi * 0.25), math.cos(2**k * math.pi * 0.25)]
    torch.testing.assert_close(g, torch.tensor(ref))


def test_motion_variants_are_the_stage_providers_and_unknown_names_fail():
    from stages import dmp_fit

    assert dmp_fit.PROVIDERS is MOTION_MODELS and MOTION_MODELS.names() == ["dmp", "mlp", "direct"]
    with pytest.raises(DropsError, match=r"unknown motion model provider 'unet' \(known: dmp, mlp, direct\)"):
        build_motion_model("unet", toy_grids(), 3, ModelOptions())


def test_variant_options_reach_the_model():
    grids = toy_grids()
    small = build_motion_model("dmp", grids, 3, ModelOptions(dmp=DMPOptions(enc=(4, 8, 8, 8), skip=2)))
    assert small.net.enc_widths == (4, 8, 8, 8) and small.net.skips[0].conv.out_channels == 2
    default = build_motion_model("dmp", grids, 3, ModelOptions())
    assert default.net.enc_widths == DMPOptions().enc
    c, diag = grids.bbox()
    for kind in MOTION_MODELS.names():  # every variant: centre and scale from the canonical bbox
        model = build_motion_model(kind, grids, 3, ModelOptions())
        assert torch.equal(model.center, c) and model.scale == 0.5 * diag


@pytest.mark.parametrize("kind", MOTION_MODELS.names())
def test_identity_at_init(kind):
    grids = toy_grids()
    model = build_motion_model(kind, grids, 6, ModelOptions())
    N = grids.num_gaussians
    for t in (0, 3, 5):
        q, d = model.forward_frame(t)
        assert q.shape == (N, 4) and d.shape == (N, 3)
        assert torch.equal(q, ID.expand(N, 4))
        assert torch.equal(d, torch.zeros(N, 3))
        means_t, quats_t = model.deformed(t)
        torch.testing.assert_close(means_t, grids.flat_positions(), rtol=0, atol=1e-6)
        assert torch.equal(quats_t, ID.expand(N, 4))


def test_dmp_grid_shapes_and_odd_sizes():
    net = DeepMotionPrior(DMPOptions())
    pos, mask = torch.randn(3, 3, 13, 10), (torch.rand(3, 1, 13, 10) > 0.3).float()
    q, t = net(pos, mask, 0.5)
    assert q.shape == (3, 4, 13, 10) and t.shape == (3, 3, 13, 10)


def _perturb(model, seed=0):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.1 * torch.randn(p.shape, generator=g))


def test_dmp_empty_pixels_do_not_leak():
    grids = toy_grids()
    model = build_motion_model("dmp", grids, 4, ModelOptions())
    _perturb(model)  # leave the identity init so the head is non-trivial
    model.eval()
    q1, t1 = model.forward_frame(2)
    assert t1.abs().max() > 0
    model.pos_grid[~grids.mask.unsqueeze(1).expand_as(model.pos_grid)] = 1e3 * torch.randn(int((~grids.mask).sum()) * 3)
    q2, t2 = model.forward_frame(2)
    torch.testing.assert_close(q1, q2)
    torch.testing.assert_close(t1, t2)
    model.train()  # batch statistics in both modes: same function
    q3, t3 = model.forward_frame(2)
    torch.testing.assert_close(t1, t3)


@pytest.mark.parametrize("kind", MOTION_MODELS.names())
def test_gradient_reaches_all_parameters_after_one_step(kind):
    grids = toy_grids(V=2, H=12, W=12)
    model = build_motion_model(kind, grids, 3, ModelOptions())
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    target = grids.flat_positions() + 0.05 * torch.randn(grids.num_gaussians, 3)
    t_index = 1
    for step in range(2):
        opt.zero_grad(set_to_none=True)
        means_t, quats_t = model.deformed(t_index)
        loss = (means_t - target).abs().mean() + (quats_t[:, 1:] - 0.1).abs().mean()
        loss.backward()
        if step == 1:
            params = dict(model.named_parameters())
            if kind == "direct":  # only the trained frame's parameters
                params = {n: p for n, p in params.items() if n.endswith(f".{t_index}")}
            for name, p in params.items():
                assert p.grad is not None and p.grad.abs().sum() > 0, name
        opt.step()
    if kind == "direct":
        assert model.quats[0].grad is None


def test_grids_flat_order_and_dedup():
    grids = toy_grids(dedup=True)
    idx = grids.flat_index()
    pix = grids.pixel_of()
    assert torch.equal(idx[pix[:, 0], pix[:, 1], pix[:, 2]], torch.arange(grids.num_gaussians))
    assert (idx[~grids.mask] == -1).all()
    assert torch.equal(grids.unflatten(grids.flat_positions())[grids.mask], grids.positions[grids.mask])
    s, act = grids.sample_dedup(torch.Generator().manual_seed(0))
    assert torch.equal(act, grids.dedup_masks[s][grids.mask])


# -- deformation ---------------------------------------------------------------------------
def rand_quat(n, seed):
    return quat_normalize(torch.randn(n, 4, generator=torch.Generator().manual_seed(seed)))


def test_quaternion_utils_consistent():
    q = rand_quat(10, 0)
    v = torch.randn(10, 3)
    torch.testing.assert_close(quat_rotate(q, v), (quat_to_matrix(q) @ v[..., None])[..., 0])
    R = quat_to_matrix(q)
    torch.testing.assert_close(R @ R.transpose(-1, -2), torch.eye(3).expand(10, 3, 3), atol=1e-5, rtol=0)
    a, b = rand_quat(10, 1), rand_quat(10, 2)
    torch.testing.assert_close(quat_to_matrix(quat_multiply(a, b)), quat_to_matrix(a) @ quat_to_matrix(b))
    # 90 degrees about z: x -> y
    qz = torch.tensor([[math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)]])
    torch.testing.assert_close(quat_rotate(qz, torch.tensor([[1.0, 0, 0]])), torch.tensor([[0.0, 1, 0]]))


@pytest.mark.parametrize("center", [None, torch.tensor([1.0, -2.0, 3.0])])
def test_deform_composition(center):
    N = 20
    mu, q0 = torch.randn(N, 3), rand_quat(N, 3)
    dq1, dq2 = rand_quat(N, 4), rand_quat(N, 5)
    t1, t2 = torch.randn(N, 3), torch.randn(N, 3)
    m1, q1 = deform(mu, q0, dq1, t1, center)
    m2, q2 = deform(m1, q1, dq2, t2, center)
    m12, q12 = deform(mu, q0, quat_multiply(dq2, dq1), quat_rotate(dq2, t1) + t2, center)
    torch.testing.assert_close(m2, m12, atol=1e-5, rtol=0)
    torch.testing.assert_close(q2, q12, atol=1e-6, rtol=0)


def test_centred_rotation_is_a_reparametrisation():
    N = 15
    mu, q0 = torch.randn(N, 3), rand_quat(N, 6)
    dq, dt = rand_quat(N, 7), torch.randn(N, 3)
    c = torch.tensor([4.0, 0.5, -1.0])
    a, qa = deform(mu, q0, dq, dt, center=c)
    b, qb = deform(mu, q0, dq, dt + c - quat_rotate(dq, c.expand(N, 3)), center=None)
    torch.testing.assert_close(a, b, atol=1e-5, rtol=0)
    torch.testing.assert_close(qa, qb)


def test_dmp_output_depends_on_time_in_the_interior():
    """gamma(t) is a per-batch constant; FiLM after BatchNorm keeps it (see unet.py)."""
    torch.manual_seed(0)
    pos, mask = torch.randn(2, 3, 16, 16), torch.ones(2, 1, 16, 16)
    net = DeepMotionPrior(DMPOptions(time_film=True))
    _perturb(net)
    _, a = net(pos, mask, 0.1)
    _, b = net(pos, mask, 0.9)
    assert (a - b)[:, :, 4:-4, 4:-4].abs().amax() > 0.1 * a.abs().amax()
    literal = DeepMotionPrior(DMPOptions(time_film=False))
    assert not any("film" in n for n, _ in literal.named_parameters())

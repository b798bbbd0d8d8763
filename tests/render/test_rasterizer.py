"""Rasteriser tests: fast paths (C++ kernel, pure torch) against the dense float64 reference."""

from __future__ import annotations

import pytest
import torch

from drops_core.render import _cpu_ext, gsplat_backend, rasterize, resolve_backend
from drops_core.render.binning import bin_cpp, bin_torch
from drops_core.render.projection import project_gaussians
from drops_core.render.reference import rasterize_reference
from drops_core.render.testing import hard_scene, intrinsics

KEYS = ("means", "quats", "scales", "opacities", "features")
CPU_BACKENDS = [
    pytest.param("cpp", marks=pytest.mark.skipif(not _cpu_ext.available(), reason=f"C++ kernel: {_cpu_ext.error()}")),
    "torch",
]


def needs_cuda_gsplat(fn):
    """``cuda``-marked (selected by ``pytest -m cuda``) and skipped without CUDA + gsplat."""
    return pytest.mark.cuda(pytest.mark.skipif(not gsplat_backend.available(), reason="needs CUDA + gsplat")(fn))


def _cast(scene, dtype):
    return {k: (v.to(dtype) if torch.is_tensor(v) else v) for k, v in scene.items()}


def _run(fn, scene, background=None, seed=5, **kw):
    """Render and backprop a fixed random linear loss; returns outputs and grads."""
    inp = {k: scene[k].clone().requires_grad_(True) for k in KEYS}
    rest = {k: v for k, v in scene.items() if k not in KEYS}
    bg = None if background is None else background.clone().requires_grad_(True)
    out = fn(**inp, **rest, background=bg, **kw)
    outs = out if isinstance(out, tuple) else (out.features, out.depth, out.alpha)
    feats, depth, alpha = outs
    g = torch.Generator().manual_seed(seed)
    w = [torch.randn(o.shape, generator=g, dtype=torch.float64).to(o.dtype) for o in outs]
    # weight depth by alpha: the alpha-normalised depth is ill-conditioned where alpha ~ 0
    loss = (feats * w[0]).sum() + (depth * alpha.detach() * w[1]).sum() + (alpha * w[2]).sum()
    loss.backward()
    grads = [inp[k].grad for k in KEYS] + ([bg.grad] if bg is not None else [])
    return outs, grads


@pytest.fixture(scope="module")
def scene():
    return hard_scene(n=320, d=3, width=40, height=32, seed=1, cameras=2)


@pytest.fixture(scope="module")
def reference(scene):
    bg = torch.tensor([0.2, 0.5, 0.9], dtype=torch.float64)
    return bg, _run(rasterize_reference, scene, background=bg)


@pytest.mark.parametrize("backend", CPU_BACKENDS)
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_matches_dense_reference(scene, reference, backend, dtype):
    bg, (ref_out, ref_grads) = reference
    out, grads = _run(rasterize, _cast(scene, dtype), background=bg.to(dtype), backend=backend)
    rf, rd, ra = ref_out
    f, d, a = (o.double() for o in out)
    assert f.shape == rf.shape == (2, 32, 40, 3) and a.shape == d.shape == (2, 32, 40, 1)
    assert (f - rf).abs().max() <= 1e-4
    assert (a - ra).abs().max() <= 1e-4
    assert (d * a - rd * ra).abs().max() <= 1e-4 * rd.abs().max()
    for name, gk, gr in zip(KEYS + ("background",), grads, ref_grads):
        rel = ((gk.double() - gr).norm() / gr.norm()).item()
        assert rel <= 1e-3, f"{name}: relative L2 {rel:.2e}"


def test_scene_covers_hard_cases(scene):
    proj = project_gaussians(
        scene["means"], scene["quats"], scene["scales"], scene["K"], scene["w2c"], scene["width"], scene["height"]
    )
    culled = (proj.radii == 0).all(-1)
    assert (proj.depths <= 0.01).any() and culled[proj.depths <= 0.01].all()
    assert (culled & (proj.depths > 0.01)).any()  # off-screen
    r = proj.radii[..., 0].double()
    mx = proj.means2d[..., 0].detach()
    assert ((mx - r < 0) & (mx + r > 0) & ~culled).any()  # straddling the border
    assert (r > scene["width"]).any() and (r <= 2).any()  # huge and sub-pixel
    ref = rasterize_reference(**scene)
    assert (ref[2] > 0.999).any()  # saturated stacks (T stop hit)


@pytest.mark.parametrize("backend", CPU_BACKENDS)
def test_gradcheck_float64(backend):
    torch.manual_seed(0)
    n, W, H = 5, 9, 7
    K = intrinsics(W, H, 60.0)[None]
    w2c = torch.eye(4, dtype=torch.float64)[None]
    z = torch.tensor([2.0, 2.5, 3.0, 3.5, 2.2], dtype=torch.float64)
    uv = torch.tensor([[3.3, 2.7], [5.1, 3.9], [4.2, 3.1], [1.6, 5.2], [7.4, 1.8]], dtype=torch.float64)
    means = torch.cat([(uv - K[0, :2, 2]) * z[:, None] / K[0, 0, 0], z[:, None]], -1)
    quats = torch.randn(n, 4, dtype=torch.float64)
    scales = (0.6 + torch.rand(n, 3, dtype=torch.float64)) * z[:, None] / K[0, 0, 0] * 1.5
    opac = torch.tensor([0.7, 0.5, 0.9, 0.3, 0.6], dtype=torch.float64)
    feats = torch.rand(n, 2, dtype=torch.float64)
    bg = torch.tensor([0.1, 0.4], dtype=torch.float64)

    def fn(m, q, s, o, f, b):
        out = rasterize(m, q, s, o, f, K, w2c, W, H, background=b, backend=backend)
        return out.features, out.depth * out.alpha, out.alpha

    args = tuple(t.clone().requires_grad_(True) for t in (means, quats, scales, opac, feats, bg))
    # full (slow) Jacobian check for the C++ kernel; the pure-torch path (autograd through
    # checkpointed chunks, many tiny ops) uses gradcheck's random-projection fast mode.
    assert torch.autograd.gradcheck(fn, args, eps=1e-6, atol=1e-6, rtol=1e-4, fast_mode=(backend == "torch"))


def test_binning_cpp_equals_torch(scene):
    if not _cpu_ext.available():
        pytest.skip("no C++ kernel")
    p = project_gaussians(
        scene["means"], scene["quats"], scene["scales"], scene["K"], scene["w2c"], scene["width"], scene["height"]
    )
    for ts in (4, 16):
        o1, i1 = bin_cpp(p.means2d, p.radii, p.depths, scene["width"], scene["height"], ts)
        o2, i2 = bin_torch(p.means2d, p.radii, p.depths, scene["width"], scene["height"], ts)
        assert torch.equal(o1, o2) and torch.equal(i1, i2)


@pytest.mark.parametrize("backend", CPU_BACKENDS)
def test_long_tile_lists_not_truncated(backend):
    """3000 faint Gaussians in one 16x16 tile: all must count (no cap, chunked lists)."""
    g = torch.Generator().manual_seed(3)
    n, W, H = 3000, 16, 16
    K = intrinsics(W, H, 60.0)[None]
    f = float(K[0, 0, 0])
    z = 2 + 3 * torch.rand(n, generator=g, dtype=torch.float64)
    uv = 4 + 8 * torch.rand(n, 2, generator=g, dtype=torch.float64)
    scene = dict(
        means=torch.cat([(uv - K[0, :2, 2]) * z[:, None] / f, z[:, None]], -1),
        quats=torch.randn(n, 4, generator=g, dtype=torch.float64),
        scales=(1 + torch.rand(n, 3, generator=g, dtype=torch.float64)) * z[:, None] / f,
        opacities=torch.full((n,), 0.01, dtype=torch.float64),
        features=torch.rand(n, 2, generator=g, dtype=torch.float64),
        K=K,
        w2c=torch.eye(4, dtype=torch.float64)[None],
        width=W,
        height=H,
    )
    ref = rasterize_reference(**scene)
    out = rasterize(**scene, backend=backend, tile_size=16)
    assert out.meta["n_isects"] == n  # one tile, every Gaussian listed
    assert (out.features - ref[0]).abs().max() <= 1e-9
    assert (out.alpha - ref[2]).abs().max() <= 1e-9
    assert ref[2].max() > 0.5  # many faint layers actually add up


@pytest.mark.parametrize("backend", CPU_BACKENDS)
def test_large_feature_dim_and_background(backend):
    s = hard_scene(n=120, d=70, width=24, height=20, seed=4)
    bg = torch.rand(70, dtype=torch.float64)
    ref = rasterize_reference(**s, background=bg)
    out = rasterize(**s, background=bg, backend=backend)
    assert out.features.shape == (1, 20, 24, 70)
    assert (out.features - ref[0]).abs().max() <= 1e-9


@pytest.mark.parametrize("backend", CPU_BACKENDS)
def test_empty_pixels_depth_zero_and_background(backend):
    W, H = 20, 10
    K = intrinsics(W, H, 60.0)[None]
    z = 3.0
    means = torch.tensor([[(2.0 - K[0, 0, 2]) * z / K[0, 0, 0], 0.0, z]], dtype=torch.float64)
    out = rasterize(
        means,
        torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64),
        torch.full((1, 3), 0.05, dtype=torch.float64),
        torch.tensor([0.8], dtype=torch.float64),
        torch.ones(1, 1, dtype=torch.float64),
        K,
        torch.eye(4, dtype=torch.float64)[None],
        W,
        H,
        background=torch.tensor([0.25], dtype=torch.float64),
        backend=backend,
    )
    empty = out.alpha[..., 0] == 0
    assert empty.any() and (~empty).any()
    assert (out.depth[empty] == 0).all()
    assert torch.allclose(out.features[empty], torch.tensor(0.25, dtype=torch.float64))
    assert torch.allclose(out.depth[~empty], torch.tensor(z, dtype=torch.float64))


@pytest.mark.parametrize("backend", CPU_BACKENDS)
def test_pixel_convention_integer_centres(backend):
    """A Gaussian projecting onto (cx, cy) peaks exactly on pixel (row cy, col cx)."""
    W, H = 15, 11
    K = torch.tensor([[[20.0, 0, 6.0], [0, 20.0, 4.0], [0, 0, 1]]], dtype=torch.float64)
    out = rasterize(
        torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64),
        torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64),
        torch.full((1, 3), 0.1, dtype=torch.float64),
        torch.tensor([0.9], dtype=torch.float64),
        torch.ones(1, 1, dtype=torch.float64),
        K,
        torch.eye(4, dtype=torch.float64)[None],
        W,
        H,
        backend=backend,
    )
    a = out.alpha[0, ..., 0]
    assert divmod(int(a.argmax()), W) == (4, 6)
    assert torch.allclose(a[4, 5], a[4, 7]) and torch.allclose(a[3, 6], a[5, 6])
    assert torch.allclose(out.meta["means2d"][0, 0], torch.tensor([6.0, 4.0], dtype=torch.float64))


@pytest.mark.parametrize("backend", CPU_BACKENDS)
def test_means2d_gradient_and_meta(scene, backend):
    s = _cast(scene, torch.float32)
    inp = {k: s[k].clone().requires_grad_(True) for k in KEYS}
    out = rasterize(**inp, K=s["K"], w2c=s["w2c"], width=s["width"], height=s["height"], backend=backend)
    m2d = out.meta["means2d"]
    m2d.retain_grad()
    out.features.sum().backward()
    C, N = 2, s["means"].shape[0]
    assert m2d.shape == (C, N, 2) and out.meta["depths"].shape == (C, N)
    assert out.meta["radii"].shape == (C, N, 2) and out.meta["radii"].dtype == torch.int32
    visible = (out.meta["radii"] > 0).all(-1)
    assert m2d.grad.shape == (C, N, 2)
    assert (m2d.grad[~visible] == 0).all() and (m2d.grad[visible].abs().sum(-1) > 0).any()
    assert out.meta["backend"] == backend


def test_quaternion_normalisation_and_auto_backend(scene):
    s = dict(scene)
    out1 = rasterize(**s)
    s["quats"] = scene["quats"] * 3.7
    out2 = rasterize(**s)
    assert torch.allclose(out1.features, out2.features, atol=1e-12)
    expect = "cpp" if _cpu_ext.available() else "torch"
    assert resolve_backend("auto", torch.device("cpu")) == expect == out1.meta["backend"]


def test_torch_backend_small_chunks_same_result(scene):
    from drops_core.render.torch_backend import composite_torch

    p = project_gaussians(
        scene["means"], scene["quats"], scene["scales"], scene["K"], scene["w2c"], scene["width"], scene["height"]
    )
    C, N = p.depths.shape
    args = (
        p.means2d,
        p.conics,
        scene["opacities"][None].expand(C, N),
        scene["features"][None].expand(C, N, 3),
        p.depths,
        p.radii,
        scene["width"],
        scene["height"],
    )
    a = composite_torch(*args, tile_size=16, chunk=64)
    b = composite_torch(*args, tile_size=8, chunk=7, budget=2000)
    for x, y in zip(a[:3], b[:3]):
        assert torch.allclose(x, y, atol=1e-12)


def test_gsplat_unavailable_raises_clearly(scene):
    if gsplat_backend.available():
        pytest.skip("gsplat is available here")
    with pytest.raises(RuntimeError, match="gsplat"):
        rasterize(**scene, backend="gsplat")
    with pytest.raises(ValueError):
        rasterize(**scene, backend="nope")


@needs_cuda_gsplat
def test_gsplat_matches_cpu(scene):
    """Same Gaussians, same loss: gsplat within compare.TOLERANCES of the CPU kernel (outputs and gradients)."""
    from drops_core.render.compare import compare_renders, failures, render_with_grads, renderer

    s32 = _cast(scene, torch.float32)
    bg = torch.tensor([0.2, 0.5, 0.9])
    ref = render_with_grads(renderer("cpp" if _cpu_ext.available() else "torch"), s32, bg)
    got = render_with_grads(renderer("gsplat"), s32, bg, device="cuda")
    assert failures(compare_renders(got, ref)) == []


@needs_cuda_gsplat
def test_gsplat_means2d_convention(scene):
    cuda = {k: (v.float().cuda() if torch.is_tensor(v) else v) for k, v in scene.items()}
    gs = rasterize(**cuda, backend="gsplat")
    cpu = rasterize(**_cast(scene, torch.float32), backend="auto")
    vis = (cpu.meta["radii"] > 0).all(-1)
    assert torch.allclose(gs.meta["means2d_scene"].cpu()[vis], cpu.meta["means2d"].detach()[vis], atol=1e-3)


@pytest.mark.parametrize("backend", CPU_BACKENDS)
def test_tile_size_does_not_change_result(scene, backend):
    outs = [rasterize(**scene, backend=backend, tile_size=ts) for ts in (5, 8, 16)]
    for o in outs[1:]:
        assert torch.allclose(o.features, outs[0].features, atol=1e-12)
        assert torch.allclose(o.alpha, outs[0].alpha, atol=1e-12)


@pytest.mark.parametrize("backend", CPU_BACKENDS)
def test_no_gaussians(backend):
    K = intrinsics(8, 6)[None]
    z = torch.zeros(0, 3, dtype=torch.float64)
    out = rasterize(
        z,
        torch.zeros(0, 4, dtype=torch.float64),
        z,
        torch.zeros(0, dtype=torch.float64),
        torch.zeros(0, 2, dtype=torch.float64),
        K,
        torch.eye(4, dtype=torch.float64)[None],
        8,
        6,
        background=torch.tensor([0.3, 0.7], dtype=torch.float64),
        backend=backend,
    )
    assert out.features.shape == (1, 6, 8, 2) and (out.alpha == 0).all() and (out.depth == 0).all()
    assert torch.allclose(out.features[0, 0, 0], torch.tensor([0.3, 0.7], dtype=torch.float64))

"""The gsplat adapter: the arguments it builds and how it reads gsplat's outputs (CPU), the real gsplat signature
(where gsplat is installed), and gsplat against the CPU kernel on every edge case (``cuda``-marked)."""

from __future__ import annotations

import inspect

import pytest
import torch

from drops_core.render import _cpu_ext, gsplat_backend
from drops_core.render.compare import CASE_KINDS, case_scene, compare_renders, failures, render_with_grads, renderer
from drops_core.render.conventions import GSPLAT_PIXEL_OFFSET
from drops_core.render.gsplat_backend import gsplat_arguments, per_axis_radii, split_render
from drops_core.render.projection import EPS2D, NEAR_PLANE


@pytest.fixture(scope="module")
def scene():
    return case_scene("all", n=64, width=24, height=16, cameras=2, dtype=torch.float64)


def _args(scene, background):
    return gsplat_arguments(
        *(scene[k] for k in ("means", "quats", "scales", "opacities", "features", "K", "w2c")),
        scene["width"],
        scene["height"],
        background,
    )


def test_arguments_background_has_no_depth_column(scene):
    """gsplat appends the depth channel's background itself in RGB+ED mode: ours must be [C, D]."""
    kw = _args(scene, torch.tensor([0.2, 0.5, 0.9], dtype=torch.float64))
    assert kw["render_mode"] == "RGB+ED"
    assert kw["backgrounds"].shape == (2, 3)
    assert torch.equal(kw["backgrounds"][1], torch.tensor([0.2, 0.5, 0.9]))
    assert _args(scene, None)["backgrounds"] is None


def test_arguments_conventions(scene):
    kw = _args(scene, None)
    assert all(
        kw[k].dtype == torch.float32 for k in ("means", "quats", "scales", "opacities", "colors", "viewmats", "Ks")
    )
    shift = kw["Ks"] - scene["K"].float()
    assert torch.equal(shift[:, :2, 2], torch.full((2, 2), GSPLAT_PIXEL_OFFSET))  # principal point +0.5 px
    shift[:, :2, 2] = 0
    assert (shift == 0).all()
    assert torch.equal(kw["viewmats"], scene["w2c"].float())  # world-to-camera, as given
    assert (kw["packed"], kw["rasterize_mode"], kw["eps2d"], kw["near_plane"]) == (False, "classic", EPS2D, NEAR_PLANE)
    assert kw["sh_degree"] is None and kw["absgrad"] is False  # colours are post-activation


def test_split_render_depth_and_dtype():
    render = torch.tensor([[[[0.1, 0.2, 0.3, 2.5], [0.0, 0.0, 0.0, 0.0]]]])  # [C=1, H=1, W=2, D+1=4]
    alphas = torch.tensor([[[[0.5], [0.0]]]])
    f, d, a = split_render(render, alphas, 3, torch.float64)
    assert f.shape == (1, 1, 2, 3) and d.shape == a.shape == (1, 1, 2, 1) and f.dtype == torch.float64
    assert d[0, 0, 0, 0] == 2.5 and d[0, 0, 1, 0] == 0


def test_per_axis_radii_both_gsplat_layouts():
    r14 = torch.tensor([[3, 0]], dtype=torch.int32)  # gsplat 1.4: [C, N]
    r15 = torch.tensor([[[3, 2], [0, 0]]], dtype=torch.int32)  # gsplat 1.5: [C, N, 2]
    assert per_axis_radii(r14).tolist() == [[[3, 3], [0, 0]]]
    assert per_axis_radii(r15).tolist() == r15.tolist()


def test_arguments_bind_to_the_installed_gsplat(scene):
    gsplat = pytest.importorskip("gsplat")
    sig = inspect.signature(gsplat.rasterization)
    sig.bind(**_args(scene, torch.ones(3, dtype=torch.float64)))  # every name we pass exists
    for name in ("backgrounds", "render_mode", "rasterize_mode", "eps2d", "packed"):
        assert name in sig.parameters


def _needs_cuda_gsplat(fn):
    return pytest.mark.cuda(pytest.mark.skipif(not gsplat_backend.available(), reason="needs CUDA + gsplat")(fn))


@_needs_cuda_gsplat
@pytest.mark.parametrize("case", list(CASE_KINDS))
def test_gsplat_edge_cases_match_cpu(case):
    s = case_scene(case, n=400, width=48, height=32)
    bg = torch.tensor([0.2, 0.5, 0.9])
    ref = render_with_grads(renderer("cpp" if _cpu_ext.available() else "torch"), s, bg)
    got = render_with_grads(renderer("gsplat"), s, bg, device="cuda")
    assert failures(compare_renders(got, ref)) == []


@_needs_cuda_gsplat
def test_gsplat_many_channels_and_float64_inputs():
    """D = 70 (gsplat chunks 32 channels at a time and pads 7 to 8); float64 inputs come back float64."""
    s = case_scene("all", n=160, width=32, height=24, d=70, dtype=torch.float64)
    bg = torch.linspace(0.1, 0.9, 70, dtype=torch.float64)
    ref = render_with_grads(renderer("cpp" if _cpu_ext.available() else "torch"), s, bg)
    got = render_with_grads(renderer("gsplat"), s, bg, device="cuda")
    assert failures(compare_renders(got, ref)) == []
    from drops_core.render import rasterize

    out = rasterize(**{k: (v.cuda() if torch.is_tensor(v) else v) for k, v in s.items()}, backend="gsplat")
    assert out.features.dtype == torch.float64 and out.features.shape == (2, 24, 32, 70)

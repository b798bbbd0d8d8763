"""One renderer against another on the same Gaussians: forward colour / depth / alpha and the gradients of a fixed
random linear loss w.r.t. every input (the harness of bench/gpu_check.py: gsplat against the C++ CPU kernel; on a
machine without CUDA, the CPU backends against the dense float64 reference).

Depth is compared where it is well defined: the alpha-weighted depth (depth * alpha, the accumulated camera z) over
all pixels, and the alpha-normalised depth only where alpha >= ``DEPTH_ALPHA_MIN`` (it is 0/0-like where alpha ~ 0).
"""

from __future__ import annotations

import torch

from .reference import rasterize_reference
from .testing import hard_scene

KEYS = ("means", "quats", "scales", "opacities", "features")
GRAD_KEYS = KEYS + ("background",)
# hard_scene's Gaussian kinds (index % 8): which subset makes each edge case
CASE_KINDS = {
    "random": (0,),
    "behind_camera": (0, 1),
    "off_screen": (0, 2, 3),
    "huge": (0, 4),
    "tiny": (0, 5),
    "anisotropic": (0, 6),
    "overlap": (0, 7),
    "all": tuple(range(8)),
}
DEPTH_ALPHA_MIN = 0.05
#: float32 against float32/float64: values off by > abs (x max(1, max |ref|)) on at most frac_over of them, none by
#: > max_rel; gradients within grad_rel_l2 (relative L2). Measured cpp float32 vs the float64 reference: <= 1 pixel
#: over abs per case (alpha-threshold flips), gradients <= 3e-4.
TOLERANCES = {"abs": 1e-3, "frac_over": 1e-3, "max_rel": 0.05, "grad_rel_l2": 1e-2}


def case_scene(
    case: str,
    n: int = 800,
    width: int = 64,
    height: int = 48,
    seed: int = 0,
    cameras: int = 2,
    d: int = 3,
    dtype=torch.float32,
) -> dict:
    """hard_scene's Gaussians of the kinds ``CASE_KINDS[case]`` (kind 0 = ordinary on-screen ones, so no case renders
    an empty image), on CPU in ``dtype``."""
    if case not in CASE_KINDS:
        raise ValueError(f"unknown case {case!r}; expected one of {tuple(CASE_KINDS)}")
    s = hard_scene(n=n, d=d, width=width, height=height, seed=seed, cameras=cameras)
    kinds = torch.arange(n) % 8
    keep = torch.isin(kinds, torch.tensor(CASE_KINDS[case]))
    out = {k: (s[k][keep] if k in KEYS else s[k]) for k in s}
    return {k: (v.to(dtype) if torch.is_tensor(v) else v) for k, v in out.items()}


def render_with_grads(render, scene: dict, background: torch.Tensor | None, device="cpu", seed: int = 5) -> dict:
    """``render(**inputs, background=...) -> (features, depth, alpha)`` on ``device``; backprops the loss
    sum(w0 * features) + sum(w1 * depth * alpha) + sum(w2 * alpha) with weights drawn on CPU from ``seed`` (the same
    for every renderer). Returns CPU float64 ``features``, ``depth``, ``alpha`` and ``grads`` {name: tensor}."""
    dev = torch.device(device)
    inp = {k: scene[k].detach().to(dev).clone().requires_grad_(True) for k in KEYS}
    rest = {k: (v.to(dev) if torch.is_tensor(v) else v) for k, v in scene.items() if k not in KEYS}
    bg = None if background is None else background.detach().to(dev, scene["means"].dtype).clone().requires_grad_(True)
    feats, depth, alpha = render(**inp, **rest, background=bg)
    g = torch.Generator().manual_seed(seed)
    w = [torch.randn(o.shape, generator=g, dtype=torch.float64).to(dev, o.dtype) for o in (feats, depth, alpha)]
    loss = (feats * w[0]).sum() + (depth * alpha * w[1]).sum() + (alpha * w[2]).sum()
    loss.backward()
    grads = {k: inp[k].grad for k in KEYS}
    if bg is not None:
        grads["background"] = bg.grad
    cpu = lambda t: (torch.zeros(()) if t is None else t.detach()).to("cpu", torch.float64)  # noqa: E731
    return {
        "features": cpu(feats),
        "depth": cpu(depth),
        "alpha": cpu(alpha),
        "grads": {k: cpu(v) for k, v in grads.items()},
    }


def _max_abs(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max()) if a.numel() else 0.0


def _rel_l2(a: torch.Tensor, ref: torch.Tensor) -> float:
    num, den = float((a - ref).norm()), float(ref.norm())
    return num / den if den > 0 else (0.0 if num == 0 else float("inf"))


def _image_errors(a: torch.Tensor, ref: torch.Tensor, tol_abs: float) -> dict:
    """max abs error; ``max_rel`` = max abs / max(1, max |ref|); ``frac_over`` = fraction of values whose error
    exceeds ``tol_abs`` * max(1, max |ref|) (float32 flips a few pixels across the 1/255 alpha threshold)."""
    if not ref.numel():
        return {"max_abs": 0.0, "max_rel": 0.0, "frac_over": 0.0, "n_over": 0, "values": 0}
    err = (a - ref).abs()
    scale = max(1.0, float(ref.abs().max()))
    n_over = int((err > tol_abs * scale).sum())
    return {
        "max_abs": float(err.max()),
        "max_rel": float(err.max()) / scale,
        "frac_over": n_over / ref.numel(),
        "n_over": n_over,
        "values": int(ref.numel()),
    }


def compare_renders(a: dict, ref: dict, tol: dict = TOLERANCES) -> dict:
    """Errors of render ``a`` against ``ref`` (outputs of :func:`render_with_grads`)."""
    out = {k: _image_errors(a[k], ref[k], tol["abs"]) for k in ("features", "alpha")}
    out["depth_x_alpha"] = _image_errors(a["depth"] * a["alpha"], ref["depth"] * ref["alpha"], tol["abs"])
    well = (ref["alpha"] >= DEPTH_ALPHA_MIN) & (a["alpha"] >= DEPTH_ALPHA_MIN)
    out["depth"] = _image_errors(a["depth"][well], ref["depth"][well], tol["abs"])
    out["grads"] = {
        k: {"rel_l2": _rel_l2(a["grads"][k], ref["grads"][k]), "max_abs": _max_abs(a["grads"][k], ref["grads"][k])}
        for k in ref["grads"]
        if k in a["grads"]
    }
    return out


def failures(errors: dict, tol: dict = TOLERANCES) -> list[str]:
    """The entries of ``errors`` (from :func:`compare_renders`) beyond ``tol``, as readable strings: an image output
    fails when more than ``tol["frac_over"]`` of its values (and more than 2) are off by more than the abs tolerance,
    or any value by more than ``tol["max_rel"]``; a gradient when its relative L2 error exceeds
    ``tol["grad_rel_l2"]``."""
    bad = []
    for k in ("features", "alpha", "depth_x_alpha", "depth"):
        e = errors[k]
        if e["n_over"] > max(2.0, tol["frac_over"] * e["values"]) or e["max_rel"] > tol["max_rel"]:
            bad.append(f"{k}: {e['frac_over']:.2%} of values off by > {tol['abs']:g}, max {e['max_abs']:.3g}")
    bad += [
        f"grad {k} rel L2 {e['rel_l2']:.3g} > {tol['grad_rel_l2']:g}"
        for k, e in errors["grads"].items()
        if not e["rel_l2"] <= tol["grad_rel_l2"]
    ]
    return bad


def renderer(name: str):
    """``render(**scene, background) -> (features, depth, alpha)`` for a backend name or "reference"."""
    if name == "reference":
        return lambda **kw: rasterize_reference(**kw)
    from .rasterize import rasterize

    def run(**kw):
        out = rasterize(**kw, backend=name)
        return out.features, out.depth, out.alpha

    return run

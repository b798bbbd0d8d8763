"""The isometry sum of drops_core.motion.losses as one C++ kernel (``_isometry_kernel.cpp``), with its backward.

``isometry_sum(means_t, nb, d0)`` = sum over the pairs (a, j) of ``nb`` of w_aj | d0_aj − ||μ_i − μ_j|| |, i the
anchor — the value of the torch expression ``(nb.weight * (d0 - neighbour_distances(means_t, nb)).abs()).sum()``
(float tolerance: the kernel sums in double) with the same gradient. Why: with 200 neighbours per Gaussian the
torch expression gathers and scatters [N, 200, 3] tensors every step (the scatter of the gather's backward is
deterministic only through a sort), about half of a motion-fit step on the CPU; the kernel reads each pair once in
the forward and twice in the backward, and gives every gradient row to one thread (deterministic for any thread
count). The neighbour lists' transpose (which pairs end at each Gaussian) is built once per neighbour structure.
Set ``DROPS_ISOMETRY_NO_CPP=1`` to use the torch expression instead.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import torch
from torch import Tensor

from drops_core.native import NativeKernel

from .neighbours import Neighbours


def _declare(lib: ctypes.CDLL) -> None:
    i64, ptr = ctypes.c_int64, ctypes.c_void_p
    for suf in ("f32", "f64"):
        fwd, bwd = getattr(lib, f"drops_isometry_forward_{suf}"), getattr(lib, f"drops_isometry_backward_{suf}")
        fwd.argtypes, fwd.restype = [i64, i64] + [ptr] * 5 + [i64], ctypes.c_double
        bwd.argtypes, bwd.restype = [i64, i64, i64] + [ptr] * 9 + [ctypes.c_double, ptr, i64], None


KERNEL = NativeKernel(
    "isometry",
    Path(__file__).with_name("_isometry_kernel.cpp"),
    stem="drops_isometry",
    abi=1,
    declare=_declare,
    disable_env="DROPS_ISOMETRY_NO_CPP",
)


def usable(means: Tensor) -> bool:
    """Whether the kernel can compute the isometry of ``means``: built, on the CPU, float32 or float64."""
    return means.device.type == "cpu" and means.dtype in (torch.float32, torch.float64) and KERNEL.available()


def incoming_pairs(nb: Neighbours, weight: Tensor, d0: Tensor, num_points: int) -> tuple[Tensor, ...]:
    """The transpose of ``nb`` for the backward: (offsets [num_points + 1], src [P·k], weight [P·k], d0 [P·k]) —
    the pairs whose neighbour is Gaussian n are entries ``offsets[n]:offsets[n + 1]``, in increasing pair order,
    with their anchor's Gaussian id, weight and canonical distance (``weight`` / ``d0`` [P, k] as the kernel reads
    them). Cached on ``nb`` for the last ``d0`` object it was asked for (d0 is never changed in place: the fit
    computes it once)."""
    cached = getattr(nb, "_incoming", None)
    if cached is not None and cached[0] == num_points and cached[1] is d0 and cached[4].dtype == weight.dtype:
        return cached[2:]
    flat = nb.index.reshape(-1).cpu()
    order = torch.argsort(flat, stable=True)
    counts = torch.bincount(flat, minlength=num_points)
    offsets = torch.zeros(num_points + 1, dtype=torch.int64)
    offsets[1:] = torch.cumsum(counts, 0)
    src = nb.anchors[order // nb.k].contiguous()
    plan = (offsets, src, weight.reshape(-1)[order].contiguous(), d0.reshape(-1).to(weight.dtype)[order].contiguous())
    nb._incoming = (num_points, d0, *plan)
    return plan


def _ptr(t: Tensor) -> int:
    return t.data_ptr()


class _IsometrySum(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means: Tensor, nb: Neighbours, d0: Tensor) -> Tensor:
        x = means.detach().contiguous()
        weight, dist0 = nb.weight.to(x.dtype).contiguous(), d0.to(x.dtype).contiguous()
        anchors, index = nb.anchors.contiguous(), nb.index.contiguous()
        suf = "f32" if x.dtype == torch.float32 else "f64"
        total = getattr(KERNEL.load(), f"drops_isometry_forward_{suf}")(
            anchors.numel(), nb.k, *map(_ptr, (x, anchors, index, weight, dist0)), torch.get_num_threads()
        )
        ctx.save_for_backward(x, anchors, index, weight, dist0)
        ctx.nb, ctx.d0 = nb, d0
        return x.new_tensor(total)

    @staticmethod
    def backward(ctx, grad_out: Tensor):
        x, anchors, index, weight, dist0 = ctx.saved_tensors
        incoming = incoming_pairs(ctx.nb, weight, ctx.d0, x.shape[0])
        grad = torch.zeros_like(x)
        suf = "f32" if x.dtype == torch.float32 else "f64"
        getattr(KERNEL.load(), f"drops_isometry_backward_{suf}")(
            x.shape[0],
            anchors.numel(),
            ctx.nb.k,
            *map(_ptr, (x, anchors, index, weight, dist0, *incoming)),
            float(grad_out),
            _ptr(grad),
            torch.get_num_threads(),
        )
        return grad, None, None


def isometry_sum(means_t: Tensor, nb: Neighbours, d0: Tensor) -> Tensor:
    """Σ_(a, j) w_aj |d0_aj − ||μ_anchor(a) − μ_index(a, j)|| | of ``means_t`` [N, 3] (0-dim tensor, differentiable
    in ``means_t``); see the module docstring. Call only when :func:`usable`."""
    return _IsometrySum.apply(means_t, nb, d0)

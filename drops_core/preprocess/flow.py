"""Dense optical flow (OpenCV DIS or Farneback) and helpers to sample and chain it.

A flow field ``F`` for the pair (a, b) is ``[H, W, 2]`` float32 (dx, dy) in pixels: the pixel centre (x, y) of
image a moves to (x + F[y, x, 0], y + F[y, x, 1]) in image b (OpenCV convention, pixel centres at integer coords).
"""

from __future__ import annotations

import cv2
import numpy as np

METHODS = ("dis", "farneback")


def to_gray(image: np.ndarray) -> np.ndarray:
    """[H, W, 3] RGB uint8 (or float in [0, 1]) or [H, W] → [H, W] uint8."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if img.ndim == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(img)


class FlowEstimator:
    """Dense flow between two images. ``method``: "dis" (DIS, preset ``medium`` with small dense patches —
    ``patch_size`` 4 px, stride 1 — plus variational refinement) or "farneback". Small patches matter on small
    objects over a static background: 8-px patches underestimate the object's motion by ~25% on the 128² demo.
    ``init`` (optional [H, W, 2]) warm-starts the estimate (used for long-range flow). ``iterations`` > 1 re-runs
    DIS on the second image warped by the current estimate and adds the residual flow, which removes most of DIS's
    motion underestimation (≈8% → ≈4% on the demo; chained tracks drift correspondingly less)."""

    def __init__(self, method: str, patch_size: int = 4, patch_stride: int = 1, iterations: int = 1):
        if method not in METHODS:
            raise ValueError(f"unknown flow method '{method}' (known: {', '.join(METHODS)})")
        self.method = method
        self.iterations = max(1, int(iterations))
        if method == "dis":
            dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
            dis.setPatchSize(int(patch_size))
            dis.setPatchStride(int(patch_stride))
            dis.setGradientDescentIterations(25)
            dis.setFinestScale(0)
            dis.setVariationalRefinementIterations(5)
            self._dis = dis

    def __call__(self, a: np.ndarray, b: np.ndarray, init: np.ndarray | None = None) -> np.ndarray:
        ga, gb = to_gray(a), to_gray(b)
        if self.method == "dis":
            if init is not None:  # DIS uses a same-size float32 2-channel flow argument as its initialisation
                flow = self._dis.calc(ga, gb, np.ascontiguousarray(init, dtype=np.float32).copy())
            else:
                flow = self._dis.calc(ga, gb, None)
            for _ in range(self.iterations - 1):  # residual flow of a against b warped back by the estimate
                flow = flow + self._dis.calc(ga, backward_warp_gray(gb, flow), None)
        else:
            flow = cv2.calcOpticalFlowFarneback(
                ga,
                gb,
                None if init is None else init.astype(np.float32).copy(),
                pyr_scale=0.5,
                levels=4,
                winsize=9,
                iterations=5,
                poly_n=5,
                poly_sigma=1.1,
                flags=0 if init is None else cv2.OPTFLOW_USE_INITIAL_FLOW,
            )
        return flow.astype(np.float32)  # [H, W, 2]


def backward_warp_gray(gray: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """uint8 [H, W] image b resampled at p + F(p) (cubic, border replicated): ≈ image a where the flow is right."""
    h, w = flow.shape[:2]
    xx, yy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return cv2.remap(gray, xx + flow[..., 0], yy + flow[..., 1], cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)


REMAP_WIDTH = 4096  # points per row of the sampling map of `sample`


def sample(field: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Bilinearly sample ``field`` ([H, W, C] or [H, W]) at points ``pts`` ([N, 2] x, y pixels); points outside
    are clamped to the border. Returns [N, C] (or [N])."""
    pts = np.asarray(pts, dtype=np.float32).reshape(-1, 2)
    f = np.ascontiguousarray(field, dtype=np.float32)
    n = len(pts)
    if n == 0:  # cv2.remap refuses an empty map
        return np.zeros((0, f.shape[2]) if f.ndim == 3 else (0,), np.float32)
    # cv2.remap needs map sides < 32767 (SHRT_MAX): the points go in as rows of at most REMAP_WIDTH (a 256² image's
    # 65 536 pixel points as one column failed); each point is sampled on its own, so the layout changes no value
    width = max(1, min(n, REMAP_WIDTH))
    rows = -(-n // width)
    grid = np.zeros((rows * width, 2), np.float32)
    grid[:n] = pts
    grid = grid.reshape(rows, width, 2)
    out = cv2.remap(f, grid[..., 0], grid[..., 1], interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    out = out.reshape(rows * width, -1)[:n]
    return out if f.ndim == 3 else out.reshape(n)


def advect(pts: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """Move points [N, 2] along the flow of their pair: p + F(p)."""
    return np.asarray(pts, dtype=np.float32) + sample(flow, pts)


def forward_backward_error(pts: np.ndarray, fwd: np.ndarray, bwd: np.ndarray):
    """For points [N, 2] in image a with flows a→b (``fwd``) and b→a (``bwd``): (moved points [N, 2], round-trip
    error [N] in pixels, forward displacement magnitude [N])."""
    d = sample(fwd, pts)
    moved = np.asarray(pts, dtype=np.float32) + d
    back = moved + sample(bwd, moved)
    return moved, np.linalg.norm(back - pts, axis=1), np.linalg.norm(d, axis=1)


def fb_consistent(err: np.ndarray, disp: np.ndarray, abs_px: float = 1.0, rel: float = 0.05) -> np.ndarray:
    """The usual forward–backward test: round-trip error ≤ abs_px + rel · |displacement| (both in pixels)."""
    return err <= abs_px + rel * disp


def compose(f_ab: np.ndarray, f_bc: np.ndarray) -> np.ndarray:
    """Dense composition a→c = F_ab(p) + F_bc(p + F_ab(p)) ([H, W, 2])."""
    h, w = f_ab.shape[:2]
    xx, yy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    mx, my = xx + f_ab[..., 0], yy + f_ab[..., 1]
    f2 = cv2.remap(
        np.ascontiguousarray(f_bc, dtype=np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    return f_ab + f2


def backward_warp(image: np.ndarray, flow_ba: np.ndarray, interpolation=cv2.INTER_LINEAR) -> np.ndarray:
    """Resample ``image`` (of frame a) into frame b using the b→a flow: out(p) = image(p + F_ba(p))."""
    h, w = flow_ba.shape[:2]
    xx, yy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return cv2.remap(
        np.ascontiguousarray(image, dtype=np.float32),
        xx + flow_ba[..., 0],
        yy + flow_ba[..., 1],
        interpolation,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )

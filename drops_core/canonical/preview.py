"""PNG contact sheets of per-view grids: one column per view, rows colour / mask / depth (grey, near = white)."""

from __future__ import annotations

import numpy as np


def depth_to_grey(depth: np.ndarray) -> np.ndarray:
    """[H, W] metres (0 = none) → [H, W, 3] in [0, 1]: near white, far dark, none black."""
    d = np.asarray(depth, np.float32)
    v = d > 0
    out = np.zeros(d.shape + (3,), np.float32)
    if v.any():
        lo, hi = np.quantile(d[v], [0.01, 0.99])
        g = 1.0 - 0.8 * np.clip((d - lo) / max(hi - lo, 1e-9), 0, 1)
        out[v] = g[v][:, None]
    return out


def contact_sheet(colors, masks, depths, pad: int = 2) -> np.ndarray:
    """colors [V,H,W,3] in [0,1], masks [V,H,W], depths [V,H,W] → [3H+4pad, V(W+pad)+pad, 3] float in [0,1]."""
    V, H, W = np.asarray(masks).shape
    rows = [
        np.asarray(colors, np.float32),
        np.repeat(np.asarray(masks, np.float32)[..., None], 3, -1),
        np.stack([depth_to_grey(d) for d in depths]),
    ]
    sheet = np.full((len(rows) * (H + pad) + pad, V * (W + pad) + pad, 3), 0.5, np.float32)
    for r, imgs in enumerate(rows):
        for v in range(V):
            y, x = pad + r * (H + pad), pad + v * (W + pad)
            sheet[y : y + H, x : x + W] = imgs[v]
    return sheet

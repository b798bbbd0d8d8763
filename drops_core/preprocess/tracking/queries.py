"""Query sampling: foreground pixels spread uniformly over a mask by farthest-point sampling."""

from __future__ import annotations

import cv2
import numpy as np


def sample_queries(mask: np.ndarray, k: int, seed: int, erode: int = 1) -> np.ndarray:
    """K foreground pixels of ``mask`` ([H, W] bool/float > 0.5) spread uniformly by farthest-point sampling (the
    first one drawn with ``seed``).

    Pixels ``erode`` px from the silhouette are avoided when enough interior pixels remain (flow is least reliable
    on the boundary). Returns [min(K, #fg), 2] float32 (x, y) at integer pixel centres."""
    m = np.asarray(mask) > 0.5
    if erode > 0:
        inner = cv2.erode(m.astype(np.uint8), np.ones((2 * erode + 1,) * 2, np.uint8)) > 0
        if inner.sum() >= max(k, 0.5 * m.sum()):
            m = inner
    ys, xs = np.nonzero(m)
    pts = np.stack([xs, ys], axis=1).astype(np.float32)  # [N, 2]
    if len(pts) == 0:
        return np.zeros((0, 2), np.float32)
    if len(pts) <= k:
        return pts
    rng = np.random.default_rng(seed)
    chosen = np.empty(k, dtype=np.int64)
    chosen[0] = rng.integers(len(pts))
    d = np.linalg.norm(pts - pts[chosen[0]], axis=1)
    for i in range(1, k):
        chosen[i] = int(np.argmax(d))
        d = np.minimum(d, np.linalg.norm(pts - pts[chosen[i]], axis=1))
    return pts[np.sort(chosen)]

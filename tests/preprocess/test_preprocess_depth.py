"""SGBM stereo depth on a synthetic fronto-parallel textured plane of known depth."""

import cv2
import numpy as np

from drops_core.cameras import Camera
from drops_core.preprocess.depth import stereo_depth


def test_stereo_plane_depth():
    h = w = 96
    f, z, base = 80.0, 2.0, 0.1
    rng = np.random.default_rng(0)
    tex = cv2.resize(
        (rng.random((h // 3, (w + 40) // 3, 3)) * 255).astype(np.uint8), (w + 40, h), interpolation=cv2.INTER_CUBIC
    )
    disp = f * base / z  # 4 px
    left = tex[:, 20 : 20 + w].copy()
    M = np.float32([[1, 0, -20 - disp], [0, 1, 0]])
    right = cv2.warpAffine(tex, M, (w, h), flags=cv2.INTER_LINEAR)  # right(x) = tex(x + 20 + disp)
    wl = np.eye(4)
    wr = np.eye(4)
    wr[0, 3] = -base  # right camera at x = +base
    cl = Camera(f, f, w / 2, h / 2, wl, w, h)
    cr = Camera(f, f, w / 2, h / 2, wr, w, h)
    d = stereo_depth(left, right, cl, cr, max_disparity=16)
    inner = d[16:-16, 24:-16]
    valid = inner > 0
    assert valid.mean() > 0.8
    assert abs(np.median(inner[valid]) - z) < 0.05

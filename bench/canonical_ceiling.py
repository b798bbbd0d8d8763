"""How sharp a splat model must be to reach a held-out masked PSNR (issue 4's 26 dB target).

A dense set of Gaussian splats renders an image blurred by (at least) a Gaussian: the rasteriser's screen-space
filter (eps2d = 0.3 px², std 0.55 px) plus the splats' own projected std. This prints the masked PSNR of the
held-out pre-scan GT images (every ``--every``-th view of the (frame, view)-sorted pre-scan list, as the
prescan_3dgs stage holds out) against themselves blurred by a Gaussian of std σ pixels: what a model that renders
the GT blurred that much scores, before any geometry or colour error. Free per-splat colours can pre-sharpen a
little (on the demo the grid colours least-squares fitted on the held-out views themselves reach 22.5 dB at
σ ≈ 0.86 px, 1.3 dB above the plain blur), not by the 5 dB the target asks.

    .venv/bin/python bench/canonical_ceiling.py [--scene scenes/demo] [--every 10] [--sigma 0.45 0.55 0.67 0.86]
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np

from drops_core.canonical.metrics import PSNR_ARITHMETIC
from drops_core.metrics.image import masked_psnr
from drops_core.render.projection import EPS2D
from drops_core.scene.format import load_scene


def blur_ceiling(scene, sigmas, every: int = 10) -> dict[float, float]:
    """σ (px) → mean masked PSNR (dB) of the held-out pre-scan views blurred by σ against themselves."""
    views = sorted(scene.split("prescan"), key=lambda v: (v.frame, v.view))[::every]
    out = {}
    for s in sigmas:
        ps = []
        for v in views:
            img, mask = v.load_image_float(), v.load_mask()
            if mask is None:
                raise SystemExit(f"{scene.root}: pre-scan view {v.frame}/{v.view} has no mask")
            k = 2 * int(np.ceil(4 * s)) + 1
            blurred = cv2.GaussianBlur(img, (k, k), s, borderType=cv2.BORDER_REPLICATE)
            ps.append(masked_psnr(blurred, img, mask, **PSNR_ARITHMETIC))
        out[s] = float(np.mean(ps))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="scenes/demo")
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--sigma", type=float, nargs="+", default=[0.45, float(np.sqrt(EPS2D)), 0.67, 0.86])
    a = ap.parse_args(argv)
    scene = load_scene(a.scene)
    print(
        f"{a.scene}: held-out masked PSNR of the GT blurred by sigma (the rasteriser's filter alone: "
        f"sigma = sqrt({EPS2D}) = {np.sqrt(EPS2D):.2f} px)"
    )
    for s, p in blur_ceiling(scene, a.sigma, a.every).items():
        print(f"  sigma {s:.2f} px  {p:6.2f} dB")


if __name__ == "__main__":
    main()

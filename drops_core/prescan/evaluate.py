"""Evaluation of a pre-scan fit: (masked) PSNR on views and a preview sheet.

Masked PSNR: the MSE over the RGB values of the pixels inside the ground-truth mask (mask > 0.5) only, images in
[0, 1]; PSNR = −10 log10(MSE).
"""

from __future__ import annotations

import numpy as np

from drops_core.gaussians import GaussianSet
from drops_core.metrics import image as image_metrics
from drops_core.prescan.trainer import render_views
from drops_core.prescan.views import PrescanView


def psnr(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> float:
    """PSNR (dB) of [H, W, 3] images in [0, 1], optionally over the pixels where ``mask`` [H, W] is true:
    :func:`drops_core.metrics.image.psnr` with this stage's arithmetic (numpy, MSE floor 1e-12, −10 log10 MSE)."""
    return image_metrics.psnr(
        pred, gt, mask, arithmetic="numpy", mse_floor=image_metrics.PSNR_MSE_FLOOR, negated_log=True
    )


def evaluate(g: GaussianSet, views: list[PrescanView], background, backend: str, device) -> dict:
    """Per-view and mean PSNR / masked PSNR / fg IoU (rendered fg > 0.5 vs mask > 0.5), plus the renders."""
    if not views:
        return {
            "psnr": float("nan"),
            "masked_psnr": float("nan"),
            "fg_iou": float("nan"),
            "per_view": [],
            "renders": None,
        }
    rgb, fg, alpha, _ = render_views(g, [v.camera for v in views], background, backend, device)
    rows = []
    for i, v in enumerate(views):
        m = v.mask > 0.5
        pf = fg[i].numpy() > 0.5
        union = (m | pf).sum()
        rows.append(
            {
                "key": list(v.key),
                "psnr": psnr(rgb[i].numpy(), v.image),
                "masked_psnr": psnr(rgb[i].numpy(), v.image, m),
                "fg_iou": float((m & pf).sum() / union) if union else float("nan"),
            }
        )
    mean = lambda k: float(np.nanmean([r[k] for r in rows]))  # noqa: E731
    return {
        "psnr": mean("psnr"),
        "masked_psnr": mean("masked_psnr"),
        "fg_iou": mean("fg_iou"),
        "per_view": rows,
        "renders": (rgb, fg, alpha),
    }


def preview_sheet(views: list[PrescanView], renders, max_rows: int = 6) -> np.ndarray:
    """[rows·H, 3·W, 3] uint8: one row per view: ground truth | render | rendered fg (grey)."""
    rgb, fg, _ = renders
    rows = []
    for i, v in enumerate(views[:max_rows]):
        f = fg[i].numpy()[..., None].repeat(3, -1)
        rows.append(np.concatenate([v.image, rgb[i].numpy(), f], 1))
    sheet = np.concatenate(rows, 0) if rows else np.zeros((1, 3, 3))
    return (np.clip(sheet, 0, 1) * 255 + 0.5).astype(np.uint8)


__all__ = ["psnr", "evaluate", "preview_sheet"]

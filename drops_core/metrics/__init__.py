"""Evaluation metrics: image quality (PSNR, SSIM, masked variants), learned (LPIPS, CLIP adapters), 3D tracking."""

from drops_core.metrics.image import masked_psnr, masked_ssim, psnr, ssim, ssim_map
from drops_core.metrics.tracking import TrackingResult, match_tracks, tracking_metrics

__all__ = [
    "psnr",
    "masked_psnr",
    "ssim",
    "ssim_map",
    "masked_ssim",
    "match_tracks",
    "tracking_metrics",
    "TrackingResult",
]

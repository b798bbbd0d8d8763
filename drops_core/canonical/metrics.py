"""Figures of merit for the canonical model: geometry vs GT surface samples, de-dup overlap, overhang (its masked
PSNR is :func:`drops_core.metrics.image.masked_psnr` with the arithmetic of :data:`PSNR_ARITHMETIC`).

Lengths are metres; the geometry figures are also given relative to the foreground box diagonal.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from drops_core.metrics.image import PSNR_MSE_FLOOR

# The canonical stage's PSNR arithmetic (numpy summation, MSE floor 1e-12): its figures keep their bits.
PSNR_ARITHMETIC = {"arithmetic": "numpy", "mse_floor": PSNR_MSE_FLOOR}


def overhang(alpha: np.ndarray, mask: np.ndarray, threshold: float = 0.5) -> float:
    """Pixels outside ``mask`` [H, W] where the render's ``alpha`` [H, W] exceeds ``threshold``, as a fraction of the
    mask's area: how far the model spills past the object's silhouette (0 = not at all)."""
    m = np.asarray(mask, bool)
    return float(((np.asarray(alpha) > threshold) & ~m).sum() / max(int(m.sum()), 1))


def geometry_stats(points: np.ndarray, gt_surface: np.ndarray, diagonal: float, coverage_radius: float = 0.02) -> dict:
    """points [N, 3] (Gaussian centres) vs gt_surface [M, 3] samples: median / p90 centre→surface distance and the
    fraction of surface samples with a centre within ``coverage_radius``·diagonal."""
    d_ps, _ = cKDTree(gt_surface).query(points, k=1, workers=1)
    d_sp, _ = cKDTree(points).query(gt_surface, k=1, workers=1)
    return {
        "num_points": int(len(points)),
        "num_surface_samples": int(len(gt_surface)),
        "median_dist": float(np.median(d_ps)),
        "median_dist_rel": float(np.median(d_ps) / diagonal),
        "p90_dist_rel": float(np.quantile(d_ps, 0.9) / diagonal),
        "coverage": float(np.mean(d_sp <= coverage_radius * diagonal)),
        "coverage_radius_rel": coverage_radius,
    }


def dedup_overlap(positions: np.ndarray, view: np.ndarray, footprint: np.ndarray) -> float:
    """Fraction of Gaussians (positions [N, 3], view id [N], pixel footprint depth/f [N] metres) that have a
    Gaussian from another view within their own footprint."""
    hit = np.zeros(len(positions), bool)
    for v in np.unique(view):
        own, other = view == v, view != v
        if not other.any():
            continue
        d, _ = cKDTree(positions[other]).query(positions[own], k=1, workers=1)
        hit[own] = d < footprint[own]
    return float(hit.mean()) if len(hit) else 0.0

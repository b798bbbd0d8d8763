"""Signs of a motion fit gone wrong, for fit.json: the frame-0 pose should stay on the canonical model it was built
from, and the total loss should end below where it started."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from drops_core.dynamic import DynamicModel


def grid_spacing(points: np.ndarray) -> float:
    """Median distance from each of ``points`` [N, 3] to its nearest other point (0 for fewer than two)."""
    if len(points) < 2:
        return 0.0
    return float(np.median(cKDTree(points).query(points, k=2, workers=1)[0][:, 1]))


def weighted_total(cols: dict, weights: dict[str, float]) -> np.ndarray:
    """[steps] the total loss of every logged step at ``weights`` (a term logged only on some steps, as the anchor,
    counts 0 elsewhere)."""
    total = np.zeros(len(cols.get("iteration", ())))
    for term, weight in weights.items():
        if term in cols:
            total += weight * np.nan_to_num(np.asarray(cols[term], np.float64))
    return total


def fit_health(dyn: DynamicModel, cols: dict, weights: dict[str, float]) -> dict:
    """The frame-0 pose's median displacement from the canonical model against the median grid footprint (the
    median distance from a canonical Gaussian to its nearest neighbour, which a refined splat scale does not
    change), and the total loss over the first and last 10 % of the steps, taken at the configured ``weights`` (not
    the annealed ones, so a schedule that lowers a weight does not make it fall). ``diverged``: the shift is over
    one footprint or the loss did not fall."""
    shift = float((dyn.means[0] - dyn.canonical.means).norm(dim=-1).median()) if len(dyn.canonical) else 0.0
    footprint = grid_spacing(dyn.canonical.means.detach().cpu().numpy())
    total = weighted_total(cols, weights)
    n = max(1, len(total) // 10)
    first, last = (float(np.nanmean(total[:n])), float(np.nanmean(total[-n:]))) if len(total) else (0.0, 0.0)
    return {
        "frame0_shift_median": shift,
        "grid_footprint_median": footprint,
        "loss_first": first,
        "loss_last": last,
        "diverged": bool(shift > footprint or last > first),
    }

"""Loss-curve plots (PNG) from a loss log: ``{"iteration": [...], term: [...], ...}``."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_loss_curves(log: dict, path, title: str = "", smooth: int = 25) -> Path:
    """One log-scale panel per loss term (raw values faint, moving average solid)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = np.asarray(log["iteration"])
    terms = [k for k in log if k not in ("iteration", "frame")]
    n = max(1, len(terms))
    cols = min(4, n)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), squeeze=False)
    for ax, k in zip(axes.flat, terms):
        v = np.asarray(log[k], dtype=np.float64)
        ok = np.isfinite(v)
        ax.plot(it[ok], v[ok], alpha=0.25, lw=0.8)
        if ok.sum() > smooth:
            kern = np.ones(smooth) / smooth
            ax.plot(it[ok][smooth - 1 :], np.convolve(v[ok], kern, mode="valid"), lw=1.5)
        ax.set_title(k, fontsize=9)
        if ok.any() and np.all(v[ok] > 0):
            ax.set_yscale("log")
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(terms) :]:
        ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path

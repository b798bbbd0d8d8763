"""The per-frame quality figure (``per_frame.png``, embedded in report.html): test-view PSNR per frame and the 3D
tracking EPE per frame, from the evaluate stage's tables as column dicts (``read_table(...).to_pydict()``).

* Top panel: masked PSNR (dB) per frame, the mean over that frame's test views (solid) and each view (faint). When
  no view has a masked PSNR (no GT masks) the full-image PSNR is plotted instead and the axis label says so.
* Bottom panel (only with tracking data or an EPE reference): ``epe_all`` per frame in cm (``epe_vis`` dashed).
* ``references``: ``{label: {"psnr": ..., "epe": ...}}``, each value a scalar (a horizontal line) or a per-frame
  array (value ``i`` at frame ``i``, or at ``psnr_frame[i]`` / ``epe_frame[i]`` when the dict has those arrays);
  EPE in metres like the tables. For ceilings such as "static" or "motion oracle"; a missing key (or None) draws
  nothing in that panel.

This lives apart from :mod:`drops_core.viz.curves` on purpose: the ``dmp_fit`` stage imports ``curves``, so an edit
there changes dmp_fit's code digest and invalidates every cached motion fit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

CM = 100.0  # EPE: metres in the tables, centimetres on the plot


def _column(cols: dict | None, name: str) -> np.ndarray | None:
    """A float column (None → NaN), or None when absent."""
    if not cols or name not in cols:
        return None
    return np.asarray([np.nan if v is None else v for v in cols[name]], dtype=np.float64)


def frame_means(frames: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sorted unique frames and the mean of the finite values at each (NaN where none is finite)."""
    uniq = np.unique(frames)
    means = [values[(frames == f) & np.isfinite(values)] for f in uniq]
    return uniq, np.asarray([m.mean() if len(m) else np.nan for m in means])


def _psnr_key(per_view: dict | None) -> str | None:
    for key in ("psnr", "psnr_full"):
        v = _column(per_view, key)
        if v is not None and np.isfinite(v).any():
            return key
    return None


def _plot_psnr(ax, per_view: dict | None):
    key = _psnr_key(per_view)
    if key is None:
        ax.text(
            0.5,
            0.5,
            "no PSNR to plot (no test views or no finite value)",
            ha="center",
            va="center",
            transform=ax.transAxes,
            fontsize=8,
        )
        ax.set_ylabel("PSNR (dB)", fontsize=8)
        return
    frames, values = _column(per_view, "frame"), _column(per_view, key)
    views = np.asarray(per_view.get("view", np.zeros(len(frames))))
    splits = np.asarray(per_view.get("split", [""] * len(frames)))
    for i, (s, v) in enumerate(sorted(set(zip(splits.tolist(), views.tolist())))):
        sel = (splits == s) & (views == v)
        ax.plot(
            frames[sel],
            values[sel],
            color="C0",
            alpha=0.25,
            lw=0.8,
            marker=".",
            ms=3,
            label="per view" if i == 0 else None,
        )
    f, m = frame_means(frames, values)
    ax.plot(f, m, color="C0", lw=1.6, marker="o", ms=3, label="mean over views")
    ax.set_ylabel("masked PSNR (dB)" if key == "psnr" else "PSNR, full image (dB; no masks)", fontsize=8)


def _epe_series(tracking: dict | None) -> list[tuple[str, np.ndarray, np.ndarray, str]]:
    """[(label, frames, epe in cm, line style)] for the tracking columns with a finite value."""
    frames = _column(tracking, "frame")
    out = []
    for key, label, ls in (("epe_all", "EPE, all frames", "-"), ("epe_vis", "EPE, visible", "--")):
        v = _column(tracking, key)
        if frames is not None and v is not None and np.isfinite(v).any():
            out.append((label, frames, v * CM, ls))
    return out


def _plot_epe(ax, series):
    for label, frames, v, ls in series:
        ax.plot(frames, v, color="C1", ls=ls, lw=1.4, marker="o", ms=3, label=label)
    ax.set_ylabel("EPE (cm)", fontsize=8)


def _draw_reference(ax, label: str, ref: dict, key: str, color, scale: float = 1.0):
    if ref.get(key) is None:
        return
    a = np.asarray(ref[key], dtype=np.float64) * scale
    if a.ndim == 0:
        ax.axhline(float(a), color=color, ls=":", lw=1.3, label=label)
    else:
        x = np.asarray(ref.get(f"{key}_frame", np.arange(len(a))))
        ax.plot(x, a, color=color, ls=":", lw=1.3, marker="x", ms=3, label=label)


def _has_epe_reference(references: dict) -> bool:
    return any(r.get("epe") is not None for r in references.values())


def plot_per_frame(
    per_view: dict | None, tracking: dict | None, path, title: str = "", references: dict[str, dict] | None = None
) -> Path:
    """Write the per-frame figure (see the module docstring) as a PNG at ``path``; returns ``path``.

    per_view: ``per_view.parquet`` columns (frame, view, split, psnr, psnr_full, ...; None/NaN allowed);
    tracking: ``per_frame_tracking.parquet`` columns (frame, epe_all[, epe_vis], ...), None or empty without GT
    tracks; references: optional extra series (module docstring)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    references = references or {}
    epe = _epe_series(tracking)
    rows = 2 if epe or _has_epe_reference(references) else 1
    fig, axes = plt.subplots(rows, 1, figsize=(7, 2.4 * rows + 0.4), sharex=True, squeeze=False)
    axes = axes[:, 0]
    _plot_psnr(axes[0], per_view)
    if rows == 2:
        _plot_epe(axes[1], epe)
    for i, (label, ref) in enumerate(references.items()):
        _draw_reference(axes[0], label, ref, "psnr", f"C{i + 2}")
        if rows == 2:
            _draw_reference(axes[1], label, ref, "epe", f"C{i + 2}", CM)
    return _finish(plt, fig, axes, title, Path(path))


def _finish(plt, fig, axes, title: str, path: Path) -> Path:
    from matplotlib.ticker import MaxNLocator

    for ax in axes:
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, ncol=3)
    axes[-1].set_xlabel("frame", fontsize=8)
    axes[-1].xaxis.set_major_locator(MaxNLocator(integer=True))
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path

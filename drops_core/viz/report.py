"""``report.html``: one self-contained page (opens from disk, no server). Images are embedded as base64 PNG data
URIs; videos are ``<video>`` tags referencing MP4 files beside the page (only files that exist are referenced)."""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import numpy as np

METRIC_ROWS = [
    ("psnr", "PSNR (masked) ↑", "dB"),
    ("ssim", "SSIM (masked) ↑", ""),
    ("lpips", "LPIPS (masked) ↓", ""),
    ("clip", "CLIP score ↑", ""),
    ("psnr_full", "PSNR (full image) ↑", "dB"),
    ("ssim_full", "SSIM (full image) ↑", ""),
    ("epe", "EPE, all frames ↓", "m"),
    ("delta_0.05", "δ0.05, all frames ↑", ""),
    ("delta_0.1", "δ0.1, all frames ↑", ""),
    ("epe_vis", "EPE, visible frames ↓", "m"),
    ("delta_0.05_vis", "δ0.05, visible frames ↑", ""),
    ("delta_0.1_vis", "δ0.1, visible frames ↑", ""),
    ("num_views", "test views", ""),
    ("num_tracks", "GT tracks", ""),
]


def png_data_uri(image) -> str:
    """[H, W, 3|4] uint8 / float in [0, 1] → ``data:image/png;base64,...``."""
    import cv2

    a = np.asarray(image)
    if a.dtype != np.uint8:
        a = (np.clip(a, 0, 1) * 255 + 0.5).astype(np.uint8)
    bgr = a[..., [2, 1, 0]] if a.shape[-1] == 3 else a[..., [2, 1, 0, 3]]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(bgr))
    return "data:image/png;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def file_data_uri(path) -> str:
    return "data:image/png;base64," + base64.b64encode(Path(path).read_bytes()).decode("ascii")


def loss_curve_png(losses: dict) -> str:
    """{"iteration": [...], term: [...], ...} → data URI of a log-scale line plot (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5), dpi=100)
    it = np.asarray(losses["iteration"])
    for k, v in losses.items():
        if k != "iteration":
            v = np.asarray(v, dtype=np.float64)
            ax.plot(it, np.where(v > 0, v, np.nan), label=k, lw=1)
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.legend(fontsize=7, ncol=3)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _fmt(v, unit=""):
    if isinstance(v, float):
        s = f"{v:.4f}" if abs(v) < 10 else f"{v:.3f}"
    elif v is None:
        s = "n/a"
    else:
        s = str(v)
    return html.escape(s + (f" {unit}" if unit and isinstance(v, float) else ""))


_CSS = """body{font-family:system-ui,sans-serif;margin:2em;max-width:1100px;color:#222}
table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:4px 10px;text-align:left}
th{background:#f3f3f3}.grid{display:flex;flex-wrap:wrap;gap:12px}.grid figure{margin:0}
img{image-rendering:pixelated;max-width:100%}figcaption{font-size:12px;color:#555}video{max-width:100%}"""


def _per_frame_section(per_frame) -> str:
    src = per_frame if str(per_frame).startswith("data:") else file_data_uri(per_frame)
    return (
        f"<h2>Per-frame quality</h2><img src='{src}' alt='per-frame quality'>"
        "<p><small>masked PSNR of the test views per frame (mean solid, each view faint) and 3D tracking EPE per "
        "frame (cm), when the scene has GT tracks; the static and motion-oracle references where evaluated"
        "</small></p>"
    )


def _ceilings_table(metrics: dict) -> str:
    """The fit beside the evaluate stage's reference models (metrics["ceilings"]); empty without them."""
    refs = metrics.get("ceilings") or {}
    if not refs:
        return ""
    cols = [("psnr", "masked PSNR (dB)"), ("ssim", "masked SSIM"), ("epe", "EPE (m)"), ("delta_0.05", "δ0.05")]
    rows = [("this fit", metrics)] + [
        (name.replace("_", " "), refs[name]) for name in ("motion_oracle", "static") if name in refs
    ]
    head = "".join(f"<th>{html.escape(label)}</th>" for _, label in cols)
    body = "".join(
        f"<tr><td>{html.escape(name)}</td>" + "".join(f"<td>{_fmt(m.get(k))}</td>" for k, _ in cols) + "</tr>"
        for name, m in rows
    )
    return (
        "<h3>Against the references</h3><p><small>motion oracle: this canonical model moved by the ground-truth "
        "motion (each Gaussian follows its nearest GT tracks), the best any motion fit can reach with it; "
        "static: no motion</small></p>"
        f"<table><tr><th></th>{head}</tr>{body}</table>"
    )


def _viewer_section(viewer: str | None, folder: Path) -> str:
    """The 4D viewer: a link to the offline recording (when written) and the live viewer's command."""
    cmd = "<code>drops view FOLDER</code> (FOLDER: this report's folder, or the scene's name)"
    if viewer and (folder / viewer).is_file():
        return (
            f"<h2>4D viewer</h2><p><a href='{html.escape(viewer)}'>Open the 4D recording</a> (self-contained, "
            f"opens from disk: turn the object, play / pause, scrub time). Live viewer with time slider, "
            f"track and camera controls: {cmd}.</p>"
        )
    return f"<h2>4D viewer</h2><p>Live viewer with time slider, track and camera controls: {cmd}.</p>"


def _metrics_section(metrics: dict | None) -> list[str]:
    """The metrics table (METRIC_ROWS that ``metrics`` has), the references table and the definitions."""
    out = ["<h2>Metrics</h2>"]
    if metrics is None:
        out.append("<p>Not evaluated (run <code>drops run SEQ</code> to compute metrics).</p>")
        return out
    out.append("<table><tr><th>metric</th><th>value</th></tr>")
    for k, label, unit in METRIC_ROWS:
        if k in metrics:
            out.append(f"<tr><td>{html.escape(label)}</td><td>{_fmt(metrics[k], unit)}</td></tr>")
    out.append("</table>")
    out.append(_ceilings_table(metrics))
    defs = metrics.get("definitions")
    if defs:
        out.append(
            "<details><summary>definitions</summary><ul>"
            + "".join(f"<li><b>{html.escape(k)}</b>: {html.escape(str(v))}</li>" for k, v in defs.items())
            + "</ul></details>"
        )
    return out


def _run_section(extra: dict) -> str:
    """The "Run" table: one row per ``extra`` item (non-string values as JSON)."""
    return (
        "<h2>Run</h2><table>"
        + "".join(
            f"<tr><td>{html.escape(str(k))}</td><td>{html.escape(json.dumps(v) if not isinstance(v, str) else v)}"
            f"</td></tr>"
            for k, v in extra.items()
        )
        + "</table>"
    )


def _previews_section(previews) -> list[str]:
    """One figure per (caption, render, gt): render and ground truth side by side."""
    out = ["<h2>Test views: render | ground truth</h2><div class='grid'>"]
    for cap, render, gt in previews:
        pair = np.concatenate([np.asarray(render, np.float32), np.asarray(gt, np.float32)], axis=1)
        out.append(
            f"<figure><img src='{png_data_uri(pair)}' alt='{html.escape(cap)}' "
            f"style='width:{2 * max(256, pair.shape[0])}px'>"
            f"<figcaption>{html.escape(cap)}</figcaption></figure>"
        )
    out.append("</div>")
    return out


def _mesh_section(still, files: list[str]) -> str:
    """The animated mesh: its still (Gaussians above, mesh below, frames 0, T/2, T−1) and links to its files."""
    links = ", ".join(f"<a href='{html.escape(f)}'>{html.escape(f)}</a>" for f in files)
    return (
        "<h2>Animated mesh</h2>"
        f"<img src='{png_data_uri(still)}' alt='animated mesh' style='width:{min(1024, still.shape[1])}px'>"
        "<p><small>top: the Gaussians; bottom: the exported mesh moved by the fitted motion; frames 0, T/2, T−1"
        + (f". Files (open in Blender, Houdini, Omniverse…): {links}" if links else "")
        + "</small></p>"
    )


def _videos_section(vids: list[tuple[str, str]]) -> list[str]:
    """One looping ``<video>`` per (caption, file name beside the report)."""
    out = ["<h2>Videos</h2><div class='grid'>"]
    for cap, f in vids:
        out.append(
            f"<figure><video src='{html.escape(f)}' controls loop muted autoplay width='384'></video>"
            f"<figcaption>{html.escape(cap)} (<a href='{html.escape(f)}'>{html.escape(f)}</a>)"
            f"</figcaption></figure>"
        )
    out.append("</div>")
    return out


def write_report(
    path,
    title: str,
    metrics: dict | None,
    previews=(),
    loss_curve: str | None = None,
    tracks_png=None,
    videos: dict | None = None,
    extra: dict | None = None,
    per_frame=None,
    viewer: str | None = None,
    mesh_still=None,
    mesh_files=(),
) -> Path:
    """Write the report.

    metrics: metrics.json content or None ("not evaluated"); previews: [(caption, render, gt)] images;
    loss_curve: a data URI or None; tracks_png: an image array or a PNG path; videos: {caption: file name beside
    the report} (missing files are skipped); extra: {key: value} shown under "Run"; per_frame: the per-frame quality
    figure (a PNG path or a data URI; :func:`drops_core.viz.per_frame.plot_per_frame`) or None; viewer: the 4D
    recording's file name beside the report (``viewer.html``) or None; mesh_still: the animated mesh's figure
    (Gaussians over mesh at three frames, :func:`drops_core.mesh.stills.mesh_stills`) or None; mesh_files: the
    animated mesh's file names beside the report (linked where they exist)."""
    path = Path(path)
    out = [
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>"
    ]
    out += _metrics_section(metrics)
    if extra:
        out.append(_run_section(extra))
    out.append(_viewer_section(viewer, path.parent))
    if per_frame is not None:
        out.append(_per_frame_section(per_frame))
    if loss_curve:
        out.append(f"<h2>Loss curves</h2><img src='{loss_curve}' alt='loss curves'>")
    if previews:
        out += _previews_section(previews)
    if tracks_png is not None:
        src = file_data_uri(tracks_png) if isinstance(tracks_png, (str, Path)) else png_data_uri(tracks_png)
        out.append(f"<h2>3D tracks</h2><img src='{src}' alt='3D tracks' style='width:512px'>")
    if mesh_still is not None:
        out.append(_mesh_section(mesh_still, [f for f in mesh_files if (path.parent / f).is_file()]))
    vids = [(c, f) for c, f in (videos or {}).items() if (path.parent / f).is_file()]
    if vids:
        out += _videos_section(vids)
    out.append("</body></html>\n")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(out), encoding="utf-8")
    return path

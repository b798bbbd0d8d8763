"""Exports of a fitted model: ``canonical.ply`` (3DGS PLY), ``trajectories.parquet``, ``tracks_tapvid3d.npz`` (the
predicted tracks in the TAP-Vid-3D layout, :func:`tapvid3d_tracks`), per-frame PLYs (``frames/frame_<t:04d>.ply``;
by default up to a size limit), the 4D viewer's inputs (``cameras.parquet``, ``scene_info.json``,
``gt_tracks.parquet``) and offline recording (``viewer.html``), ``orbit.mp4`` (360° around the object while time
advances), ``tracks.png`` / ``tracks.mp4`` (coloured 3D trajectories over a novel view), ``metrics.json``,
``report.html``, with an evaluate artifact ``per_frame.png`` (per-frame PSNR / EPE,
:mod:`drops_core.viz.per_frame`; also in the report), and ``animated.glb`` / ``animated.usdc`` (the object's mesh
moved by the fitted motion, :mod:`drops_core.mesh.animated`; a still of it at three frames in the report).

Shared by the ``export`` stage and ``drops export``. ``eval_dir`` (an evaluate artifact) provides metrics.json, the
test-view previews and the per-frame tables; ``dmp_dir`` (a dmp_fit artifact) the loss curves (``loss_curves.png``
or ``losses.parquet``).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from drops_core.dynamic import DynamicModel
from drops_core.formats.trajectories import write_trajectories
from drops_core.params.export import Params


def _previews_from_eval(eval_dir: Path):
    """[(stem, render, gt)] of the evaluate artifact's ``previews/<stem>_{render,gt}.png`` pairs, in [0, 1]."""
    from drops_core.io import read_image

    out = []
    for p in sorted((eval_dir / "previews").glob("*_render.png")):
        gt = p.with_name(p.name.replace("_render.png", "_gt.png"))
        if gt.is_file():
            out.append((p.name[: -len("_render.png")], read_image(p) / 255.0, read_image(gt) / 255.0))
    return out


def _render_previews(model, scene, num, backend):
    """[(stem, render, gt)] of ``num`` test views (evenly spread) rendered here over the scene background (black
    if none)."""
    from drops_core.novel_view import render_model

    views = [v for v in scene.split("test") if v.frame < model.num_frames]
    if not views:
        return []
    pick = np.unique(np.linspace(0, len(views) - 1, min(num, len(views))).round().astype(int))
    bg = scene.background or (0.0, 0.0, 0.0)
    return [
        (
            f"{views[i].split}_{views[i].view:03d}_{views[i].frame:04d}",
            render_model(model, views[i].camera, views[i].frame, background=bg, backend=backend).rgb,
            views[i].load_image_float(),
        )
        for i in pick
    ]


def _loss_curve(dmp_dir: Path | None):
    """The loss-curve figure as a data URI: the dmp_fit artifact's ``loss_curves.png``, else one plotted from its
    ``losses.parquet``; None without either."""
    from drops_core.viz.report import file_data_uri, loss_curve_png

    if dmp_dir is None:
        return None
    if (dmp_dir / "loss_curves.png").is_file():
        return file_data_uri(dmp_dir / "loss_curves.png")
    if (dmp_dir / "losses.parquet").is_file():
        from drops_core.io import read_table

        t = read_table(dmp_dir / "losses.parquet").to_pydict()
        if "iteration" in t and len(t) > 1:
            return loss_curve_png(t)
    return None


def _per_frame_figure(eval_dir: Path | None, out: Path, title: str, references: dict | None = None) -> Path | None:
    """``per_frame.png`` from the evaluate artifact's ``per_view.parquet`` (and ``per_frame_tracking.parquet`` if
    there); None without an evaluate artifact."""
    from drops_core.io import read_table
    from drops_core.viz.per_frame import plot_per_frame

    if eval_dir is None or not (eval_dir / "per_view.parquet").is_file():
        return None
    tr = eval_dir / "per_frame_tracking.parquet"
    tracking = read_table(tr).to_pydict() if tr.is_file() else None
    per_view = read_table(eval_dir / "per_view.parquet").to_pydict()
    if references is None:
        references = _reference_series(per_view, tracking)
    return plot_per_frame(per_view, tracking, out / "per_frame.png", title, references)


def _reference_series(per_view: dict, tracking: dict | None) -> dict:
    """Per-frame PSNR / EPE of the evaluate stage's reference models (``psnr_<name>``, ``epe_all_<name>``)."""
    from drops_core.viz.per_frame import frame_means

    refs = {}
    for name in ("motion_oracle", "static"):
        if f"psnr_{name}" not in per_view:
            continue
        values = np.asarray([np.nan if v is None else v for v in per_view[f"psnr_{name}"]], float)
        frames, means = frame_means(np.asarray(per_view["frame"]), values)
        ref = {"psnr_frame": frames, "psnr": means}
        if tracking and f"epe_all_{name}" in tracking:
            ref.update(epe_frame=np.asarray(tracking["frame"]), epe=np.asarray(tracking[f"epe_all_{name}"], float))
        refs[name.replace("_", " ")] = ref
    return refs


def track_camera(model, scene):
    """The novel view of the track visualisation: the first test camera, else an orbit camera at 45°."""
    from drops_core.viz.orbit import object_centre, orbit_cameras, reference_cameras

    test = scene.split("test")
    if test:
        return test[0].camera
    return orbit_cameras(reference_cameras(scene), object_centre(model), 8)[1]


def export_all(
    model: DynamicModel, scene, out_dir, cfg: Params, eval_dir=None, dmp_dir=None, progress=None, log=None
) -> list[Path]:
    """Write every export of the module docstring into ``out_dir``; returns the paths written."""
    from drops_core.viz.report import write_report

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    eval_dir = None if eval_dir is None else Path(eval_dir)
    dmp_dir = None if dmp_dir is None else Path(dmp_dir)
    written = _model_files(model, scene, out, cfg, log)
    videos, still = _videos(model, scene, out, cfg, progress)
    written += videos
    animated, mesh_still = _animated(model, scene, out, cfg, log)
    written += animated
    metrics, previews = _metrics_and_previews(model, scene, out, eval_dir, cfg)
    written.append(out / "metrics.json")
    if log and metrics is None:
        log.warning("export: no evaluate artifact; metrics.json says evaluated=false")
    per_frame = _per_frame_figure(eval_dir, out, f"{scene.name}: per-frame quality")
    if per_frame is not None:
        written.append(per_frame)
    info = {"scene": scene.name, "gaussians": len(model.canonical), "frames": model.num_frames}
    viewer = _recording(out, cfg, log)
    if viewer is not None:
        written.append(viewer)
    written.append(
        write_report(
            out / "report.html",
            f"drops: {scene.name}",
            metrics,
            previews,
            _loss_curve(dmp_dir),
            still,
            {"orbit (360°, time advancing)": "orbit.mp4", "3D tracks": "tracks.mp4"},
            info,
            per_frame=per_frame,
            viewer=viewer.name if viewer is not None else None,
            mesh_still=mesh_still,
            mesh_files=[p.name for p in animated],
        )
    )
    return written


def _model_files(model: DynamicModel, scene, out: Path, cfg: Params, log=None) -> list[Path]:
    """canonical.ply, trajectories.parquet, the viewer's inputs, tracks_tapvid3d.npz (``tapvid3d``) and the
    per-frame PLYs (:func:`per_frame_ply_wanted`; when left out, ``frames`` is marked so in ``out``)."""
    written = [
        model.canonical.save_ply(out / "canonical.ply"),
        write_trajectories(out / "trajectories.parquet", model.means, model.quats),
    ]
    written += write_viewer_inputs(model, scene, out)
    if cfg.tapvid3d:
        from drops_core.datasets.tapvid3d import write_tapvid3d

        tracks = tapvid3d_tracks(model, scene, fg_threshold=cfg.track_fg_threshold, backend=cfg.backend)
        written.append(write_tapvid3d(out / "tracks_tapvid3d.npz", **tracks))
    if per_frame_ply_wanted(cfg.per_frame_ply, cfg.per_frame_ply_max_mb, model, log):
        for t in range(model.num_frames):
            written.append(model.gaussians_at(t).save_ply(out / "frames" / f"frame_{t:04d}.ply"))
    elif Path(out).is_dir():  # publishing ``out`` removes an earlier export's frames/*.ply
        from drops_core.io.publish import mark_withdrawn

        mark_withdrawn(
            out, "frames", f"export.per_frame_ply={cfg.per_frame_ply} (per_frame_ply_max_mb {cfg.per_frame_ply_max_mb})"
        )
    return written


def _videos(model: DynamicModel, scene, out: Path, cfg: Params, progress=None):
    """(orbit.mp4, tracks.png, tracks.mp4 written, the tracks still image) over the scene background (white if
    none), at ``fps`` (the scene's if none)."""
    from drops_core.io import write_png
    from drops_core.viz.orbit import render_orbit
    from drops_core.viz.tracks_viz import track_visualisation
    from drops_core.viz.video import write_mp4

    fps = float(cfg.fps or scene.fps)
    bg = scene.background or (1.0, 1.0, 1.0)
    written = [
        write_mp4(out / "orbit.mp4", render_orbit(model, scene, cfg.orbit_frames, bg, cfg.backend, progress), fps=fps)
    ]
    still, frames = track_visualisation(
        model, track_camera(model, scene), cfg.num_tracks, bg, cfg.backend, cfg.track_tail, cfg.track_upscale, progress
    )
    written.append(write_png(out / "tracks.png", still))
    written.append(write_mp4(out / "tracks.mp4", frames, fps=fps))
    return written, still


def _animated(model: DynamicModel, scene, out: Path, cfg: Params, log=None):
    """(animated.glb / animated.usdc written, the report's mesh still or None): :mod:`drops_core.mesh.animated`,
    the still from the track camera over the scene background (white if none)."""
    from drops_core.mesh.animated import export_animated
    from drops_core.mesh.stills import mesh_stills

    written, anim = export_animated(model, scene, out, cfg, log)
    if anim is None:
        return written, None
    bg = scene.background or (1.0, 1.0, 1.0)
    return written, mesh_stills(model, anim, track_camera(model, scene), bg, cfg.backend)


def _metrics_and_previews(model: DynamicModel, scene, out: Path, eval_dir: Path | None, cfg: Params):
    """metrics.json (the evaluate artifact's, else ``{"scene", "evaluated": false}``) and the report's previews
    (the evaluate artifact's, else ``num_previews`` test views rendered here): (metrics or None, previews)."""
    if eval_dir is not None and (eval_dir / "metrics.json").is_file():
        shutil.copy2(eval_dir / "metrics.json", out / "metrics.json")
        return json.loads((out / "metrics.json").read_text()), _previews_from_eval(eval_dir)
    (out / "metrics.json").write_text(json.dumps({"scene": scene.name, "evaluated": False}, indent=2) + "\n")
    return None, _render_previews(model, scene, cfg.num_previews, cfg.backend)


# -- the 4D viewer's inputs and recording ----------------------------------------------------------------------------
PLY_BYTES_PER_GAUSSIAN = 17 * 4  # the 3DGS PLY layout of GaussianSet.save_ply


def per_frame_ply_wanted(mode, max_mb: float, model, log=None) -> bool:
    """The ``per_frame_ply`` param ``mode``: true / false, or "auto": on while the PLY sequence of ``model`` stays
    within ``max_mb`` (``per_frame_ply_max_mb``) MB."""
    if mode != "auto":
        return bool(mode)
    mb = model.num_frames * len(model.canonical) * PLY_BYTES_PER_GAUSSIAN / 1e6
    if mb > float(max_mb) and log:
        log.info(
            "export: no frames/*.ply (%.0f MB > per_frame_ply_max_mb %s; --set export.per_frame_ply=true)", mb, max_mb
        )
    return mb <= float(max_mb)


def write_viewer_inputs(model, scene, out: Path) -> list[Path]:
    """What ``drops view`` needs beside canonical.ply and trajectories.parquet: ``cameras.parquet`` (the scene's
    camera rows without image paths; ``drops render --cameras`` reads it too), ``scene_info.json`` (fps, frames,
    background) and, where the scene has them, ``gt_tracks.parquet``."""
    from drops_core.io import write_table
    from drops_core.viewer.data import CAMERAS_FILE, GT_TRACKS_FILE, INFO_FILE

    cols = {k: [] for k in ("split", "frame", "view", "width", "height", "fx", "fy", "cx", "cy", "w2c")}
    for v in scene.views:
        c = v.camera
        for k, val in zip(
            cols,
            (
                v.split,
                v.frame,
                v.view,
                c.width,
                c.height,
                c.fx,
                c.fy,
                c.cx,
                c.cy,
                np.asarray(c.w2c, np.float64).reshape(16).tolist(),
            ),
        ):
            cols[k].append(val)
    written = [write_table(out / CAMERAS_FILE, cols)]
    info = {
        "scene": scene.name,
        "fps": float(scene.fps),
        "num_frames": model.num_frames,
        "background": None if scene.background is None else list(scene.background),
        "gaussians": len(model.canonical),
    }
    (out / INFO_FILE).write_text(json.dumps(info, indent=2) + "\n")
    written.append(out / INFO_FILE)
    if scene.gt_tracks_path is not None:
        shutil.copy2(scene.gt_tracks_path, out / GT_TRACKS_FILE)
        written.append(out / GT_TRACKS_FILE)
    return written


def _recording(out: Path, cfg: Params, log=None) -> Path | None:
    """``viewer.html``, the offline 4D recording, from the files just written (so it shows what ``drops view``
    shows); None when ``recording`` is off or no loopback port could be opened (a warning; the export goes on)."""
    if not cfg.recording:
        return None
    from drops_core.viewer.data import load_results
    from drops_core.viewer.recording import write_recording

    data = load_results(out)
    try:
        path, kept = write_recording(data, out / "viewer.html", max_mb=cfg.recording_max_mb)
    except OSError as e:  # viser's serialiser runs a server on an ephemeral loopback port
        if log:
            log.warning("export: no viewer.html (viser could not listen on 127.0.0.1: %s)", e)
        return None
    if log and kept < data.num_gaussians:
        log.info(
            "export: viewer.html shows %d of %d Gaussians (recording_max_mb %s)",
            kept,
            data.num_gaussians,
            cfg.recording_max_mb,
        )
    return path


def tapvid3d_tracks(model: DynamicModel, scene, fg_threshold: float, backend: str) -> dict:
    """The predicted tracks in TAP-Vid-3D form (:func:`drops_core.datasets.tapvid3d.write_tapvid3d` arguments).

    Tracks: with GT tracks in the scene, the Gaussian matched to each GT track as the evaluation matches it
    (:func:`drops_core.metrics.tracking.match_tracks`, same order as the GT track ids), queried at that track's first
    GT frame; without, every foreground Gaussian, queried at frame 0. ``tracks_XYZ`` are in the video camera's
    OpenCV frame per frame; ``visibility`` is a depth test against the model's own render from that camera
    (:func:`visible_in_render`); ``queries_xyt`` the query
    point's pixel (OpenCV, top-left pixel centre (0, 0)) and frame; ``fx_fy_cx_cy`` the frame-0 video pinhole."""
    from drops_core.datasets.tapvid3d import world_to_camera
    from drops_core.metrics.tracking import match_tracks
    from drops_core.novel_view import render_model

    means = model.means.detach().cpu().numpy().astype(np.float64)  # [T, N, 3]
    fg = model.canonical.fg.detach().cpu().numpy() >= fg_threshold
    gt = scene.load_gt_tracks()
    if gt is not None:
        ids = match_tracks(gt[0], means, fg)
        defined = np.isfinite(gt[0]).all(-1)
        qt = np.where(defined.any(0), defined.argmax(0), 0)
        extra = {"gt_track_ids": np.asarray(gt[2], dtype=np.int64)}
    else:
        ids = np.nonzero(fg)[0] if fg.any() else np.arange(means.shape[1])
        qt = np.zeros(len(ids), dtype=np.int64)
        extra = {}
    T = min(model.num_frames, scene.num_frames)
    sizes = model.canonical.scales.detach().cpu().numpy().max(1)[ids]
    cams = [scene.video_frame(t).camera for t in range(T)]
    xyz = world_to_camera(means[:T, ids], np.stack([c.w2c for c in cams]))  # [T, M, 3]
    vis = np.zeros(xyz.shape[:2], dtype=bool)
    for t, cam in enumerate(cams):
        r = render_model(model, cam, t, backend=backend)
        vis[t] = visible_in_render(xyz[t], sizes, cam, r.depth, r.alpha)
    c0 = cams[0]
    q = xyz[qt, np.arange(len(ids))]  # [M, 3] camera frame
    with np.errstate(divide="ignore", invalid="ignore"):
        qxy = np.stack([c0.fx * q[:, 0] / q[:, 2] + c0.cx, c0.fy * q[:, 1] / q[:, 2] + c0.cy], 1)
    return {
        "queries_xyt": np.concatenate([qxy, qt[:, None]], 1),
        "tracks_xyz": xyz,
        "visibility": vis,
        "fx_fy_cx_cy": (c0.fx, c0.fy, c0.cx, c0.cy),
        "gaussian_ids": ids.astype(np.int64),
        **extra,
    }


def visible_in_render(xyz_cam: np.ndarray, sizes: np.ndarray, camera, depth: np.ndarray, alpha: np.ndarray):
    """[M] bool: camera-frame centres [M, 3] that project into the image onto the rendered object (alpha > 0.5)
    and are not behind the rendered depth by more than max(2 pixel footprints, 1 cm, 3 × the Gaussian's largest
    standard deviation ``sizes`` [M]) — the rendered depth lies in front of a large Gaussian's centre."""
    z = xyz_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        col = np.round(camera.fx * xyz_cam[:, 0] / z + camera.cx)
        row = np.round(camera.fy * xyz_cam[:, 1] / z + camera.cy)
    ok = (z > 0) & (col >= 0) & (col < camera.width) & (row >= 0) & (row < camera.height)
    r, c = row[ok].astype(np.int64), col[ok].astype(np.int64)
    tol = np.maximum.reduce([2.0 * z[ok] / camera.fx, np.full(len(r), 0.01), 3.0 * sizes[ok]])
    out = np.zeros(len(z), dtype=bool)
    out[ok] = (alpha[r, c] > 0.5) & (z[ok] - depth[r, c] < tol)
    return out

"""Preprocessing figures on the demo scenes (issue 5): tracks (opencv) and masks (flow) on scenes/demo, cameras
(colmap) on scenes/demo_textured; and (issue 26, ``--through-clip``) the tracks stage's queries through the clip
and its forward–backward check on any scenes, one table row per scene × query_every × fb_check_px.

    .venv/bin/python bench/preprocess.py [--scene scenes/demo] [--textured scenes/demo_textured] [--skip-cameras]
        [--tracks-2d] [--upsample N] [--mapper global|incremental] [--threads N] [--cameras-only]
    .venv/bin/python bench/preprocess.py --through-clip SCENE... [--query-every 0,5,10,15] [--fb-check 0,1,2,3]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from drops_core.pipeline.config import stage_config
from drops_core.preprocess import metrics as M
from drops_core.preprocess.flow import FlowEstimator
from drops_core.preprocess.masks import propagate_masks
from drops_core.preprocess.tracking import track_points, track_points_depth
from drops_core.preprocess.tracking.clip import MaskQueries, track_through_clip, uncovered
from drops_core.preprocess.tracking.common import CachedFlow
from drops_core.preprocess.tracking.fb_check import drop_inconsistent, round_trip_errors
from drops_core.preprocess.tracking.opencv import OpenCVClip
from drops_core.scene.format import load_scene


def tracks_figures(scene, use_depth=True):
    """Track the GT points visible at frame 0 (their projections are the queries) and compare with GT.

    ``use_depth``: the scene's depth maps and intrinsics (what the tracks stage gets from the depth stage's
    ``auto``/``scene`` provider) drive the depth-aware tracker; False: the 2D-only tracker (depth provider none)."""
    video = [scene.video_frame(t) for t in range(scene.num_frames)]
    xyz, vis, _ = scene.load_gt_tracks()
    gt = M.project_gt_tracks(xyz, [v.camera for v in video])
    sel = vis[0] & np.isfinite(gt[0]).all(-1)
    masks = [v.load_mask() for v in video]
    frames, q = [v.load_image() for v in video], gt[0, sel].astype(np.float32)
    cfg = stage_config("tracks")  # the tracker options of the tracks stage
    t0 = time.time()
    if use_depth:
        r = track_points_depth(
            frames,
            q,
            [v.load_depth() for v in video],
            [(v.camera.fx, v.camera.fy, v.camera.cx, v.camera.cy) for v in video],
            cfg,
            masks=masks,
        )
    else:
        r = track_points(frames, q, cfg, masks=masks)
    out = M.track_metrics(r.xy, r.visible, gt[:, sel], vis[:, sel])
    # where visibility goes wrong (frames 1…, as the accuracy): predicted visible but GT occluded, and vice versa
    pv, gv = r.visible[1:].astype(bool), vis[1:, sel].astype(bool)
    out.update(false_visible=float((pv & ~gv).mean()), false_occluded=float((~pv & gv).mean()))
    out.update(queries=int(sel.sum()), mode="depth" if use_depth else "2d", seconds=round(time.time() - t0, 1))
    return out


class _ProbedQueries:
    """The tracks stage's queries (:class:`MaskQueries`) plus GT probes tracked with them: at frame 0 every GT
    point visible there, at a later query frame those visible there that no visible track covers (where the stage
    adds queries). ``probes``: (track index, GT point) of every probe."""

    def __init__(self, masks, num_queries, seed, uv, vis):
        self.mask, self.uv, self.vis = MaskQueries(masks, num_queries, seed), uv, vis
        self.probes: list[tuple[int, int]] = []
        self.count = 0

    def _add(self, stage_queries, gt_idx, q):
        start = self.count + len(stage_queries)
        self.probes += [(start + j, int(g)) for j, g in enumerate(gt_idx)]
        self.count = start + len(gt_idx)
        return np.concatenate([stage_queries, self.uv[q, gt_idx]]).astype(np.float32)

    def first(self):
        return self._add(self.mask.first(), np.nonzero(self.vis[0])[0], 0)

    def later(self, q, tracks):
        new = self.mask.later(q, tracks)
        taken = {g for _, g in self.probes}
        cand = np.array([g for g in np.nonzero(self.vis[q])[0] if g not in taken], np.int64)
        free = cand[uncovered(self.uv[q, cand].astype(np.float32), tracks, q, self.mask.spacing)] if len(cand) else cand
        return self._add(new, free, q) if len(new) or len(free) else new


def _clip_figures(tracks, probes, uv, vis, masks, spacing) -> dict:
    """Probe accuracy on their visible cells off their own query frame, and the coverage of the GT masks."""
    k, g = (np.array(v, np.int64) for v in zip(*probes))
    T = len(masks)
    off = np.arange(T)[:, None] != tracks.query_frame[k][None]  # [T, P] cells other than the query frame
    pv = tracks.visible[:, k] & off
    gt = uv[:, g]
    err = np.linalg.norm(tracks.xy[:, k] - gt, axis=-1)
    e = err[pv & np.isfinite(err)]
    gv = vis[:, g] & off
    cover = []
    for t in range(T):
        ys, xs = np.nonzero(masks[t])
        cover.append(1 - uncovered(np.stack([xs, ys], 1).astype(np.float32), tracks, t, spacing).mean())
    return {
        "queries": int(len(tracks.ids)),
        "later": int((tracks.query_frame > 0).sum()),
        "probes": int(len(k)),
        **{f"within_{p}px": float((e <= p).mean()) for p in (1, 2, 3)},
        "median_px": float(np.median(e)),
        "p99_px": float(np.percentile(e, 99)),
        "visible_share": float(pv.sum() / off.sum()),
        "gt_visible_found": float((pv & gv).sum() / max(gv.sum(), 1)),
        "false_visible": float((pv & ~gv).sum() / max(pv.sum(), 1)),
        "coverage_mean": float(np.mean(cover)),
        "coverage_min": float(np.min(cover)),
    }


def through_clip_rows(scene, every_values, fb_values) -> list[dict]:
    """One row per query_every × fb_check_px on ``scene`` (its masks and depth: what the masks and depth stages'
    ``auto`` providers give the tracks stage), with the tracks stage's defaults otherwise."""
    video = [scene.video_frame(t) for t in range(scene.num_frames)]
    xyz, vis, _ = scene.load_gt_tracks()
    uv = M.project_gt_tracks(xyz, [v.camera for v in video])
    vis = vis & np.isfinite(uv).all(-1)
    masks = [v.load_mask() for v in video]
    cfg = stage_config("tracks")
    intr = [(v.camera.fx, v.camera.fy, v.camera.cx, v.camera.cy) for v in video]
    flow = CachedFlow(FlowEstimator(cfg.flow_method, iterations=cfg.flow_iterations))
    clip = OpenCVClip([v.load_image() for v in video], masks, [v.load_depth() for v in video], intr, cfg, flow)
    rows = []
    for every in every_values:
        t0 = time.time()
        sampler = _ProbedQueries(masks, cfg.num_queries, cfg.seed, uv, vis)
        tracks = track_through_clip(clip.track_from, sampler, scene.num_frames, every)
        seconds = time.time() - t0
        errors = round_trip_errors(tracks, clip.track_from) if any(fb > 0 for fb in fb_values) else None
        check_s = time.time() - t0 - seconds
        for fb in fb_values:
            checked = tracks if fb <= 0 else drop_inconsistent(tracks, errors, fb)
            row = {"scene": scene.name, "query_every": every, "fb_check_px": fb, "seconds": round(seconds, 1)}
            row.update(_clip_figures(checked, sampler.probes, uv, vis, masks, sampler.mask.spacing))
            row["check_seconds"] = round(check_s, 1) if fb > 0 else 0.0
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


def through_clip_markdown(rows) -> str:
    head = (
        "| scene | query_every | fb_check_px | queries (later) | ≤1 px | ≤2 px | ≤3 px | median px | p99 px | "
        "visible | "
        "GT-visible found | false visible | coverage mean / min | track s + check s |"
    )
    lines = [head, "|" + " --- |" * (head.count("|") - 1)]
    for r in rows:
        lines.append(
            f"| {r['scene']} | {r['query_every']} | {r['fb_check_px']:g} | {r['queries']} ({r['later']}) "
            f"| {r['within_1px']:.3f} | {r['within_2px']:.3f} | {r['within_3px']:.3f} | {r['median_px']:.2f} "
            f"| {r['p99_px']:.1f} | {r['visible_share']:.3f} | {r['gt_visible_found']:.3f} | {r['false_visible']:.3f} "
            f"| {r['coverage_mean']:.3f} / {r['coverage_min']:.3f} | {r['seconds']:.0f} + {r['check_seconds']:.0f} |"
        )
    return "\n".join(lines)


def masks_figures(scene):
    video = [scene.video_frame(t) for t in range(scene.num_frames)]
    gt = [v.load_mask() for v in video]
    pred, conf = propagate_masks([v.load_image() for v in video], gt[0])
    out = M.mask_metrics(pred[1:], gt[1:])
    out["confidence_min"] = float(conf.min())
    return out


def cameras_figures(scene, upsample=1, mapper="global", threads=1):
    """pycolmap SfM (the cameras stage's ``colmap`` provider) on the pre-scan and video images, the video's object
    masked out, against the GT cameras after one similarity alignment of all images (and per split)."""
    from drops_core.preprocess.sfm import run_sfm

    views = scene.split("prescan") + scene.split("video")
    name = lambda v: f"{v.split}_{v.frame:04d}_{v.view:02d}"  # noqa: E731
    t0 = time.time()
    res = run_sfm(
        {name(v): v.load_image() for v in views},
        {name(v): (v.camera.fx, v.camera.fy, v.camera.cx, v.camera.cy) for v in views},
        {name(v): v.load_mask() for v in views if v.split == "video" and v.mask is not None},
        upsample=upsample,
        mapper=mapper,
        num_threads=threads,
    )
    gt = {name(v): v.camera.w2c for v in views}
    out = {"all": M.camera_metrics(res.w2c, gt)}
    for split in ("prescan", "video"):
        out[split] = M.camera_metrics(
            res.w2c, {k: w for k, w in gt.items() if k.startswith(split)}, extent=out["all"].get("extent")
        )
    out["seconds"] = round(time.time() - t0, 1)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="scenes/demo")
    ap.add_argument("--textured", default="scenes/demo_textured")
    ap.add_argument("--upsample", type=int, default=1, help="SfM image upsampling factor")
    ap.add_argument("--mapper", default="global", choices=["global", "incremental"], help="SfM mapper")
    ap.add_argument("--threads", type=int, default=1, help="SfM threads")
    ap.add_argument("--skip-cameras", action="store_true")
    ap.add_argument("--cameras-only", action="store_true", help="only the cameras figures (textured scene)")
    ap.add_argument("--tracks-2d", action="store_true", help="also run the 2D-only tracker (depth provider none)")
    ap.add_argument("--through-clip", nargs="+", metavar="SCENE", help="queries through the clip (issue 26)")
    ap.add_argument("--query-every", default="0,5,10,15", help="tracks.query_every values (comma-separated)")
    ap.add_argument("--fb-check", default="0", help="tracks.fb_check_px values (comma-separated; 0 = off)")
    a = ap.parse_args(argv)
    if a.through_clip:
        every = [int(v) for v in a.query_every.split(",")]
        fb = [float(v) for v in a.fb_check.split(",")]
        rows = [r for sc in a.through_clip for r in through_clip_rows(load_scene(sc, validate=False), every, fb)]
        print(through_clip_markdown(rows))
        return rows
    if a.cameras_only:
        res = {"cameras": cameras_figures(load_scene(a.textured, validate=False), a.upsample, a.mapper, a.threads)}
        print("cameras:", json.dumps(res["cameras"]))
        _print_cameras(res["cameras"])
        return res
    sc = load_scene(a.scene, validate=False)
    res = {"scene": a.scene, "tracks": tracks_figures(sc), "masks": masks_figures(sc)}
    print("tracks:", json.dumps(res["tracks"]))
    if a.tracks_2d:
        res["tracks_2d"] = tracks_figures(sc, use_depth=False)
        print("tracks (2d only):", json.dumps(res["tracks_2d"]))
    print("masks:", json.dumps(res["masks"]))
    if not a.skip_cameras:
        res["cameras"] = cameras_figures(load_scene(a.textured, validate=False), a.upsample, a.mapper, a.threads)
        print("cameras:", json.dumps(res["cameras"]))
    t, m = res["tracks"], res["masks"]
    print(
        f"\nSUMMARY tracks median {t['median_px']:.2f} px (≤1.5), within 3 px {100 * t['within_3px']:.1f}% (≥85), "
        f"visibility acc {100 * t['visibility_accuracy']:.1f}% (≥85); masks mean IoU {m['mean_iou']:.3f} (≥0.9)"
    )
    if "cameras" in res:
        _print_cameras(res["cameras"])
    return res


def _print_cameras(cams):
    c = cams["all"]
    print(
        f"cameras: {c['registered']}/{c['images']} registered, rot err median {c.get('rot_err_median_deg', 'nan')}"
        f" deg, centre err median {c.get('centre_err_median_rel', 'nan')} of extent, within (1 deg, 2%): "
        f"{100 * c['fraction_ok']:.1f}% of images (≥90); pre-scan {100 * cams['prescan']['fraction_ok']:.1f}%, "
        f"video {100 * cams['video']['fraction_ok']:.1f}% (each split aligned on its own)"
    )


if __name__ == "__main__":
    main()

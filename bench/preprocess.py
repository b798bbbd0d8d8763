"""Preprocessing figures on the demo scenes (issue 5): tracks (opencv) and masks (flow) on scenes/demo, cameras
(colmap) on scenes/demo_textured.

    .venv/bin/python bench/preprocess.py [--scene scenes/demo] [--textured scenes/demo_textured] [--skip-cameras]
        [--tracks-2d] [--upsample N] [--mapper global|incremental] [--threads N] [--cameras-only]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from drops_core.pipeline.config import stage_config
from drops_core.preprocess import metrics as M
from drops_core.preprocess.masks import propagate_masks
from drops_core.preprocess.tracking import track_points, track_points_depth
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
    a = ap.parse_args(argv)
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

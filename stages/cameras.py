"""Stage ``cameras``: intrinsics and world-to-camera poses of the pre-scan and video images.

Providers: ``scene`` (the scene's cameras), ``colmap`` (pycolmap SfM on the pre-scan images plus the video frames,
the moving object masked out with the scene's masks where present; intrinsics are the scene's, held fixed;
``mapper``: global (GLOMAP, default) or incremental),
``auto`` (= scene). The SfM world is defined up to a similarity: its scale is fixed from the scene's depth maps
(``scale_from: depth``) or a user factor (``scale``: metres per SfM unit, e.g. from a known length); otherwise it is
recorded ``similarity: unknown``. ``align_to_scene`` additionally moves the SfM result into the scene's frame
(Umeyama on the pre-scan camera centres; evaluation/ablation only).
Artifact: cameras.parquet in scene-format camera columns (rows of registered images; test rows only in the scene's
frame).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drops_core.errors import InputError
from drops_core.io import write_table
from drops_core.preprocess.metrics import apply_similarity_w2c, umeyama
from drops_core.scene.format import CAMERA_SCHEMA


def _name(v):
    return f"{v.split}_{v.frame:04d}_{v.view:02d}"


def _row(v, w2c, root):
    """A scene-format camera row; image/mask/depth paths stay relative to the scene folder."""
    c = v.camera
    rel = lambda p: None if p is None else str(Path(p).relative_to(root))  # noqa: E731
    return {"split": v.split, "frame": v.frame, "view": v.view, "image": rel(v.image), "mask": rel(v.mask),
            "depth": rel(v.depth), "width": c.width, "height": c.height, "fx": c.fx, "fy": c.fy, "cx": c.cx,
            "cy": c.cy, "w2c": [float(x) for x in np.asarray(w2c).reshape(16)]}


def _write(ctx, rows):
    cols = {f.name: [r[f.name] for r in rows] for f in CAMERA_SCHEMA}
    write_table(ctx.out / "cameras.parquet", cols, CAMERA_SCHEMA)


def run(ctx):
    p = ctx.params["provider"]
    sc = ctx.scene
    views = sc.split("prescan") + sc.split("video")
    if p in ("scene", "auto"):
        _write(ctx, [_row(v, v.camera.w2c, sc.root) for v in views + sc.split("test")])
        ctx.record(provider="scene", similarity="fixed", registered=len(views), images=len(views))
        return
    if p != "colmap":
        raise InputError(f"unknown cameras provider '{p}' (known: auto, scene, colmap)")
    from drops_core.preprocess.sfm import run_sfm, scale_from_depth, scale_w2c

    imgs = {_name(v): v.load_image() for v in views}
    ignore = {_name(v): v.load_mask() for v in views if v.split == "video" and v.mask is not None}
    if not ignore:
        ctx.log.warning("cameras: no video masks in the scene; the moving object is not masked out for SfM")
    intr = {_name(v): (v.camera.fx, v.camera.fy, v.camera.cx, v.camera.cy) for v in views}
    ctx.log.info("cameras: pycolmap SfM on %d images (this takes a minute)", len(imgs))
    res = run_sfm(imgs, intr, ignore, upsample=int(ctx.params["upsample"]), num_threads=int(ctx.params["threads"]),
                  max_features=int(ctx.params["max_features"]), mapper=str(ctx.params.get("mapper", "global")),
                  min_inliers=int(ctx.params.get("min_inliers", 20)))
    scale, how = None, "unknown"
    if ctx.params.get("scale") is not None:
        scale, how = float(ctx.params["scale"]), "user scale"
    elif ctx.params["scale_from"] in ("depth", "auto"):
        scale = scale_from_depth(res, {_name(v): v.load_depth() for v in views if v.depth is not None})
        how = "depth" if scale is not None else "unknown"
        if scale is None:
            ctx.log.warning("cameras: no depth to fix the SfM scale; similarity recorded as unknown")
    w2c = {n: scale_w2c(T, scale) if scale is not None else T for n, T in res.w2c.items()}
    aligned = False
    if ctx.params["align_to_scene"]:
        keys = [_name(v) for v in sc.split("prescan") if _name(v) in w2c]
        gt = {_name(v): v.camera.center for v in sc.split("prescan")}
        if len(keys) >= 3:
            est_c = np.array([np.linalg.inv(w2c[k])[:3, 3] for k in keys])
            s, R, t = umeyama(est_c, np.array([gt[k] for k in keys]), with_scale=scale is None)
            w2c = {n: apply_similarity_w2c(T, s, R, t) for n, T in w2c.items()}
            aligned, how = True, "aligned to scene"
    rows = [_row(v, w2c[_name(v)], sc.root) for v in views if _name(v) in w2c]
    if aligned:
        rows += [_row(v, v.camera.w2c, sc.root) for v in sc.split("test")]
    missing = [_name(v) for v in views if _name(v) not in w2c]
    if any(n.startswith("video") for n in missing):
        ctx.log.warning("cameras: %d video frame(s) not registered by SfM: %s", sum(n.startswith("video") for n in
                        missing), ", ".join(n for n in missing if n.startswith("video")))
    _write(ctx, rows)
    ctx.record(provider="colmap", mapper=str(ctx.params.get("mapper", "global")),
               similarity="fixed" if how != "unknown" else "unknown", scale_source=how,
               scale=scale, registered=len(rows), images=len(views), unregistered=missing[:50],
               points3d=res.num_points3d)

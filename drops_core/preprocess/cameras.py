"""The ``cameras`` stage's providers (:data:`CAMERAS`): the scene's cameras, or pycolmap SfM on the pre-scan and
video images (drops_core.preprocess.sfm) with its scale fixed from depth or a user factor and, optionally, the
result moved into the scene's frame.

A provider takes (scene, the cameras Params, log) and returns (posed: [(scene view, world-to-camera 4×4)], info:
what the stage records).
"""

from __future__ import annotations

import numpy as np

from drops_core.params.cameras import Params as CamerasParams
from drops_core.preprocess.metrics import apply_similarity_w2c, umeyama
from drops_core.registry import Registry

CAMERAS = Registry("cameras")


def image_name(view) -> str:
    """The SfM image name of a scene view: ``<split>_<frame:04d>_<view:02d>``."""
    return f"{view.split}_{view.frame:04d}_{view.view:02d}"


@CAMERAS.register("scene")
def scene_cameras(scene, cfg: CamerasParams, log):
    """The scene's cameras (pre-scan, video and test rows)."""
    views = scene.split("prescan") + scene.split("video")
    posed = [(v, v.camera.w2c) for v in views + scene.split("test")]
    return posed, dict(provider="scene", similarity="fixed", registered=len(views), images=len(views))


CAMERAS.register("auto")(scene_cameras)


@CAMERAS.register("colmap")
def colmap_cameras(scene, cfg: CamerasParams, log):
    """pycolmap SfM on the pre-scan images plus the video frames (the moving object masked out with the scene's
    video masks where present; intrinsics the scene's, held fixed), scaled by :func:`sfm_scale` and, with
    ``align_to_scene``, aligned to the scene's pre-scan camera centres (then the scene's test cameras ride along)."""
    from drops_core.preprocess.sfm import scale_w2c

    views = scene.split("prescan") + scene.split("video")
    res = _run_sfm(views, cfg, log)
    scale, how = sfm_scale(res, views, cfg, log)
    w2c = {n: scale_w2c(T, scale) if scale is not None else T for n, T in res.w2c.items()}
    aligned = False
    if cfg.align_to_scene:
        w2c, aligned = _align_to_scene(w2c, scene.split("prescan"), with_scale=scale is None)
        how = "aligned to scene" if aligned else how
    posed = [(v, w2c[image_name(v)]) for v in views if image_name(v) in w2c]
    if aligned:
        posed += [(v, v.camera.w2c) for v in scene.split("test")]
    missing = [image_name(v) for v in views if image_name(v) not in w2c]
    video_missing = [n for n in missing if n.startswith("video")]
    if video_missing:
        log.warning(
            "cameras: %d video frame(s) not registered by SfM: %s", len(video_missing), ", ".join(video_missing)
        )
    return posed, dict(
        provider="colmap",
        mapper=cfg.mapper,
        similarity="fixed" if how != "unknown" else "unknown",
        scale_source=how,
        scale=scale,
        registered=len(posed),
        images=len(views),
        unregistered=missing[:50],
        points3d=res.num_points3d,
    )


def _run_sfm(views, cfg: CamerasParams, log):
    from drops_core.preprocess.sfm import run_sfm

    images = {image_name(v): v.load_image() for v in views}
    ignore = {image_name(v): v.load_mask() for v in views if v.split == "video" and v.mask is not None}
    if not ignore:
        log.warning("cameras: no video masks in the scene; the moving object is not masked out for SfM")
    intrinsics = {image_name(v): (v.camera.fx, v.camera.fy, v.camera.cx, v.camera.cy) for v in views}
    log.info("cameras: pycolmap SfM on %d images (this takes a minute)", len(images))
    return run_sfm(
        images,
        intrinsics,
        ignore,
        upsample=cfg.upsample,
        num_threads=cfg.threads,
        max_features=cfg.max_features,
        mapper=cfg.mapper,
        min_inliers=cfg.min_inliers,
    )


def sfm_scale(res, views, cfg: CamerasParams, log):
    """Metres per SfM unit: the user's ``scale``, else (``scale_from`` depth/auto) the scene's depth maps → (scale
    or None, its source: "user scale" | "depth" | "unknown")."""
    from drops_core.preprocess.sfm import scale_from_depth

    if cfg.scale is not None:
        return float(cfg.scale), "user scale"
    if cfg.scale_from in ("depth", "auto"):
        scale = scale_from_depth(res, {image_name(v): v.load_depth() for v in views if v.depth is not None})
        if scale is None:
            log.warning("cameras: no depth to fix the SfM scale; similarity recorded as unknown")
            return None, "unknown"
        return scale, "depth"
    return None, "unknown"


def _align_to_scene(w2c: dict, prescan, with_scale: bool):
    """``w2c`` moved by the similarity (Umeyama) that best maps its pre-scan camera centres onto the scene's →
    (w2c, whether it was aligned: needs three registered pre-scan views)."""
    keys = [image_name(v) for v in prescan if image_name(v) in w2c]
    gt = {image_name(v): v.camera.center for v in prescan}
    if len(keys) < 3:
        return w2c, False
    est_c = np.array([np.linalg.inv(w2c[k])[:3, 3] for k in keys])
    s, R, t = umeyama(est_c, np.array([gt[k] for k in keys]), with_scale=with_scale)
    return {n: apply_similarity_w2c(T, s, R, t) for n, T in w2c.items()}, True

"""Register video frames into an existing reconstruction (pycolmap), intrinsics and reference poses held fixed.

The reference images (a user's COLMAP model or nerfstudio ``transforms.json``, converted to OpenCV pinholes) keep
their poses exactly. SIFT features of references and video frames are extracted and matched with
:func:`drops_core.preprocess.sfm.extract_and_match` (the moving object masked out of the video frames), 3D points
are triangulated from the reference poses (``pycolmap.triangulate_points``), and each video frame is registered on
its own by 2D–3D RANSAC + refinement (``pycolmap.estimate_and_refine_absolute_pose``, focal length and distortion
fixed). Cameras are OpenCV (pixel centres at integer coordinates; COLMAP's +0.5 is handled inside).
"""

from __future__ import annotations

import logging
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drops_core.cameras import Camera
from drops_core.preprocess.colmap_logs import import_pycolmap

log = logging.getLogger("drops")


@dataclass
class Registration:
    w2c: dict  # video frame index → [4, 4] OpenCV world-to-camera
    inliers: dict = field(default_factory=dict)  # frame → 2D–3D inliers
    num_points3d: int = 0
    failed: list = field(default_factory=list)  # frame indices that did not register


def _reference_reconstruction(db_path: Path, refs: dict):
    """A pycolmap Reconstruction of the reference images with their known poses and the database's keypoints
    (no 3D points yet); camera / image ids are the database's."""
    pycolmap = import_pycolmap()

    db = pycolmap.Database.open(str(db_path))
    rec = pycolmap.Reconstruction()
    used = set()
    images = {im.name[:-4]: im for im in db.read_all_images()}
    for name, cam in refs.items():
        im = images[name]
        if im.camera_id not in used:
            rec.add_camera_with_trivial_rig(db.read_camera(im.camera_id))
            used.add(im.camera_id)
        kp = np.asarray(db.read_keypoints(im.image_id), dtype=np.float64)[:, :2]
        img = pycolmap.Image(name=im.name, keypoints=kp, camera_id=im.camera_id, image_id=im.image_id)
        T = np.asarray(cam.w2c, dtype=np.float64)
        rec.add_image_with_trivial_frame(img, pycolmap.Rigid3d(pycolmap.Rotation3d(T[:3, :3]), T[:3, 3]))
    db.close()
    return rec, images


def _correspondences(db, rec, video_id: int, ref_ids: list[int]):
    """2D keypoints of ``video_id`` [M, 2] (COLMAP pixels) and the 3D points [M, 3] their verified matches in the
    reference images observe (one per keypoint, the first found)."""
    kp = np.asarray(db.read_keypoints(video_id), dtype=np.float64)[:, :2]
    chosen: dict[int, int] = {}
    for rid in ref_ids:
        if not db.exists_two_view_geometry(video_id, rid):
            continue
        m = np.asarray(db.read_two_view_geometry(video_id, rid).inlier_matches).reshape(-1, 2)  # (video, ref)
        p2d = rec.image(rid).points2D
        for kv, kr in m:
            if int(kv) not in chosen and p2d[int(kr)].has_point3D():
                chosen[int(kv)] = p2d[int(kr)].point3D_id
    idx = np.fromiter(chosen.keys(), dtype=np.int64, count=len(chosen))
    xyz = np.array([rec.points3D[chosen[int(i)]].xyz for i in idx]).reshape(-1, 3)
    return kp[idx].reshape(-1, 2), xyz


def register_video(
    refs: dict,
    ref_images: dict,
    frames: list,
    intrinsics: tuple,
    ignore: dict | None = None,
    min_inliers: int = 15,
    max_error_px: float = 4.0,
    threads: int = 2,
    upsample: int = 1,
    max_features: int = 4096,
) -> Registration:
    """Register ``frames`` ([H, W, 3] uint8 RGB) taken by the pinhole ``intrinsics`` (fx, fy, cx, cy) against the
    reference views ``refs`` ({name: Camera}, images ``ref_images`` {name: RGB}). ``ignore`` {frame: [H, W] bool}
    masks the moving object out. A frame registers with at least ``min_inliers`` 2D–3D inliers within
    ``max_error_px`` (given pixels); the others are listed in ``failed``."""
    pycolmap = import_pycolmap()

    from drops_core.preprocess.sfm import extract_and_match

    s = int(upsample)
    images, intr, masks = _sfm_inputs(refs, ref_images, frames, intrinsics, ignore)
    with tempfile.TemporaryDirectory() as tmp:
        db_path, img_dir = extract_and_match(
            images, intr, tmp, masks, upsample=s, num_threads=threads, max_features=max_features
        )
        rec, db_images = _reference_reconstruction(db_path, refs)
        opts = pycolmap.IncrementalPipelineOptions()
        opts.num_threads = threads
        rec = pycolmap.triangulate_points(
            rec, db_path, img_dir, Path(tmp) / "tri", clear_points=True, options=opts, refine_intrinsics=False
        )
        db = pycolmap.Database.open(str(db_path))
        ref_ids = [db_images[n].image_id for n in refs]
        out = Registration({}, {}, rec.num_points3D(), [])
        est, ref_opt = _pose_options(max_error_px * s)
        for t in range(len(frames)):
            _register_frame(db, rec, db_images[f"video_{t:04d}"], ref_ids, t, min_inliers, est, ref_opt, out)
        db.close()
    log.info(
        "register: %d of %d video frames registered against %d 3D points (inliers min %s)",
        len(out.w2c),
        len(frames),
        out.num_points3d,
        min(out.inliers.values()) if out.inliers else None,
    )
    return out


def _sfm_inputs(refs: dict, ref_images: dict, frames: list, intrinsics: tuple, ignore: dict | None):
    """(images {name: RGB}, intrinsics {name: (fx, fy, cx, cy)}, masks {name: [H, W] bool}) of the references and
    the video frames (named ``video_<t:04d>``) for :func:`extract_and_match`; frames without a mask are left out."""
    images = dict(ref_images)
    images.update({f"video_{t:04d}": im for t, im in enumerate(frames)})
    intr = {n: (c.fx, c.fy, c.cx, c.cy) for n, c in refs.items()}
    intr.update({f"video_{t:04d}": tuple(intrinsics) for t in range(len(frames))})
    masks = {f"video_{t:04d}": m for t, m in (ignore or {}).items() if m is not None}
    return images, intr, masks


def _pose_options(max_error: float):
    """(RANSAC options with ``max_error`` COLMAP pixels and seed 0, refinement options with focal length and
    distortion held fixed) for ``pycolmap.estimate_and_refine_absolute_pose``."""
    pycolmap = import_pycolmap()

    est = pycolmap.AbsolutePoseEstimationOptions()
    est.ransac.max_error = max_error
    est.ransac.random_seed = 0
    ref_opt = pycolmap.AbsolutePoseRefinementOptions()
    ref_opt.refine_focal_length = False
    ref_opt.refine_extra_params = False
    return est, ref_opt


def _register_frame(db, rec, im, ref_ids: list[int], t: int, min_inliers: int, est, ref_opt, out: Registration):
    """Register video frame ``t`` (database image ``im``) by 2D–3D RANSAC + refinement into ``out`` (w2c and
    inlier count), or list it in ``out.failed`` with fewer than ``min_inliers`` inliers."""
    pycolmap = import_pycolmap()

    p2d, p3d = _correspondences(db, rec, im.image_id, ref_ids)
    res = None
    if len(p2d) >= max(min_inliers, 4):
        res = pycolmap.estimate_and_refine_absolute_pose(p2d, p3d, db.read_camera(im.camera_id), est, ref_opt)
    if res is None or int(res["num_inliers"]) < min_inliers:
        out.failed.append(t)
        return
    T = np.eye(4)
    T[:3, :4] = np.asarray(res["cam_from_world"].matrix())
    out.w2c[t], out.inliers[t] = T, int(res["num_inliers"])


def video_camera(intrinsics: tuple, w2c: np.ndarray, width: int, height: int) -> Camera:
    """The OpenCV Camera of a registered frame."""
    fx, fy, cx, cy = intrinsics
    return Camera(
        float(fx), float(fy), float(cx), float(cy), np.asarray(w2c, dtype=np.float64), int(width), int(height)
    )

"""Structure from motion with pycolmap (SIFT, exhaustive matching, global or incremental mapping) for known
intrinsics.

Images are [H, W, 3] uint8 RGB; an optional ignore-mask per image ([H, W] bool, True = do not use, e.g. the moving
object in video frames). Cameras come back as OpenCV w2c 4×4 (pixel centres at integer coordinates; COLMAP puts
them at +0.5, converted here) in the reconstruction's arbitrary similarity frame; :func:`scale_from_depth` fixes
the scale from metric depth maps.
"""

from __future__ import annotations

import logging
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from drops_core.errors import DropsError
from drops_core.params.cameras import Params as CamerasParams
from drops_core.preprocess.colmap_logs import import_pycolmap

log = logging.getLogger("drops")


@dataclass
class SfMResult:
    w2c: dict  # name → [4, 4] OpenCV world-to-camera, reconstruction frame (arbitrary similarity)
    points: dict = field(default_factory=dict)  # name → ([M, 2] pixels OpenCV, [M, 3] world points) observations
    num_points3d: int = 0
    num_images: int = 0


def run_sfm(
    images: dict,
    intrinsics,
    ignore_masks: dict | None = None,
    workdir=None,
    *,
    upsample: int,
    num_threads: int,
    max_features: int = CamerasParams.max_features,
    seed: int = 0,
    min_inliers: int = CamerasParams.min_inliers,
    mapper: str = CamerasParams.mapper,
) -> SfMResult:
    """Reconstruct ``images`` ({name: RGB}) taken by pinholes with ``intrinsics`` ({name: (fx, fy, cx, cy)} in
    pixels of the given images, or one shared tuple). ``upsample`` enlarges images (and intrinsics) before
    extraction, which helps SIFT on tiny images (keypoints are mapped back to the given pixels). ``min_inliers``:
    the fewest 2D–3D inliers that register an image (twice that many 2D–2D inliers start a model). Returns the
    largest reconstruction. ``mapper``: "global" (GLOMAP: rotation averaging, then global
    positioning and bundle adjustment; falls back to incremental when it reconstructs nothing) or "incremental"
    (COLMAP); intrinsics are held fixed in both. On small images the incremental mapper can register a few views
    consistently wrong (a bent branch of the model) that global averaging does not. The defaults of
    ``max_features``, ``min_inliers`` and ``mapper`` are the cameras stage's (drops_core.params.cameras)."""
    import_pycolmap()  # a missing pycolmap fails here, before any work

    if mapper not in ("global", "incremental"):
        raise DropsError(f"unknown SfM mapper '{mapper}' (known: global, incremental)")
    tmp = tempfile.TemporaryDirectory() if workdir is None else None
    root = Path(workdir or tmp.name)
    s = int(upsample)
    db, img_dir = extract_and_match(
        images, intrinsics, root, ignore_masks, upsample=s, num_threads=num_threads, max_features=max_features
    )
    recs = _map_sparse(db, img_dir, root, mapper, num_threads, seed, min_inliers)
    if tmp is not None:
        tmp.cleanup()
    if not recs:
        raise DropsError(
            "structure from motion failed: COLMAP registered no images (too few features or "
            "matches; try `drops prepare demo --background textured` or a larger image size)"
        )
    return _largest_result(recs, s)


def _map_sparse(db, img_dir, root: Path, mapper: str, num_threads: int, seed: int, min_inliers: int) -> dict:
    """Map into ``root/sparse`` with the global mapper (when ``mapper`` is "global") and, when that reconstructs
    nothing or ``mapper`` is "incremental", with the incremental one; returns COLMAP's reconstructions."""
    pycolmap = import_pycolmap()

    out = root / "sparse"
    out.mkdir(exist_ok=True)
    recs = {}
    if mapper == "global":
        recs = pycolmap.global_mapping(db, img_dir, out, options=_global_options(num_threads, seed))
        if not recs:
            log.warning("sfm: global mapping reconstructed nothing; trying incremental mapping")
    if not recs:
        recs = pycolmap.incremental_mapping(
            db, img_dir, out, options=_incremental_options(num_threads, seed, min_inliers)
        )
    return recs


def _largest_result(recs: dict, s: int) -> SfMResult:
    """The reconstruction with the most registered images as an SfMResult: OpenCV w2c per posed image and its
    observations, COLMAP pixels (``upsample`` ``s``, centres at +0.5) mapped back to the given images' pixels."""
    rec = max(recs.values(), key=lambda r: r.num_reg_images())
    res = SfMResult({}, {}, rec.num_points3D(), rec.num_reg_images())
    for img in rec.images.values():
        if not img.has_pose:
            continue
        n = img.name[:-4]
        T = np.eye(4)
        T[:3, :4] = np.asarray(img.cam_from_world().matrix())
        res.w2c[n] = T
        uv, xyz = [], []
        for p2 in img.points2D:
            if p2.has_point3D():
                uv.append((np.asarray(p2.xy) / s) - 0.5)
                xyz.append(rec.points3D[p2.point3D_id].xyz)
        res.points[n] = (np.asarray(uv).reshape(-1, 2), np.asarray(xyz).reshape(-1, 3))
    return res


def extract_and_match(
    images: dict,
    intrinsics,
    root,
    ignore_masks: dict | None = None,
    *,
    upsample: int,
    num_threads: int,
    max_features: int,
) -> tuple[Path, Path]:
    """Write ``images`` ({name: RGB}) as ``root/images/<name>.png`` (``upsample``-times enlarged) with their
    ignore-masks, extract SIFT features (one PINHOLE COLMAP camera per distinct ``intrinsics`` — OpenCV (fx, fy,
    cx, cy) of the given images, or one shared tuple — held as given) and match every pair exhaustively.
    Returns (database path, image folder); COLMAP pixel coordinates in it are ``(u + 0.5) · upsample``."""
    pycolmap = import_pycolmap()

    root = Path(root)
    img_dir, mask_dir = root / "images", root / "masks"
    img_dir.mkdir(parents=True, exist_ok=True)
    mask_dir.mkdir(parents=True, exist_ok=True)
    names = sorted(images)
    if not isinstance(intrinsics, dict):
        intrinsics = {n: intrinsics for n in names}
    s = int(upsample)
    for n in names:
        _write_image_and_mask(images[n], (ignore_masks or {}).get(n), n, img_dir, mask_dir, s)
    db = root / "database.db"
    if db.exists():
        db.unlink()
    # one COLMAP camera per distinct intrinsics; COLMAP's pixel centres are at +0.5
    groups: dict[tuple, list[str]] = {}
    for n in names:
        groups.setdefault(tuple(float(v) for v in intrinsics[n]), []).append(n)
    for (fx, fy, cx, cy), members in groups.items():
        pycolmap.extract_features(
            db,
            img_dir,
            image_names=[f"{n}.png" for n in members],
            camera_mode=pycolmap.CameraMode.SINGLE,
            reader_options=_reader_options((fx, fy, cx, cy), s, mask_dir),
            extraction_options=_extraction_options(num_threads, s, max_features),
            device=pycolmap.Device.cpu,
        )
    mo = pycolmap.FeatureMatchingOptions()
    mo.num_threads = num_threads
    mo.use_gpu = False
    pycolmap.match_exhaustive(db, matching_options=mo, device=pycolmap.Device.cpu)
    return db, img_dir


def _write_image_and_mask(im, m, n: str, img_dir: Path, mask_dir: Path, s: int) -> None:
    """Write RGB image ``n`` ``s``-times enlarged (cubic) as ``img_dir/<n>.png`` and its COLMAP keep-mask (255 =
    use, 0 = the ignore-mask ``m`` dilated by 5×5, enlarged nearest) as ``mask_dir/<n>.png.png``."""
    if s > 1:
        im = cv2.resize(im, None, fx=s, fy=s, interpolation=cv2.INTER_CUBIC)
    cv2.imwrite(str(img_dir / f"{n}.png"), im[:, :, ::-1])
    keep = np.ones(im.shape[:2], np.uint8) * 255
    if m is not None:
        mm = cv2.dilate(np.asarray(m, np.uint8), np.ones((5, 5), np.uint8)) > 0
        if s > 1:
            mm = cv2.resize(mm.astype(np.uint8), None, fx=s, fy=s, interpolation=cv2.INTER_NEAREST) > 0
        keep[mm] = 0
    cv2.imwrite(str(mask_dir / f"{n}.png.png"), keep)  # COLMAP: <mask_path>/<image name>.png, 0 = ignore


def _reader_options(fxfycxcy: tuple, s: int, mask_dir: Path):
    """COLMAP image-reader options: one PINHOLE camera with the OpenCV intrinsics enlarged ``s`` times and
    shifted to COLMAP's +0.5 pixel centres, ignore-masks from ``mask_dir``."""
    pycolmap = import_pycolmap()

    fx, fy, cx, cy = fxfycxcy
    ro = pycolmap.ImageReaderOptions()
    ro.camera_model = "PINHOLE"
    ro.camera_params = f"{fx * s},{fy * s},{(cx + 0.5) * s},{(cy + 0.5) * s}"
    ro.mask_path = str(mask_dir)
    return ro


def _extraction_options(num_threads: int, s: int, max_features: int):
    """COLMAP SIFT extraction options: CPU, at most ``max_features`` features, a low peak threshold."""
    pycolmap = import_pycolmap()

    eo = pycolmap.FeatureExtractionOptions()
    eo.num_threads = num_threads
    eo.use_gpu = False
    eo.max_image_size = max(4096, 128 * s)
    eo.sift.max_num_features = max_features
    eo.sift.peak_threshold = 0.004  # low-contrast small images: keep more features
    return eo


def _incremental_options(num_threads: int, seed: int, min_inliers: int):
    pycolmap = import_pycolmap()

    po = pycolmap.IncrementalPipelineOptions()
    po.num_threads = num_threads
    # known intrinsics: fixed in bundle adjustment and in every image registration (PnP)
    po.ba_refine_focal_length = False
    po.ba_refine_principal_point = False
    po.ba_refine_extra_params = False
    po.mapper.abs_pose_refine_focal_length = False
    po.mapper.abs_pose_refine_extra_params = False
    po.mapper.num_threads = num_threads
    # small images give tens, not hundreds, of inlier matches per pair: COLMAP's defaults (100 to start a model,
    # 30 to register an image) are tuned for megapixel photos
    po.mapper.init_min_num_inliers = min_inliers * 2
    po.mapper.abs_pose_min_num_inliers = min_inliers
    po.random_seed = seed
    po.mapper.random_seed = seed
    po.min_model_size = 3
    return po


def _global_options(num_threads: int, seed: int):
    pycolmap = import_pycolmap()

    go = pycolmap.GlobalPipelineOptions()
    go.num_threads = num_threads
    go.random_seed = seed
    m = go.mapper
    m.num_threads = num_threads
    m.random_seed = seed
    m.rotation_averaging.random_seed = seed
    m.global_positioning.random_seed = seed
    m.global_positioning.use_gpu = False
    m.bundle_adjustment.refine_focal_length = False  # known intrinsics
    m.bundle_adjustment.refine_principal_point = False
    m.bundle_adjustment.refine_extra_params = False
    m.bundle_adjustment.ceres.use_gpu = False
    m.bundle_adjustment.ceres.solver_options.num_threads = num_threads
    m.retriangulation.random_seed = seed
    return go


def scale_from_depth(res: SfMResult, depths: dict) -> float | None:
    """Metric scale of ``res`` from depth maps ({name: [H, W] metres, 0 = invalid}): the median over observations
    of GT z / reconstructed z at the observed pixels. None when no observation has depth."""
    ratios = []
    for n, d in depths.items():
        if n not in res.w2c or d is None:
            continue
        uv, xyz = res.points[n]
        if len(uv) == 0:
            continue
        T = res.w2c[n]
        z = xyz @ T[2, :3] + T[2, 3]
        c = np.round(uv).astype(int)
        ok = (c[:, 0] >= 0) & (c[:, 0] < d.shape[1]) & (c[:, 1] >= 0) & (c[:, 1] < d.shape[0]) & (z > 0)
        dz = np.zeros(len(z))
        dz[ok] = d[c[ok, 1], c[ok, 0]]
        ok &= dz > 0
        ratios.extend((dz[ok] / z[ok]).tolist())
    return float(np.median(ratios)) if ratios else None


def scale_w2c(w2c: np.ndarray, s: float) -> np.ndarray:
    """The same camera in a world scaled by ``s`` (x' = s x)."""
    out = w2c.copy()
    out[:3, 3] *= s
    return out

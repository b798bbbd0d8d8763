"""A scene from an existing reconstruction of the walk-around (posed reference images: a COLMAP model or a nerfstudio
``transforms.json``, read by :mod:`drops_core.datasets.colmap` / :mod:`drops_core.datasets.nerfstudio`) plus a
video of the object moving, registered into that reconstruction (:mod:`drops_core.datasets.register`).

The reference images become the pre-scan with their poses unchanged; lens distortion the scene format cannot hold
(OpenCV ``k1, k2, p1, p2[, k3..k6]``) is removed by undistorting the image onto a pinhole with the same K. The
video's pinhole is the reference camera of the video's size (the one most reference images use), or ``--focal``.
Masks: ``masks_dir`` holds one per image (``<image name>.png`` or ``<image stem>.png``; a video file's frames are
named ``00000``, ``00001``, …), or the first video frame's ``mask`` / ``box`` is propagated through the video.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from drops_core import bounds
from drops_core.cameras import Camera
from drops_core.datasets.common import SceneBuilder
from drops_core.errors import InputError

log = logging.getLogger("drops")


@dataclass
class RefImage:
    """One posed reference image: ``camera`` is the OpenCV pinhole (``w2c`` in the source world) of the image after
    undistortion; ``dist`` the OpenCV distortion coefficients of the file on disk (None: already a pinhole)."""

    name: str
    path: Path
    camera: Camera
    dist: np.ndarray | None = None


def undistort(img: np.ndarray, camera: Camera, dist, nearest: bool = False) -> np.ndarray:
    """``img`` taken by ``camera``'s K with OpenCV distortion ``dist`` → the same view through the pinhole K."""
    if dist is None:
        return img
    m1, m2 = cv2.initUndistortRectifyMap(
        camera.K, np.asarray(dist, np.float64), None, camera.K, (camera.width, camera.height), cv2.CV_32FC1
    )
    return cv2.remap(img, m1, m2, cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def read_rgb(path: Path, what: str) -> np.ndarray:
    im = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if im is None:
        raise InputError(f"{path}: {what} cannot be read as an image")
    return im[:, :, ::-1].copy()


def load_reference(ref: RefImage) -> np.ndarray:
    """The reference image [H, W, 3] uint8 RGB, undistorted; its size must match the camera's."""
    im = read_rgb(ref.path, f"image '{ref.name}'")
    if im.shape[:2] != (ref.camera.height, ref.camera.width):
        raise InputError(
            f"{ref.path} is {im.shape[1]}×{im.shape[0]}, its camera says {ref.camera.width}×{ref.camera.height}"
        )
    return undistort(im, ref.camera, ref.dist)


def read_mask_for(masks_dir: Path, name: str) -> np.ndarray:
    """The mask of image ``name`` in ``masks_dir``: ``<name>.png``, else ``<name without extension>.png``, else the
    same with the file name only; >127 (or >0 for 0/1 masks) = object."""
    stems = dict.fromkeys([name, str(Path(name).with_suffix("")), Path(name).name, Path(name).stem])
    for cand in (masks_dir / f"{s}.png" for s in stems):
        if cand.is_file():
            m = cv2.imread(str(cand), cv2.IMREAD_GRAYSCALE)
            if m is None:
                raise InputError(f"{cand}: cannot be read as a mask image")
            return m > (127 if m.max() > 1 else 0)
    raise InputError(
        f"--masks {masks_dir}: no mask for image '{name}' (expected {masks_dir / (name + '.png')} or "
        f"{masks_dir / (str(Path(name).with_suffix('')) + '.png')}); give one per pre-scan image and "
        f"video frame, or use --mask/--box for the video only"
    )


def read_video(video) -> tuple[list[np.ndarray], list[str], float | None]:
    """Frames of a video file or frame folder → (RGB frames, names for the masks folder, fps or None)."""
    from drops_core.datasets.video import read_frames, read_image_folder

    if Path(video).is_dir():
        frames, files = read_image_folder(video)
        return frames, [f.name for f in files], None
    frames, fps = read_frames(video)
    return frames, [f"{t:05d}" for t in range(len(frames))], fps


def video_intrinsics(refs: list[RefImage], width: int, height: int, focal: float | None):
    """(fx, fy, cx, cy, dist) of the video: ``focal`` with the image centre, else the reference camera of the
    video's size used by the most reference images."""
    if focal is not None:
        return float(focal), float(focal), (width - 1) / 2.0, (height - 1) / 2.0, None
    counts: dict[tuple, int] = {}
    for r in refs:
        c = r.camera
        if (c.width, c.height) == (width, height):
            key = (c.fx, c.fy, c.cx, c.cy, None if r.dist is None else tuple(np.asarray(r.dist).tolist()))
            counts[key] = counts.get(key, 0) + 1
    if not counts:
        sizes = sorted({(r.camera.width, r.camera.height) for r in refs})
        raise InputError(
            f"the video is {width}×{height} but no camera of the model has that size (sizes: "
            f"{', '.join(f'{w}×{h}' for w, h in sizes)}); pass --focal PX for the video's pinhole"
        )
    fx, fy, cx, cy, dist = max(counts, key=counts.get)
    return fx, fy, cx, cy, None if dist is None else np.asarray(dist)


def undistort_mask(mask: np.ndarray, camera: Camera, dist) -> np.ndarray:
    """A [H, W] bool mask of a distorted image → the mask of the undistorted image."""
    return undistort(np.asarray(mask, np.uint8), camera, dist, nearest=True) > 0


def video_masks(frames, names, masks_dir, mask, box, camera: Camera, dist):
    """[T, H, W] bool masks of the (undistorted) video ``frames``: from ``masks_dir`` (masks of the files as given),
    or the first frame's ``mask`` / ``box`` propagated by optical flow + GrabCut; None without any."""
    from drops_core.datasets.video import _first_mask

    if masks_dir is not None:
        return np.stack([undistort_mask(read_mask_for(Path(masks_dir), n), camera, dist) for n in names])
    first = _first_mask(frames[0], mask, box)
    if first is None:
        log.warning(
            "no --masks/--mask/--box: no video masks, and the moving object is not masked out when "
            "registering the video"
        )
        return None
    if mask is not None:  # the mask file is of the frame as given
        first = undistort_mask(first, camera, dist)
    from drops_core.preprocess.masks import propagate_masks

    return propagate_masks(frames, first)[0] > 0.5


def _check_mask_options(masks_dir, mask, box):
    if sum(x is not None for x in (masks_dir, mask, box)) > 1:
        raise InputError("give one of --masks DIR, --mask FIRST.png or --box X0,Y0,X1,Y1")
    if masks_dir is not None and not Path(masks_dir).is_dir():
        raise InputError(f"--masks {masks_dir}: not a folder")


def load_video(video, refs: list[RefImage], focal, masks_dir, mask, box):
    """(undistorted frames, masks or None, video Camera with identity pose, fps or None, whether undistorted)."""
    raw, names, fps = read_video(video)
    H, W = raw[0].shape[:2]
    if any(f.shape[:2] != (H, W) for f in raw):
        raise InputError(f"{video}: frames differ in size (one camera for the whole video)")
    fx, fy, cx, cy, dist = video_intrinsics(refs, W, H, focal)
    cam = Camera(fx, fy, cx, cy, np.eye(4), W, H)
    frames = [undistort(f, cam, dist) for f in raw]
    return frames, video_masks(frames, names, masks_dir, mask, box, cam, dist), cam, fps, dist is not None


def _registered(refs, pre, frames, vmasks, cam: Camera, min_inliers, threads, upsample):
    from drops_core.datasets.register import register_video

    reg = register_video(
        {f"ref_{i:04d}": r.camera for i, r in enumerate(refs)},
        {f"ref_{i:04d}": im for i, im in enumerate(pre)},
        frames,
        (cam.fx, cam.fy, cam.cx, cam.cy),
        None if vmasks is None else dict(enumerate(vmasks)),
        min_inliers=min_inliers,
        threads=threads,
        upsample=upsample,
    )
    if reg.failed:
        f = reg.failed
        raise InputError(
            f"video frame(s) {f[:10]}{' ...' if len(f) > 10 else ''} of {len(frames)} did not register "
            f"against the reconstruction (fewer than {min_inliers} 2D-3D inliers); the video must see "
            f"static parts of the walk-around: mask the moving object out (--masks/--mask/--box), "
            f"check the video's --focal, or try --upsample 2 for small images"
        )
    return reg


def _scaled(cam: Camera, w2c, s: float) -> Camera:
    T = np.asarray(w2c, dtype=np.float64).copy()
    T[:3, 3] *= s
    return Camera(cam.fx, cam.fy, cam.cx, cam.cy, T, cam.width, cam.height)


def _check_numbers(focal, scale, fps) -> None:
    """--focal (pixels), --scale (metres per unit) and --fps, when given, are finite and within
    :mod:`drops_core.bounds` (the focal length is checked against the video's size once it is known)."""
    for value, rng, flag in (
        (focal, bounds.POSITIVE, "--focal"),
        (scale, bounds.SCALE, "--scale"),
        (fps, bounds.FPS, "--fps"),
    ):
        if value is not None:
            bounds.check_number(value, rng, flag)


def prepare_posed(
    refs: list[RefImage],
    video,
    out,
    masks_dir=None,
    mask=None,
    box=None,
    focal=None,
    scale=None,
    fps=None,
    name=None,
    threads: int = 2,
    upsample: int = 1,
    min_inliers: int = 15,
    meta: dict | None = None,
) -> Path:
    """Write the scene ``out`` (pre-scan = ``refs``, video registered into their world, translations times
    ``scale`` when given); returns its path. Nothing is written when any step fails."""
    _check_mask_options(masks_dir, mask, box)
    _check_numbers(focal, scale, fps)
    if not refs:
        raise InputError("the reconstruction has no posed images")
    pre = [load_reference(r) for r in refs]
    if masks_dir is None:
        log.warning(
            "no --masks DIR: the pre-scan has no object masks, which prescan_3dgs needs (the masks stage "
            "can only key out a plain background); pass --masks DIR for `drops run`"
        )
    pre_masks = (
        [None] * len(refs)
        if masks_dir is None
        else [undistort_mask(read_mask_for(Path(masks_dir), r.name), r.camera, r.dist) for r in refs]
    )
    frames, vmasks, vcam, video_fps, vdist = load_video(video, refs, focal, masks_dir, mask, box)
    reg = _registered(refs, pre, frames, vmasks, vcam, min_inliers, threads, upsample)
    s = 1.0 if scale is None else float(scale)
    with SceneBuilder(out) as b:
        for v, (r, im, m) in enumerate(zip(refs, pre, pre_masks)):
            b.add("prescan", 0, v, _scaled(r.camera, r.camera.w2c, s), rgb=im, mask=m)
        for t, im in enumerate(frames):
            b.add("video", t, 0, _scaled(vcam, reg.w2c[t], s), rgb=im, mask=None if vmasks is None else vmasks[t])
        gen = dict(
            meta or {},
            video=str(video),
            prescan_images=len(refs),
            video_frames=len(frames),
            video_intrinsics="--focal" if focal is not None else "model camera",
            undistorted=any(r.dist is not None for r in refs) or vdist,
            registration={"points3d": reg.num_points3d, "min_inliers": min(reg.inliers.values())},
            scale=s,
            similarity="user scale" if scale is not None else "unknown",
            masks="folder"
            if masks_dir is not None
            else ("first-frame mask" if mask is not None else "first-frame box" if box is not None else None),
        )
        return b.finish(
            name or Path(out).name, fps or video_fps or 30.0, len(frames), None, extra_meta={"generator": gen}
        )

"""A casual capture → scene format v1: a walk around the static object (the pre-scan), then the object moving in
front of the camera (the video). Cameras by COLMAP (``drops_core.preprocess.sfm``, the moving object masked out),
video masks by flow propagation + GrabCut (``drops_core.preprocess.masks``) from a first-frame mask or box.

Inputs: ``video`` is a video file (anything OpenCV decodes) or a folder of frames (PNG/JPEG, sorted by name). The
pre-scan is either ``prescan`` (a folder of images) or the frames before ``split_frame``. All images must share one
size and one pinhole: ``focal`` in pixels (default 1.2 · max(W, H), a guess: pass the real one), principal point at
the image centre ((W − 1)/2, (H − 1)/2, OpenCV). The SfM world is defined up to a similarity: ``scale`` (metres per
SfM unit, e.g. from a known length) fixes it; otherwise scene.json records ``similarity: unknown``.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import cv2
import numpy as np

from drops_core.cameras import Camera
from drops_core.datasets.common import SceneBuilder
from drops_core.errors import InputError

log = logging.getLogger("drops")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def _natural(p: Path):
    """Sort key: the name with its digit runs compared as numbers (frame2 < frame10)."""
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.name)]


def read_image_folder(folder) -> tuple[list[np.ndarray], list[Path]]:
    """Images of a folder, sorted by name (natural order) → ([H, W, 3] uint8 RGB list, paths)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"image folder not found: {folder}")
    files = sorted((f for f in folder.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES), key=_natural)
    if not files:
        raise InputError(f"{folder}: no PNG/JPEG images")
    out = []
    for f in files:
        im = cv2.imread(str(f), cv2.IMREAD_COLOR)
        if im is None:
            raise InputError(f"{f}: cannot be decoded as an image")
        out.append(im[:, :, ::-1].copy())
    return out, files


def read_frames(path, every: int = 1) -> tuple[list[np.ndarray], float | None]:
    """Frames of a video file or frame folder, keeping every ``every``-th → ([H, W, 3] uint8 RGB list, fps of the
    kept frames or None when unknown)."""
    path = Path(path)
    if path.is_dir():
        frames, _ = read_image_folder(path)
        return frames[::every], None
    if not path.is_file():
        raise InputError(f"video not found: {path}")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise InputError(
            f"{path}: OpenCV cannot open this video (convert it to MP4/H.264 or extract frames into a folder)"
        )
    fps = cap.get(cv2.CAP_PROP_FPS) or None
    frames, i = [], 0
    while True:
        ok, im = cap.read()
        if not ok:
            break
        if i % every == 0:
            frames.append(im[:, :, ::-1].copy())
        i += 1
    cap.release()
    if not frames:
        raise InputError(f"{path}: no frames could be decoded")
    return frames, None if fps is None else fps / every


def colmap_cameras(images: dict, intrinsics: tuple, ignore: dict, threads: int = 2, upsample: int = 1) -> dict:
    """Default camera provider: pycolmap SfM → {name: w2c [4, 4]} (reconstruction frame) for registered images."""
    from drops_core.preprocess.sfm import run_sfm

    return run_sfm(images, intrinsics, ignore, upsample=upsample, num_threads=threads).w2c


def _first_mask(frame0: np.ndarray, mask, box) -> np.ndarray | None:
    """Frame 0's object mask [H, W] bool: the ``mask`` image (> 127, or > 0 for a 0/1 mask), GrabCut inside
    ``box`` (x0, y0, x1, y1), or None when neither is given."""
    from drops_core.preprocess.masks import mask_from_box

    if mask is not None:
        m = cv2.imread(str(mask), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise InputError(f"--mask {mask}: cannot be read as an image")
        if m.shape != frame0.shape[:2]:
            raise InputError(
                f"--mask {mask} is {m.shape[1]}×{m.shape[0]}, the video is {frame0.shape[1]}×{frame0.shape[0]}"
            )
        return m > (127 if m.max() > 1 else 0)
    if box is not None:
        x0, y0, x1, y1 = box
        if not (0 <= x0 < x1 <= frame0.shape[1] and 0 <= y0 < y1 <= frame0.shape[0]):
            raise InputError(
                f"--box {box}: expected x0,y0,x1,y1 inside the {frame0.shape[1]}×{frame0.shape[0]} "
                f"image with x0 < x1, y0 < y1"
            )
        return mask_from_box(frame0, box)
    return None


def prepare_video(
    video,
    out,
    prescan=None,
    split_frame: int | None = None,
    focal: float | None = None,
    mask=None,
    box=None,
    every: int = 1,
    fps: float | None = None,
    scale: float | None = None,
    name: str | None = None,
    threads: int = 2,
    upsample: int = 1,
    camera_provider=None,
) -> Path:
    """Write the scene folder ``out`` from a casual capture; returns its path.

    ``camera_provider(images {name: RGB}, (fx, fy, cx, cy), ignore {name: [H, W] bool}) -> {name: w2c}`` replaces
    COLMAP (tests inject known cameras); names are ``prescan_<i:04d>`` and ``video_<t:04d>``."""
    frames, video_fps = read_frames(video, every=max(1, int(every)))
    pre, dyn = _split_capture(frames, prescan, split_frame)
    H, W = _common_size(pre, dyn)
    focal, intr = _intrinsics(focal, W, H)
    first, masks = _video_masks(dyn, mask, box)
    provider = camera_provider or (lambda im, k, ig: colmap_cameras(im, k, ig, threads=threads, upsample=upsample))
    w2c, kept = _register(pre, dyn, masks, intr, provider)
    cam = _camera_maker(w2c, intr, scale, W, H)

    with SceneBuilder(out) as b:
        for v, i in enumerate(kept):
            b.add("prescan", 0, v, cam(f"prescan_{i:04d}"), rgb=pre[i])
        for t, im in enumerate(dyn):
            b.add("video", t, 0, cam(f"video_{t:04d}"), rgb=im, mask=None if masks is None else masks[t])
        return b.finish(
            name or Path(out).name,
            fps or video_fps or 30.0,
            len(dyn),
            None,
            extra_meta={
                "generator": {
                    "tool": "drops prepare video",
                    "source": str(video),
                    "prescan": None if prescan is None else str(prescan),
                    "split_frame": split_frame,
                    "focal_px": float(focal),
                    "cameras": "injected" if camera_provider else "colmap",
                    "similarity": "user scale" if scale is not None else "unknown",
                    "masks": "flow+grabcut from first-frame " + ("mask" if mask is not None else "box")
                    if first is not None
                    else None,
                    "prescan_dropped": len(pre) - len(kept),
                }
            },
        )


def _intrinsics(focal: float | None, W: int, H: int) -> tuple[float, tuple]:
    """(focal, (fx, fy, cx, cy)): the given ``focal`` in pixels or a logged guess of 1.2 · max(W, H), principal
    point at the image centre."""
    if focal is None:
        focal = 1.2 * max(W, H)
        log.warning("video: no --focal given, guessing %.1f px (1.2 · max(W, H)); SfM holds it fixed", focal)
    return focal, (float(focal), float(focal), (W - 1) / 2.0, (H - 1) / 2.0)


def _video_masks(dyn: list, mask, box) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(frame 0's mask from ``mask`` / ``box`` or None, the video masks [T, H, W] bool propagated from it or None;
    without either a warning is logged)."""
    first = _first_mask(dyn[0], mask, box)
    masks = None
    if first is not None:
        from drops_core.preprocess.masks import propagate_masks

        masks = propagate_masks(dyn, first)[0] > 0.5  # [T, H, W] bool
    else:
        log.warning("video: no --mask/--box: no video masks, and SfM cannot mask out the moving object")
    return first, masks


def _camera_maker(w2c: dict, intr: tuple, scale: float | None, W: int, H: int):
    """``cam(name)``: the Camera (``intr``, W×H) of image ``name``, its w2c translation times ``scale`` if given."""

    def cam(key):
        T = np.asarray(w2c[key], dtype=np.float64).copy()
        if scale is not None:
            T[:3, 3] *= float(scale)
        return Camera(*intr, T, W, H)

    return cam


def _split_capture(frames: list, prescan, split_frame: int | None) -> tuple[list, list]:
    """(pre-scan images, video frames): the ``prescan`` folder and all of ``frames``, or ``frames`` cut at
    ``split_frame``; exactly one of the two must be given."""
    if prescan is not None and split_frame is not None:
        raise InputError("give either --prescan DIR or --split-frame N, not both")
    if prescan is not None:
        pre, _ = read_image_folder(prescan)
        return pre, frames
    if split_frame is not None:
        if not 0 < split_frame < len(frames) - 1:
            raise InputError(f"--split-frame {split_frame}: must be within 1..{len(frames) - 2} ({len(frames)} frames)")
        return frames[:split_frame], frames[split_frame:]
    raise InputError(
        "a casual capture needs its static walk-around: pass --prescan DIR (images) or "
        "--split-frame N (the first N frames of the video)"
    )


def _common_size(pre: list, dyn: list) -> tuple[int, int]:
    """(H, W) shared by every pre-scan image and video frame (one camera for all), else InputError."""
    H, W = dyn[0].shape[:2]
    for i, im in enumerate(pre + dyn):
        if im.shape[:2] != (H, W):
            what = f"pre-scan image {i}" if i < len(pre) else f"video frame {i - len(pre)}"
            raise InputError(f"{what} is {im.shape[1]}×{im.shape[0]}, expected {W}×{H} (one camera for all)")
    return H, W


def _register(pre: list, dyn: list, masks, intr: tuple, provider) -> tuple[dict, list[int]]:
    """Cameras for every image from ``provider`` (the video masks are ignored by SfM) → ({name: w2c}, indices of
    the registered pre-scan images). Every video frame and at least one pre-scan image must be registered."""
    images = {f"prescan_{i:04d}": im for i, im in enumerate(pre)}
    images.update({f"video_{t:04d}": im for t, im in enumerate(dyn)})
    ignore = {} if masks is None else {f"video_{t:04d}": m for t, m in enumerate(masks)}
    w2c = provider(images, intr, ignore)
    missing = [t for t in range(len(dyn)) if f"video_{t:04d}" not in w2c]
    if missing:
        raise InputError(
            f"structure from motion did not register video frame(s) {missing[:10]}"
            f"{' ...' if len(missing) > 10 else ''} of {len(dyn)}; try a sharper / slower capture, "
            f"the real --focal, --upsample 2 for small images, or --box so the moving object is "
            f"masked out"
        )
    kept = [i for i in range(len(pre)) if f"prescan_{i:04d}" in w2c]
    if not kept:
        raise InputError(
            "structure from motion registered no pre-scan image; the walk-around must overlap the "
            "video's view of the static scene"
        )
    if len(kept) < len(pre):
        log.warning("video: %d of %d pre-scan images not registered by SfM, dropped", len(pre) - len(kept), len(pre))
    return w2c, kept

"""Panoptic Studio in the Dynamic3DGaussians layout → scene format v1.

Source layout (one sequence folder)::

    train_meta.json   # {"w": W, "h": H, "k": [T][C] 3×3, "w2c": [T][C] 4×4 (OpenCV world-to-camera),
                      #  "fn": [T][C] "<cam>/<t:06d>.jpg", optional "cam_id": [T][C]}
    ims/<cam>/<t:06d>.jpg
    seg/<cam>/<t:06d>.png   # optional object masks (0/1 or 0/255)

Scene: pre-scan = every camera at the first selected frame; video = camera ``video_cam`` over the selected frames;
test = every other camera at every selected frame. ``k`` and ``w2c`` are used as given (OpenCV pinhole, metres).
An optional TAP-Vid-3D npz (tracks in the video camera's frame) becomes gt_tracks.parquet in world coordinates.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from drops_core.cameras import Camera
from drops_core.datasets.common import SceneBuilder, parse_frames, track_columns
from drops_core.errors import InputError

FPS = 30.0


def load_meta(root: Path) -> dict:
    """train_meta.json with its shape checked; errors name the file and the key."""
    path = root / "train_meta.json"
    if not path.is_file():
        raise InputError(
            f"{path} not found: a Panoptic sequence in the Dynamic3DGaussians layout has "
            f"train_meta.json, ims/<cam>/<t:06d>.jpg and seg/<cam>/<t:06d>.png"
        )
    try:
        md = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: not valid JSON ({e})") from None
    for key in ("w", "h", "k", "w2c", "fn"):
        if key not in md:
            raise InputError(f"{path}: missing key '{key}' (expected w, h, k[t][c], w2c[t][c], fn[t][c])")
    T = len(md["fn"])
    if T == 0 or len(md["k"]) != T or len(md["w2c"]) != T:
        raise InputError(
            f"{path}: k, w2c and fn must have the same number of frames (got {len(md['k'])}, {len(md['w2c'])}, {T})"
        )
    for t in range(T):
        if not (len(md["k"][t]) == len(md["w2c"][t]) == len(md["fn"][t])):
            raise InputError(f"{path}: frame {t}: k, w2c and fn list different numbers of cameras")
    return md


def camera_ids(md: dict, t: int) -> list[str]:
    """Camera ids of frame ``t``: ``cam_id[t]`` when present, else the folder of each ``fn[t][c]``."""
    if "cam_id" in md:
        return [str(c) for c in md["cam_id"][t]]
    return [str(Path(f).parent) for f in md["fn"][t]]


def _camera(md: dict, t: int, c: int) -> Camera:
    K = np.asarray(md["k"][t][c], dtype=np.float64).reshape(3, 3)
    w2c = np.asarray(md["w2c"][t][c], dtype=np.float64).reshape(4, 4)
    return Camera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], w2c, int(md["w"]), int(md["h"]))


def read_seg(path: Path) -> np.ndarray | None:
    """A Dynamic3DGaussians seg PNG → [H, W] bool (0/1 or 0/255 encodings); None when the file is absent."""
    if not path.is_file():
        return None
    m = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if m is None:
        raise InputError(f"{path}: cannot be decoded as a PNG mask")
    if m.ndim == 3:
        m = m[:, :, 0]
    return m > (127 if m.max() > 1 else 0)


def prepare_panoptic(
    src, out, video_cam, frames: str | None = None, tapvid3d=None, name: str | None = None, fps: float = FPS
) -> Path:
    """Convert one sequence folder ``src`` into the scene folder ``out``; returns its path."""
    src, out = Path(src), Path(out)
    md = load_meta(src)
    sel = parse_frames(frames, len(md["fn"]))
    ids0 = camera_ids(md, sel.start)
    video_cam = str(video_cam)
    if video_cam not in ids0:
        raise InputError(
            f"--video-cam {video_cam}: no such camera in {src / 'train_meta.json'} (cameras: {', '.join(ids0)})"
        )

    video_w2c = []
    with SceneBuilder(out) as b:
        t0 = sel.start
        for c in range(len(ids0)):
            b.add("prescan", 0, c, _camera(md, t0, c), image_file=_image(src, md, t0, c), mask=_seg(src, md, t0, c))
        for f, t in enumerate(sel):
            _add_frame(b, src, md, f, t, video_cam, video_w2c)
        gt = None if tapvid3d is None else _gt_tracks(tapvid3d, sel, len(md["fn"]), video_w2c)
        test_ids = [c for c in ids0 if c != video_cam]
        return b.finish(
            name or out.name,
            fps,
            len(sel),
            None,
            gt_tracks=gt,
            extra_meta={
                "generator": {
                    "tool": "drops prepare panoptic",
                    "source": str(src),
                    "video_cam": video_cam,
                    "prescan_cams": ids0,
                    "test_cams": test_ids,
                    "frames": [sel.start, sel.stop],
                    "tapvid3d": None if tapvid3d is None else str(tapvid3d),
                }
            },
        )


def _image(src: Path, md: dict, t: int, c: int) -> Path:
    """The image file of camera ``c`` at frame ``t`` (``ims/<fn[t][c]>``); InputError when it is missing."""
    p = src / "ims" / md["fn"][t][c]
    if not p.is_file():
        raise InputError(f"{p} not found (train_meta.json fn[{t}][{c}] = {md['fn'][t][c]!r})")
    return p


def _seg(src: Path, md: dict, t: int, c: int) -> np.ndarray | None:
    """The object mask of camera ``c`` at frame ``t`` (``seg/<fn[t][c]>`` as .png), None when absent."""
    return read_seg(src / "seg" / str(Path(md["fn"][t][c]).with_suffix(".png")))


def _add_frame(b: SceneBuilder, src: Path, md: dict, f: int, t: int, video_cam: str, video_w2c: list) -> None:
    """Add frame ``t`` (scene frame ``f``) to ``b``: camera ``video_cam`` as the video row (its w2c appended to
    ``video_w2c``), every other camera as a test view (numbered in order)."""
    ids = camera_ids(md, t)
    if video_cam not in ids:
        raise InputError(f"{src / 'train_meta.json'}: camera {video_cam} is missing at frame {t}")
    test_view = 0
    for c, cid in enumerate(ids):
        cam = _camera(md, t, c)
        if cid == video_cam:
            b.add("video", f, 0, cam, image_file=_image(src, md, t, c), mask=_seg(src, md, t, c))
            video_w2c.append(cam.w2c)
        else:
            b.add("test", f, test_view, cam, image_file=_image(src, md, t, c), mask=_seg(src, md, t, c))
            test_view += 1


def _gt_tracks(tapvid3d, sel: range, num_frames: int, video_w2c: list):
    """The TAP-Vid-3D npz ``tapvid3d``'s tracks for the frames ``sel`` (of ``num_frames``) as gt_tracks columns in
    world coordinates (via the video cameras' w2c)."""
    from drops_core.datasets.tapvid3d import load_tapvid3d, select_frames, tapvid3d_gt_tracks

    data = select_frames(load_tapvid3d(tapvid3d), sel, num_frames, tapvid3d)
    xyz, vis = tapvid3d_gt_tracks(data, np.stack(video_w2c))
    return track_columns(xyz, vis)

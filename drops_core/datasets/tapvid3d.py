"""TAP-Vid-3D ground-truth tracks → scene-format ``gt_tracks`` (world coordinates).

A TAP-Vid-3D ``.npz`` holds ``queries_xyt`` [N, 3] (pixel x, y and query frame t), ``tracks_XYZ`` [T, N, 3]
(metres, in the OpenCV frame of the video camera at each frame), ``visibility`` [T, N] bool and ``fx_fy_cx_cy`` [4]
(the video camera's intrinsics). World points are ``X_w = Rᵀ (X_c − t)`` with ``[R | t]`` the video camera's
world-to-camera at that frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drops_core.errors import InputError

REQUIRED_KEYS = ("queries_xyt", "tracks_XYZ", "visibility")


def load_tapvid3d(path) -> dict:
    """Read a TAP-Vid-3D npz → {queries_xyt [N, 3], tracks_XYZ [T, N, 3], visibility [T, N] bool,
    fx_fy_cx_cy [4] or None}; errors name the file and the missing key."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"TAP-Vid-3D file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: not a readable .npz ({e})") from None
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise InputError(
            f"{path}: missing key(s) {', '.join(missing)} (a TAP-Vid-3D npz has queries_xyt, "
            f"tracks_XYZ, visibility, fx_fy_cx_cy); found {', '.join(sorted(data)) or 'nothing'}"
        )
    xyz = np.asarray(data["tracks_XYZ"], dtype=np.float64)
    vis = np.asarray(data["visibility"]).astype(bool)
    if xyz.ndim != 3 or xyz.shape[2] != 3 or vis.shape != xyz.shape[:2]:
        raise InputError(f"{path}: tracks_XYZ must be [T, N, 3] and visibility [T, N], got {xyz.shape} and {vis.shape}")
    intr = data.get("fx_fy_cx_cy")
    return {
        "queries_xyt": np.asarray(data["queries_xyt"], dtype=np.float64),
        "tracks_XYZ": xyz,
        "visibility": vis,
        "fx_fy_cx_cy": None if intr is None else np.asarray(intr, dtype=np.float64),
    }


def camera_to_world(xyz_cam: np.ndarray, w2c: np.ndarray) -> np.ndarray:
    """Camera-frame points [T, N, 3] with per-frame world-to-camera [T, 4, 4] (or one [4, 4]) → world [T, N, 3]."""
    w2c = np.broadcast_to(np.asarray(w2c, dtype=np.float64), (len(xyz_cam), 4, 4))
    R, t = w2c[:, :3, :3], w2c[:, :3, 3]
    return np.einsum("tji,tnj->tni", R, xyz_cam - t[:, None, :])


def world_to_camera(xyz_world: np.ndarray, w2c: np.ndarray) -> np.ndarray:
    """Inverse of :func:`camera_to_world`: world [T, N, 3] → camera-frame [T, N, 3]."""
    w2c = np.broadcast_to(np.asarray(w2c, dtype=np.float64), (len(xyz_world), 4, 4))
    return np.einsum("tij,tnj->tni", w2c[:, :3, :3], xyz_world) + w2c[:, None, :3, 3]


def select_frames(data: dict, frames: range, total: int, path) -> dict:
    """Cut the tracks to the scene's frames: a file covering the whole sequence (``total`` frames) is sliced to
    ``frames``; a file already covering exactly ``len(frames)`` frames is used as is."""
    T = data["tracks_XYZ"].shape[0]
    if T == total and len(frames) != total:
        idx = np.asarray(list(frames))
        out = dict(data, tracks_XYZ=data["tracks_XYZ"][idx], visibility=data["visibility"][idx])
        q = data["queries_xyt"].copy()
        q[:, 2] -= frames.start
        return dict(out, queries_xyt=q)
    if T == len(frames):
        return data
    raise InputError(
        f"{path}: tracks_XYZ has {T} frames, but the scene has {len(frames)} (of {total}); pass "
        f"--frames matching the TAP-Vid-3D clip"
    )


def tapvid3d_gt_tracks(data: dict, video_w2c: np.ndarray):
    """World tracks [T, N, 3] and visibility [T, N] from loaded TAP-Vid-3D ``data`` and the video camera's
    world-to-camera per frame [T, 4, 4]. Non-finite camera-frame points stay NaN (missing)."""
    xyz = data["tracks_XYZ"]
    if len(video_w2c) != len(xyz):
        raise InputError(f"TAP-Vid-3D tracks cover {len(xyz)} frames but the video has {len(video_w2c)}")
    return camera_to_world(xyz, video_w2c), data["visibility"]


def write_tapvid3d(path, queries_xyt, tracks_xyz, visibility, fx_fy_cx_cy, **extra) -> Path:
    """Write a TAP-Vid-3D npz (the layout :func:`load_tapvid3d` reads): ``queries_xyt`` [N, 3], ``tracks_XYZ``
    [T, N, 3] in the video camera's frame, metres, ``visibility`` [T, N] bool, ``fx_fy_cx_cy`` [4] (float32 as
    the benchmark's files); ``extra`` arrays are stored alongside under their own names."""
    path = Path(path)
    xyz = np.asarray(tracks_xyz, dtype=np.float32)
    vis = np.asarray(visibility, dtype=bool)
    q = np.asarray(queries_xyt, dtype=np.float32).reshape(-1, 3)
    if xyz.ndim != 3 or xyz.shape[2] != 3 or vis.shape != xyz.shape[:2] or len(q) != xyz.shape[1]:
        raise InputError(
            f"{path}: tracks_XYZ must be [T, N, 3], visibility [T, N], queries_xyt [N, 3]; got "
            f"{xyz.shape}, {vis.shape}, {q.shape}"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:  # np.savez would append .npz to a name without it
        np.savez_compressed(
            f,
            queries_xyt=q,
            tracks_XYZ=xyz,
            visibility=vis,
            fx_fy_cx_cy=np.asarray(fx_fy_cx_cy, dtype=np.float32).reshape(4),
            **extra,
        )
    return path

"""The viewer's scene content as plain arrays (no viser here, so it is testable on its own): splats at a frame,
track polylines with a tail, and camera frustum poses."""

from __future__ import annotations

import numpy as np

from drops_core.cameras import Camera
from drops_core.quaternion import quat_to_matrix_numpy


def covariances(quats: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """[N, 4] orientations, [N, 3] standard deviations → [N, 3, 3] world covariances R diag(s²) Rᵀ."""
    R = quat_to_matrix_numpy(quats)
    return np.einsum("nij,nj,nkj->nik", R, np.asarray(scales, np.float64) ** 2, R)


def splats(model, frame: int | None) -> dict:
    """Arguments of viser's ``add_gaussian_splats`` for the model posed at ``frame`` (None: the canonical model):
    centers [N, 3], covariances [N, 3, 3], rgbs [N, 3], opacities [N, 1]."""
    c = model.canonical
    if frame is None:
        means, quats = c.means, c.quats
    else:
        means, quats = model.means[frame], model.quats[frame]
    return {
        "centers": means.numpy().astype(np.float32),
        "covariances": covariances(quats.numpy(), c.scales.numpy()).astype(np.float32),
        "rgbs": c.colors.numpy().astype(np.float32),
        "opacities": c.opacities.numpy().astype(np.float32)[:, None],
    }


def track_paths(model, num: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The fitted 3D tracks of ``num`` Gaussians spread over the object (farthest-point sample at frame 0):
    (paths [T, M, 3], colours [M, 3] uint8, by canonical position as in tracks.png)."""
    from drops_core.viz.tracks_viz import select_tracks, track_colours

    idx = select_tracks(model, max(1, int(num)), seed=seed)
    paths = model.means[:, idx].numpy().astype(np.float64)
    return paths, track_colours(paths[0])


def gt_track_subset(gt: np.ndarray, num: int) -> np.ndarray:
    """[T, K, 3] GT tracks → at most ``num`` of them, evenly spaced over the track ids."""
    keep = np.unique(np.linspace(0, gt.shape[1] - 1, min(int(num), gt.shape[1])).round().astype(int))
    return gt[:, keep]


def tail_segments(paths: np.ndarray, colours: np.ndarray, frame: int, tail: int) -> tuple[np.ndarray, np.ndarray]:
    """Polylines of ``paths`` [T, M, 3] over frames max(0, frame - tail) .. frame as line segments: (points
    [S, 2, 3], colours [S, 2, 3] uint8). Segments with a missing (NaN) end are left out."""
    frame = int(np.clip(frame, 0, paths.shape[0] - 1))
    start = max(0, frame - max(0, int(tail)))
    a, b = paths[start:frame], paths[start + 1 : frame + 1]  # [L, M, 3] each
    seg = np.stack([a, b], 2).reshape(-1, 2, 3)  # frame-major: segment (l, m)
    col = np.broadcast_to(np.asarray(colours, np.uint8)[None, :, None, :], (a.shape[0], a.shape[1], 2, 3))
    col = col.reshape(-1, 2, 3)
    ok = np.isfinite(seg).all(axis=(1, 2))
    return seg[ok].astype(np.float32), np.ascontiguousarray(col[ok])


def frustum(camera: Camera) -> dict:
    """Pose and shape of a camera for viser's ``add_camera_frustum`` (OpenCV axes, as viser's): fov (vertical,
    radians), aspect (W / H), wxyz (camera-to-world rotation), position (camera centre)."""
    from viser.transforms import SO3

    c2w = camera.c2w
    fov = 2.0 * np.arctan2(camera.height / 2.0, camera.fy)
    return {
        "fov": float(fov),
        "aspect": camera.width / camera.height,
        "wxyz": SO3.from_matrix(c2w[:3, :3]).wxyz,
        "position": c2w[:3, 3].copy(),
    }


def cameras_at(rows, split: str, frame: int) -> list:
    """The ``split`` cameras shown at ``frame``: that frame's rows, else (static cameras listed once, or the
    pre-scan at frame 0) the rows of the nearest frame that has any."""
    rows = [r for r in rows if r.split == split]
    if not rows:
        return []
    frames = np.unique([r.frame for r in rows])
    f = int(frames[np.abs(frames - frame).argmin()])
    return [r for r in rows if r.frame == f]


def scene_extent(model) -> tuple[np.ndarray, float]:
    """(centre [3], radius) of the Gaussian centres over all frames: sizes frustums, lines and the start view."""
    m = model.means.numpy().reshape(-1, 3)
    lo, hi = np.percentile(m, 1, axis=0), np.percentile(m, 99, axis=0)
    return (lo + hi) / 2, float(max(np.linalg.norm(hi - lo) / 2, 1e-3))


def start_view(rows, centre: np.ndarray, radius: float, fov_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """(camera position, look-at) of the viewer's start view: from the direction of the video camera at frame 0
    (else +x), raised by 30°, far enough back that the object (``radius``) fills 2/3 of the view's height."""
    horiz = np.array([1.0, 0.0, 0.0])
    video = cameras_at(rows, "video", 0)
    if video:
        d = video[0].camera.center - centre
        if np.linalg.norm(d[:2]) > 1e-6 * max(np.linalg.norm(d), 1e-12):
            horiz = np.array([d[0], d[1], 0.0]) / np.linalg.norm(d[:2])
    e = np.radians(30.0)
    direction = np.cos(e) * horiz + np.array([0.0, 0.0, np.sin(e)])
    distance = 1.5 * radius / np.tan(np.radians(fov_deg) / 2)
    return centre + distance * direction, np.asarray(centre, np.float64)

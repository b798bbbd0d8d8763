"""Orbit cameras: a full 360° circle around the object centre while time advances (one frame per camera).

The up axis is minus the mean image-down axis (camera y) of the reference cameras (the test views, else the
video); the centre is the fg-weighted mean of the Gaussians at frame 0; the radius is the median distance of the
reference cameras to the centre and the elevation their median elevation above the plane ⟂ up. Intrinsics are the
first reference camera's. OpenCV cameras, world-to-camera 4×4, metres.
"""

from __future__ import annotations

import numpy as np

from drops_core.cameras import Camera, look_at


def object_centre(model, frame: int = 0, fg_threshold: float = 0.5) -> np.ndarray:
    """[3] mean position of the foreground Gaussians at ``frame`` (all of them if none is foreground)."""
    m = model.means[frame].detach().cpu().numpy().astype(np.float64)
    fg = model.canonical.fg.detach().cpu().numpy() >= fg_threshold
    return (m[fg] if fg.any() else m).mean(0)


def orbit_cameras(reference: list[Camera], centre, num: int, start_angle: float | None = None) -> list[Camera]:
    """``num`` cameras evenly spaced on a 360° circle (see the module docstring)."""
    centre = np.asarray(centre, np.float64)
    c2ws = [np.linalg.inv(c.w2c) for c in reference]
    up = -np.mean([c[:3, 1] for c in c2ws], 0)
    up /= np.linalg.norm(up)
    offs = np.array([c[:3, 3] - centre for c in c2ws])  # [R, 3]
    dist = np.linalg.norm(offs, axis=1)
    radius = float(np.median(dist))
    elev = float(np.median(np.arcsin(np.clip(offs @ up / np.maximum(dist, 1e-12), -1, 1))))
    # horizontal basis: e1 towards the first reference camera, e2 = up × e1
    h = offs[0] - (offs[0] @ up) * up
    if np.linalg.norm(h) < 1e-9:
        h = np.cross(up, [1.0, 0, 0]) if abs(up[0]) < 0.9 else np.cross(up, [0, 1.0, 0])
    e1 = h / np.linalg.norm(h)
    e2 = np.cross(up, e1)
    a0 = 0.0 if start_angle is None else float(start_angle)
    ref = reference[0]
    cams = []
    for i in range(num):
        a = a0 + 2 * np.pi * i / num
        eye = centre + radius * (np.cos(elev) * (np.cos(a) * e1 + np.sin(a) * e2) + np.sin(elev) * up)
        cams.append(Camera(ref.fx, ref.fy, ref.cx, ref.cy, look_at(eye, centre, up), ref.width, ref.height))
    return cams


def orbit_frames(num_cameras: int, num_frames: int) -> list[int]:
    """The model frame shown by each orbit camera: time runs 0 → T-1 over the full circle."""
    if num_cameras <= 1:
        return [0] * num_cameras
    return [int(round(i * (num_frames - 1) / (num_cameras - 1))) for i in range(num_cameras)]


def reference_cameras(scene) -> list[Camera]:
    views = scene.split("test") or scene.split("video") or scene.views
    return [v.camera for v in views]


def render_orbit(model, scene, num: int | None, background, backend: str, progress=None):
    """RGB frames [H, W, 3] float32 of the orbit video: ``num`` cameras (None: max(2 × the model's frames, 60)),
    camera i at model frame ``orbit_frames(...)[i]``, over ``background`` (None: the scene's, else white)."""
    from drops_core.novel_view import render_model

    num = int(num or max(2 * model.num_frames, 60))
    cams = orbit_cameras(reference_cameras(scene), object_centre(model), num)
    frames = orbit_frames(num, model.num_frames)
    bg = background if background is not None else (scene.background or (1.0, 1.0, 1.0))
    it = range(num) if progress is None else progress(range(num), total=num, desc="orbit")
    return [render_model(model, cams[i], frames[i], background=bg, backend=backend).rgb for i in it]

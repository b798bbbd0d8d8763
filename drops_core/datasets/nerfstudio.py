"""A nerfstudio / instant-ngp ``transforms.json`` of the walk-around → posed reference images for
:func:`drops_core.datasets.posed.prepare_posed`.

``frames[i].transform_matrix`` is the OpenGL camera-to-world (x right, y up, looking down −z); drops' cameras are
OpenCV world-to-camera (y down, looking down +z): ``w2c = inv(c2w · diag(1, −1, −1, 1))``. Intrinsics ``fl_x, fl_y,
cx, cy, w, h`` (and ``k1, k2, k3, p1, p2`` of the OPENCV model) are read per frame, else from the top level;
``camera_angle_x`` / ``camera_angle_y`` (Blender / instant-ngp) stand in for a missing focal length and the image
centre for a missing principal point. nerfstudio, like COLMAP, puts the centre of the top-left pixel at (0.5, 0.5):
principal points move by −0.5. ``file_path`` is relative to the JSON's folder (a missing extension is tried as
.png / .jpg / .jpeg).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np

from drops_core import bounds
from drops_core.cameras import Camera
from drops_core.datasets.posed import RefImage
from drops_core.errors import InputError

GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])
PINHOLE_MODELS = ("OPENCV", "PINHOLE", "SIMPLE_PINHOLE", "PERSPECTIVE")


def w2c_from_c2w_gl(c2w) -> np.ndarray:
    """OpenGL camera-to-world [3|4, 4] → OpenCV world-to-camera [4, 4]."""
    T = np.eye(4)
    T[:3, :4] = np.asarray(c2w, dtype=np.float64).reshape(-1, 4)[:3]
    return np.linalg.inv(T @ GL_TO_CV)


def c2w_gl_from_w2c(w2c) -> np.ndarray:
    """Inverse of :func:`w2c_from_c2w_gl` (for writing a transforms.json)."""
    return np.linalg.inv(np.asarray(w2c, dtype=np.float64)) @ GL_TO_CV


def _image_path(root: Path, file_path: str) -> Path:
    p = root / file_path
    if p.is_file():
        return p
    for ext in (".png", ".jpg", ".jpeg"):
        if p.with_name(p.name + ext).is_file():
            return p.with_name(p.name + ext)
    raise InputError(f"image {file_path!r} of the transforms.json not found (looked for {p})")


def _size(key, path: Path, where: str) -> tuple[int, int]:
    w, h = key("w"), key("h")
    if w is None or h is None:
        im = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if im is None:
            raise InputError(f"{path}: cannot be read as an image")
        h, w = im.shape[:2]
    fix = "the image size in pixels"
    return tuple(int(bounds.to_number(v, bounds.IMAGE_SIDE, f"{where}: '{k}'", fix)) for k, v in (("w", w), ("h", h)))


# camera_angle_x / _y: a full field of view in radians, strictly between 0 and π (a pinhole's is below 180°)
_ANGLE = bounds.Range(0.0, math.pi, lo_open=True, why="the field of view in radians, 0 < angle < π")


def _number(key, name: str, rng: bounds.Range, where: str):
    """``key(name)`` as a float within ``rng`` (None when absent), else InputError naming the key and the file."""
    v = key(name)
    return None if v is None else float(bounds.to_number(v, rng, f"{where}: '{name}'"))


def _focal(key, w: int, h: int, where: str) -> tuple[float, float]:
    """(fx, fy) from fl_x / fl_y, else camera_angle_x / _y; each a physical focal length for the image."""
    fx, fy = _number(key, "fl_x", bounds.FINITE, where), _number(key, "fl_y", bounds.FINITE, where)
    ax, ay = _number(key, "camera_angle_x", _ANGLE, where), _number(key, "camera_angle_y", _ANGLE, where)
    if fx is None and ax is not None:
        fx = 0.5 * w / math.tan(0.5 * ax)
    if fy is None and ay is not None:
        fy = 0.5 * h / math.tan(0.5 * ay)
    fx, fy = (fy if fx is None else fx), (fx if fy is None else fy)
    if fx is None:
        raise InputError(f"{where}: no focal length (fl_x / fl_y or camera_angle_x)")
    for name, f in (("fl_x", fx), ("fl_y", fy)):
        problem = bounds.focal_problem(f, w, h)
        if problem is not None:
            raise InputError(f"{where}: focal length {name} {problem}")
    return fx, fy


def _intrinsics(key, w: int, h: int, where: str):
    """(fx, fy, cx, cy) OpenCV and the distortion (or None) of one frame; ``key(k)`` looks per frame, then shared.
    Every number is checked against :mod:`drops_core.bounds` (a string, NaN or an unphysical value is an
    InputError naming the key)."""
    model = str(key("camera_model") or "OPENCV").upper()
    if model not in PINHOLE_MODELS:
        raise InputError(
            f"{where}: camera_model {model} cannot be represented by drops (supported: OPENCV, "
            f"PINHOLE); undistort the images first"
        )
    fx, fy = _focal(key, w, h, where)
    cx, cy = _number(key, "cx", bounds.FINITE, where), _number(key, "cy", bounds.FINITE, where)
    cx = w / 2.0 if cx is None else cx
    cy = h / 2.0 if cy is None else cy
    for name, c, size in (("cx", cx - 0.5, w), ("cy", cy - 0.5, h)):
        problem = bounds.principal_point_problem(c, size, max(w, h))
        if problem is not None:
            raise InputError(f"{where}: '{name}' {problem}")
    if (_number(key, "k4", bounds.FINITE, where) or 0.0) != 0.0:
        raise InputError(f"{where}: k4 is set (a fisheye / 8th-order radial model drops cannot represent)")
    k1, k2, k3, p1, p2 = (_number(key, k, bounds.SCALAR, where) or 0.0 for k in ("k1", "k2", "k3", "p1", "p2"))
    dist = np.array([k1, k2, p1, p2, k3])
    return (float(fx), float(fy), cx - 0.5, cy - 0.5), (dist if np.any(dist != 0) else None)


def _c2w(value, where: str) -> np.ndarray:
    """A frame's transform_matrix as a finite [4, 4] or [3, 4] with its translation within
    :data:`drops_core.bounds.MAX_COORDINATE`, else InputError."""
    try:
        c2w = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        got = repr(value)[:60]
        raise InputError(f"{where}: transform_matrix must be a 4×4 (or 3×4) list of numbers, got {got}") from None
    if c2w.shape not in ((4, 4), (3, 4)) or not np.all(np.isfinite(c2w)):
        raise InputError(f"{where}: transform_matrix must be a finite 4×4 (or 3×4), got shape {c2w.shape}")
    t = float(np.abs(c2w[:3, 3]).max())
    if t > bounds.MAX_COORDINATE:
        raise InputError(
            f"{where}: transform_matrix translation {t:g} is beyond ±{bounds.MAX_COORDINATE:g} scene units "
            "(metres); rescale or re-centre the poses"
        )
    return c2w


def read_transforms(path) -> list[RefImage]:
    """The frames of a transforms.json as posed reference images, in file order."""
    path = Path(path)
    try:
        meta = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise InputError(f"{path}: not a readable JSON file ({e})") from None
    frames = meta.get("frames") if isinstance(meta, dict) else None
    if not frames or not isinstance(frames, list) or not all(isinstance(fr, dict) for fr in frames):
        raise InputError(
            f"{path}: no 'frames' list (a nerfstudio transforms.json has frames with file_path and transform_matrix)"
        )
    refs = []
    for i, fr in enumerate(frames):
        where = f"{path} frame {i}"
        if not isinstance(fr.get("file_path"), str) or "transform_matrix" not in fr:
            raise InputError(f"{where}: needs file_path (a string) and transform_matrix")
        key = lambda k, fr=fr: fr.get(k, meta.get(k))  # noqa: E731  (per frame, else shared)
        img = _image_path(path.parent, fr["file_path"])
        w, h = _size(key, img, where)
        (fx, fy, cx, cy), dist = _intrinsics(key, w, h, where)
        c2w = _c2w(fr["transform_matrix"], where)
        refs.append(RefImage(str(fr["file_path"]), img, Camera(fx, fy, cx, cy, w2c_from_c2w_gl(c2w), w, h), dist))
    return refs


def prepare_nerfstudio(transforms, video, out, **kw) -> Path:
    """``drops prepare nerfstudio``: the transforms.json frames as the pre-scan, ``video`` registered into them."""
    from drops_core.datasets.posed import prepare_posed

    refs = read_transforms(transforms)
    meta = {"tool": "drops prepare nerfstudio", "source": str(transforms)}
    return prepare_posed(refs, video, out, meta=meta, **kw)


def write_transforms(path, views, shared: bool = True) -> Path:
    """Write posed pinholes ``views`` [(file_path relative to the JSON, Camera)] as a transforms.json: intrinsics at
    the top level when ``shared`` (all views must then have the same), else per frame. The inverse of
    :func:`read_transforms` (principal points move by +0.5)."""

    def intr(c: Camera) -> dict:
        return {
            "fl_x": float(c.fx),
            "fl_y": float(c.fy),
            "cx": float(c.cx) + 0.5,
            "cy": float(c.cy) + 0.5,
            "w": int(c.width),
            "h": int(c.height),
        }

    frames = [{"file_path": str(f), "transform_matrix": c2w_gl_from_w2c(c.w2c).tolist()} for f, c in views]
    meta: dict = {"camera_model": "OPENCV"}
    if shared:
        first = intr(views[0][1])
        if any(intr(c) != first for _, c in views):
            raise InputError("write_transforms(shared=True): the views have different intrinsics")
        meta.update(first)
    else:
        for fr, (_, c) in zip(frames, views):
            fr.update(intr(c))
    meta["frames"] = frames
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(meta, indent=2) + "\n")
    return path

"""A COLMAP model of the walk-around (``cameras``/``images``/``points3D`` as ``.bin`` or ``.txt``, read with
pycolmap) → posed reference images for :func:`drops_core.datasets.posed.prepare_posed`.

Camera models: SIMPLE_PINHOLE and PINHOLE are used as they are; SIMPLE_RADIAL, RADIAL, OPENCV and FULL_OPENCV
are undistorted onto a pinhole with the same focal length and principal point; fisheye and the other models are
refused (undistort them with ``colmap image_undistorter`` first). COLMAP puts the centre of the top-left pixel at
(0.5, 0.5), OpenCV (and drops) at (0, 0): principal points move by −0.5, as in :mod:`drops_core.preprocess.sfm`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drops_core.cameras import Camera
from drops_core.datasets.posed import RefImage
from drops_core.errors import InputError
from drops_core.preprocess.colmap_logs import import_pycolmap

# model → (fx, fy, cx, cy, OpenCV distortion) from COLMAP's params
_MODELS = {
    "SIMPLE_PINHOLE": lambda p: (p[0], p[0], p[1], p[2], []),
    "PINHOLE": lambda p: (p[0], p[1], p[2], p[3], []),
    "SIMPLE_RADIAL": lambda p: (p[0], p[0], p[1], p[2], [p[3], 0.0, 0.0, 0.0]),
    "RADIAL": lambda p: (p[0], p[0], p[1], p[2], [p[3], p[4], 0.0, 0.0]),
    "OPENCV": lambda p: (p[0], p[1], p[2], p[3], list(p[4:8])),
    "FULL_OPENCV": lambda p: (p[0], p[1], p[2], p[3], list(p[4:12])),  # k1 k2 p1 p2 k3 k4 k5 k6 (rational)
}
MODEL_FILES = ("cameras", "images", "points3D")


def opencv_camera(cam, w2c: np.ndarray) -> tuple[Camera, np.ndarray | None]:
    """A pycolmap camera + world-to-camera → (OpenCV pinhole Camera, distortion coefficients or None)."""
    name = cam.model.name
    if name not in _MODELS:
        raise InputError(
            f"COLMAP camera {cam.camera_id} uses the {name} model, which drops cannot represent "
            f"(supported: {', '.join(_MODELS)}); undistort the images first (`colmap "
            f"image_undistorter`) and pass the undistorted sparse model"
        )
    fx, fy, cx, cy, dist = _MODELS[name](np.asarray(cam.params, dtype=np.float64))
    dist = np.asarray(dist, dtype=np.float64)
    camera = Camera(float(fx), float(fy), float(cx) - 0.5, float(cy) - 0.5, w2c, int(cam.width), int(cam.height))
    return camera, (dist if np.any(dist != 0) else None)


def read_model(sparse_dir):
    """The pycolmap Reconstruction in ``sparse_dir``; errors name the missing files."""
    pycolmap = import_pycolmap()

    d = Path(sparse_dir)
    if not d.is_dir():
        raise InputError(f"COLMAP model folder not found: {d}")
    for ext in (".bin", ".txt"):
        if all((d / f"{f}{ext}").is_file() for f in MODEL_FILES):
            break
    else:
        raise InputError(
            f"{d}: not a COLMAP sparse model (needs cameras, images and points3D as .bin or .txt, e.g. sparse/0/)"
        )
    try:
        return pycolmap.Reconstruction(str(d))
    except Exception as e:  # pycolmap raises plain RuntimeError / ValueError on malformed files
        raise InputError(f"{d}: pycolmap cannot read this model ({str(e).splitlines()[0] if str(e) else e})") from None


def colmap_references(sparse_dir, images_dir) -> list[RefImage]:
    """Every registered image of the model, sorted by name, with its file under ``images_dir``."""
    rec = read_model(sparse_dir)
    images_dir = Path(images_dir)
    refs = []
    for img in sorted(rec.images.values(), key=lambda im: im.name):
        if not img.has_pose:
            continue
        T = np.eye(4)
        T[:3, :4] = np.asarray(img.cam_from_world().matrix())
        camera, dist = opencv_camera(rec.cameras[img.camera_id], T)
        path = images_dir / img.name
        if not path.is_file():
            raise InputError(f"image '{img.name}' of the COLMAP model is not in {images_dir} (expected {path})")
        refs.append(RefImage(img.name, path, camera, dist))
    if not refs:
        raise InputError(f"{sparse_dir}: the COLMAP model has no registered images")
    return refs


def prepare_colmap(sparse_dir, images_dir, video, out, **kw) -> Path:
    """``drops prepare colmap``: the model's images as the pre-scan, ``video`` registered into the model."""
    from drops_core.datasets.posed import prepare_posed

    refs = colmap_references(sparse_dir, images_dir)
    meta = {"tool": "drops prepare colmap", "source": str(sparse_dir), "images": str(images_dir)}
    return prepare_posed(refs, video, out, meta=meta, **kw)


def write_colmap_model(views, out_dir, binary: bool = True) -> Path:
    """Write posed pinholes ``views`` [(image name, Camera)] as a COLMAP sparse model (PINHOLE cameras, one per
    distinct intrinsics and size; no 3D points) with pycolmap → ``out_dir``. The inverse of
    :func:`colmap_references` for undistorted images (principal points move by +0.5)."""
    pycolmap = import_pycolmap()

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rec = pycolmap.Reconstruction()
    ids: dict[tuple, int] = {}
    for i, (name, c) in enumerate(views):
        key = (c.width, c.height, c.fx, c.fy, c.cx, c.cy)
        if key not in ids:
            ids[key] = len(ids) + 1
            rec.add_camera_with_trivial_rig(
                pycolmap.Camera(
                    model="PINHOLE",
                    width=int(c.width),
                    height=int(c.height),
                    camera_id=ids[key],
                    params=[float(c.fx), float(c.fy), float(c.cx) + 0.5, float(c.cy) + 0.5],
                )
            )
        T = np.asarray(c.w2c, dtype=np.float64)
        rec.add_image_with_trivial_frame(
            pycolmap.Image(name=str(name), camera_id=ids[key], image_id=i + 1),
            pycolmap.Rigid3d(pycolmap.Rotation3d(T[:3, :3]), T[:3, 3]),
        )
    rec.write_binary(str(out)) if binary else rec.write_text(str(out))
    return out

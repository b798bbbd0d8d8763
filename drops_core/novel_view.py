"""Render a fitted :class:`~drops_core.dynamic.DynamicModel` from arbitrary cameras (OpenCV pinholes, world-to-camera
4×4, metres), and read / render camera tables in the scene format (``cameras.parquet`` rows).

A camera table needs the columns ``frame``, ``fx``, ``fy``, ``cx``, ``cy``, ``w2c`` (16 floats, row-major), ``width``,
``height``; ``split`` and ``view`` are optional (default ``"render"`` and the row index); other columns are ignored.
Rows are checked before anything is rendered: ``split`` must be a safe slug (it names output files), intrinsics and
``w2c`` finite, sizes within the scene format's bounds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from drops_core.cameras import Camera
from drops_core.dynamic import DynamicModel
from drops_core.errors import InputError

CAMERA_COLUMNS = ("frame", "fx", "fy", "cx", "cy", "w2c", "width", "height")


@dataclass
class Render:
    rgb: np.ndarray  # [H, W, 3] float32, composited over ``background`` (premultiplied + (1 - alpha) · bg)
    alpha: np.ndarray  # [H, W] float32 in [0, 1]
    depth: np.ndarray  # [H, W] float32, alpha-normalised expected camera z in metres (0 where alpha = 0)


@dataclass(frozen=True)
class CameraRow:
    split: str
    view: int
    frame: int
    camera: Camera

    @property
    def stem(self) -> str:
        return f"{self.split}_{self.view:03d}_{self.frame:04d}"


def render_model(model: DynamicModel, camera: Camera, frame: int, background=None, backend: str = "auto") -> Render:
    """Render ``model`` posed at ``frame`` from ``camera``; ``background`` RGB in [0, 1] or None (black)."""
    if not 0 <= frame < model.num_frames:
        raise InputError(f"frame {frame} is outside the fitted model's frames 0..{model.num_frames - 1}")
    g = model.gaussians_at(int(frame))
    dev, dtype = g.means.device, g.means.dtype
    K = torch.as_tensor(camera.K, dtype=dtype, device=dev)
    w2c = torch.as_tensor(np.asarray(camera.w2c), dtype=dtype, device=dev)
    bg = None if background is None else torch.as_tensor(np.asarray(background, np.float64), dtype=dtype, device=dev)
    with torch.no_grad():
        out = rasterize(
            g.means,
            g.quats,
            g.scales,
            g.opacities,
            g.colors,
            K,
            w2c,
            camera.width,
            camera.height,
            background=bg,
            backend=backend,
        )
    f = lambda t: t[0].detach().float().cpu().numpy()  # noqa: E731
    return Render(
        rgb=np.clip(f(out.features), 0, 1), alpha=np.clip(f(out.alpha)[..., 0], 0, 1), depth=f(out.depth)[..., 0]
    )


def rasterize(*a, **kw):  # imported lazily so modules that only read cameras stay light
    from drops_core.render import rasterize as _r

    return _r(*a, **kw)


def read_camera_table(path) -> list[CameraRow]:
    """Scene-format camera rows (see the module docstring) → [CameraRow]."""
    from drops_core.io import read_table

    path = Path(path)
    if not path.is_file():
        raise InputError(f"camera table not found: {path}")
    rows = read_table(path).to_pylist()
    if not rows:
        raise InputError(f"camera table {path} has no rows")
    missing = [c for c in CAMERA_COLUMNS if c not in rows[0]]
    if missing:
        raise InputError(
            f"camera table {path} lacks column(s) {', '.join(missing)} (needs {', '.join(CAMERA_COLUMNS)})"
        )
    return [_camera_row(r, i, f"camera table {path} row {i}") for i, r in enumerate(rows)]


def _camera_row(r: dict, i: int, where: str) -> CameraRow:
    """One checked table row → CameraRow; InputError naming the row and the bad value otherwise."""
    from drops_core.bounds import MAX_IMAGE_SIDE
    from drops_core.scene.spec import SAFE_NAME_RULE, is_safe_name

    split = r.get("split") or "render"
    if not is_safe_name(split):
        raise InputError(f"{where}: split {ascii(split)} is not allowed in an output file name; use {SAFE_NAME_RULE}")
    try:
        w2c = np.asarray(r["w2c"], dtype=np.float64)
        fx, fy, cx, cy = (float(r[k]) for k in ("fx", "fy", "cx", "cy"))
        width, height, frame = int(r["width"]), int(r["height"]), int(r["frame"])
        view = i if r.get("view") is None else int(r["view"])
    except (TypeError, ValueError) as e:
        raise InputError(f"{where}: a null or non-numeric camera value ({e})") from e
    if w2c.size != 16:
        raise InputError(f"{where}: w2c has {w2c.size} values, expected 16 (row-major 4×4)")
    if not (all(math.isfinite(v) for v in (fx, fy, cx, cy)) and np.isfinite(w2c).all()):
        raise InputError(
            f"{where}: non-finite camera values (fx={fx}, fy={fy}, cx={cx}, cy={cy}, w2c finite: "
            f"{bool(np.isfinite(w2c).all())}); every intrinsic and w2c entry must be a finite number"
        )
    if fx <= 0 or fy <= 0:
        raise InputError(f"{where}: focal lengths fx={fx}, fy={fy} must be > 0 (pixels)")
    if not (0 < width <= MAX_IMAGE_SIDE and 0 < height <= MAX_IMAGE_SIDE) or frame < 0 or view < 0:
        raise InputError(
            f"{where}: width={width}, height={height} must be in 1..{MAX_IMAGE_SIDE} and frame={frame}, "
            f"view={view} >= 0"
        )
    cam = Camera(fx, fy, cx, cy, w2c.reshape(4, 4), width, height)
    return CameraRow(str(split), view, frame, cam)


def straight_rgba(r: Render) -> np.ndarray:
    """[H, W, 4] float32 straight (un-premultiplied) RGBA from a render made with a black background."""
    a = r.alpha[..., None]
    rgb = np.where(a > 1e-6, r.rgb / np.maximum(a, 1e-6), 0.0)
    return np.concatenate([np.clip(rgb, 0, 1), a], -1).astype(np.float32)


def render_camera_rows(
    model: DynamicModel, rows: list[CameraRow], out_dir, backend: str = "auto", progress=None
) -> list[Path]:
    """One RGBA PNG ``<split>_<view:03d>_<frame:04d>.png`` per row (straight alpha = rendered alpha) and the float32
    depth EXR ``<stem>_depth.exr`` beside it. Returns the PNG paths."""
    from drops_core.io import write_exr, write_png

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    it = rows if progress is None else progress(rows, total=len(rows), desc="render")
    for row in it:
        r = render_model(model, row.camera, row.frame, background=None, backend=backend)
        written.append(write_png(out_dir / f"{row.stem}.png", straight_rgba(r)))
        write_exr(out_dir / f"{row.stem}_depth.exr", r.depth.astype(np.float32))
    return written

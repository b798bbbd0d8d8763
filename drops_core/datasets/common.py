"""Shared plumbing of the dataset adapters: an atomic scene writer, GT-track columns and the paper's synthetic
camera protocol (pre-scan sphere, smooth video arc, 4 static test cameras).

Conventions: OpenCV pinholes (top-left pixel centre = (0, 0)), ``w2c`` world-to-camera 4×4, metres.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

from drops_core.cameras import Camera
from drops_core.errors import InputError, SceneValidationError
from drops_core.io import write_exr, write_png
from drops_core.scene.demo import _move_into_place, _prepare_destination, fibonacci_directions, orbit_w2c, sphere_w2c
from drops_core.scene.format import write_scene
from drops_core.scene.validate import validate_scene

# up axis of the source data → rotation taking source coordinates to a z-up frame (cameras are built z-up)
UP_ROTATIONS = {
    "z": np.eye(3),
    "y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),  # y up → z up
    "x": np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),  # x up → z up
}


class SceneBuilder:
    """Collects rows and files of a scene in a hidden temporary sibling of ``out``; :meth:`finish` writes the
    tables, validates the result and renames it into place (an interrupted adapter leaves no complete-looking
    scene). Use as a context manager so a failure removes the temporary folder."""

    def __init__(self, out):
        self.out = Path(out)
        self.tmp = _prepare_destination(self.out)
        self.rows: list[dict] = []

    def __enter__(self) -> SceneBuilder:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)

    def add(
        self,
        split: str,
        frame: int,
        view: int,
        camera: Camera,
        rgb=None,
        mask=None,
        depth=None,
        image_file=None,
        ext: str = "png",
    ) -> dict:
        """Add one row. ``rgb`` [H, W, 3] uint8 is written as PNG, or ``image_file`` (an existing PNG/JPEG) is
        hard-linked/copied; ``mask`` [H, W] bool → 8-bit PNG; ``depth`` [H, W] float metres → EXR."""
        stem = f"{split}/{{}}/f{frame:04d}_v{view:03d}"
        row = dict(
            split=split,
            frame=int(frame),
            view=int(view),
            mask=None,
            depth=None,
            width=int(camera.width),
            height=int(camera.height),
            fx=float(camera.fx),
            fy=float(camera.fy),
            cx=float(camera.cx),
            cy=float(camera.cy),
            w2c=np.asarray(camera.w2c, dtype=np.float64),
        )
        if image_file is not None:
            src = Path(image_file)
            rel = stem.format("rgb") + src.suffix.lower()
            link_or_copy(src, self.tmp / rel)
        else:
            rel = stem.format("rgb") + "." + ext
            write_png(self.tmp / rel, rgb)
        row["image"] = rel
        if mask is not None:
            row["mask"] = stem.format("mask") + ".png"
            write_png(self.tmp / row["mask"], np.asarray(mask, dtype=bool))
        if depth is not None:
            row["depth"] = stem.format("depth") + ".exr"
            write_exr(self.tmp / row["depth"], np.asarray(depth, dtype=np.float32))
        self.rows.append(row)
        return row

    def finish(
        self,
        name: str,
        fps: float,
        num_frames: int,
        background,
        gt_tracks: dict | None = None,
        extra_meta: dict | None = None,
    ) -> Path:
        """Write scene.json / cameras.parquet / gt_tracks.parquet, validate, move into place; returns the path."""
        write_scene(
            self.tmp,
            name=name,
            fps=fps,
            num_frames=num_frames,
            background=background,
            rows=self.rows,
            gt_tracks=gt_tracks,
            extra_meta=extra_meta,
        )
        problems = validate_scene(self.tmp)
        if problems:  # an adapter bug, never the user's data: say so
            raise SceneValidationError(self.out, [f"(adapter output) {p}" for p in problems])
        _move_into_place(self.tmp, self.out)
        return self.out


def bounding_sphere(points: np.ndarray) -> tuple[np.ndarray, float]:
    """(centre [3] = the middle of the bounding box of ``points`` [..., 3] (e.g. every frame's), radius = the
    farthest point from it)."""
    flat = points.reshape(-1, 3)
    lo, hi = flat.min(0), flat.max(0)
    centre = (lo + hi) / 2.0
    return centre, float(np.linalg.norm(flat - centre, axis=1).max())


def image_progress(progress: bool, desc: str):
    """A tqdm wrapper for :func:`render_layout`'s ``progress`` (counting images, labelled ``desc``), or None."""
    if not progress:
        return None
    from tqdm import tqdm

    return lambda it: tqdm(it, desc=desc, unit="img")


def link_or_copy(src: Path, dst: Path) -> None:
    """Hard-link ``src`` to ``dst`` (same file system), else copy it. Never a symlink (scenes must be
    self-contained)."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def track_columns(xyz: np.ndarray, visible: np.ndarray | None = None, ids=None) -> dict:
    """GT tracks [T, K, 3] world metres (NaN = missing) and visibility [T, K] → gt_tracks.parquet columns
    (long format, missing cells dropped)."""
    xyz = np.asarray(xyz, dtype=np.float64)
    T, K, _ = xyz.shape
    ids = np.arange(K) if ids is None else np.asarray(ids)
    frame, k = np.meshgrid(np.arange(T), np.arange(K), indexing="ij")
    ok = np.all(np.isfinite(xyz), axis=2)
    cols = {
        "track": ids[k[ok]].astype(np.int32).tolist(),
        "frame": frame[ok].astype(np.int32).tolist(),
        "x": xyz[..., 0][ok].tolist(),
        "y": xyz[..., 1][ok].tolist(),
        "z": xyz[..., 2][ok].tolist(),
    }
    if visible is not None:
        cols["visible"] = np.asarray(visible, dtype=bool)[ok].tolist()
    return cols


def square_intrinsics(res: int, fov_deg: float) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) pixels of a res×res pinhole with the given field of view (OpenCV pixel centres)."""
    f = (res / 2.0) / np.tan(np.deg2rad(fov_deg) / 2.0)
    c = (res - 1) / 2.0
    return f, f, c, c


def protocol_layout(
    centre,
    radius: float,
    res: int,
    frames: int,
    prescan_views: int = 150,
    fov_deg: float = 40.0,
    up: str = "z",
    video_arc_deg=(-30.0, 60.0),
    video_elevation_deg: float = 15.0,
    test_elevation_deg: float = 10.0,
    margin: float = 1.15,
):
    """The paper's synthetic camera protocol around an object of bounding-sphere (``centre`` [3], ``radius`` m)
    in the source frame whose up axis is ``up``: pre-scan = ``prescan_views`` Fibonacci-sphere cameras at frame
    0; video = one camera on a smooth eased arc (azimuth ``video_arc_deg``, fixed elevation) aimed at the centre;
    test = 4 static cameras, view 0 front (+x), 1 left (+y), 2 back, 3 right (azimuths in the z-up frame).
    All at the distance where the sphere fills the field of view with ``margin``.

    Returns [(split, frame, view, Camera)] in render order (frame-major)."""
    if up not in UP_ROTATIONS:
        raise InputError(f"up axis must be one of {sorted(UP_ROTATIONS)}, got {up!r}")
    A = np.eye(4)
    A[:3, :3] = UP_ROTATIONS[up]  # source → z-up
    c_up = A[:3, :3] @ np.asarray(centre, dtype=np.float64)
    dist = margin * float(radius) / np.sin(np.deg2rad(fov_deg) / 2.0)
    fx, fy, cx, cy = square_intrinsics(res, fov_deg)

    def cam(w2c_up):
        return Camera(fx, fy, cx, cy, w2c_up @ A, res, res)

    out = [("prescan", 0, v, cam(sphere_w2c(d, dist, c_up))) for v, d in enumerate(fibonacci_directions(prescan_views))]
    a0, a1 = video_arc_deg
    for t in range(frames):
        s = t / max(frames - 1, 1)
        s = 0.5 - 0.5 * np.cos(np.pi * s)
        out.append(("video", t, 0, cam(orbit_w2c(a0 + (a1 - a0) * s, video_elevation_deg, dist, c_up))))
        for v, az in enumerate((0.0, 90.0, 180.0, 270.0)):
            out.append(("test", t, v, cam(orbit_w2c(az, test_elevation_deg, dist, c_up))))
    return out


def parse_frames(spec: str | None, total: int) -> range:
    """A ``a:b`` frame range (Python slice semantics, b exclusive, either end optional) over ``total`` frames."""
    if spec is None or spec == "":
        return range(total)
    try:
        a, b = (spec.split(":") + [""])[:2] if ":" in spec else (spec, str(int(spec) + 1))
        r = range(*slice(int(a) if a else None, int(b) if b else None).indices(total))
    except ValueError:
        raise InputError(f"--frames {spec!r}: expected a:b (e.g. 0:50)") from None
    if len(r) == 0:
        raise InputError(f"--frames {spec!r} selects no frames (the sequence has {total})")
    return r


def render_layout(
    builder: SceneBuilder, renderer, layout, set_frame, tracks_at=None, background=(1.0, 1.0, 1.0), progress=None
):
    """Render every (split, frame, view, camera) of ``layout`` with a pybullet ``TinyRenderer`` into ``builder``
    (RGB with a uniform ``background``, object mask from the segmentation buffer, metric depth 0 off the object).

    ``set_frame(t)`` poses the object for frame ``t`` and returns its pybullet body ids; ``tracks_at(t)`` gives GT
    world points [K, 3] at frame ``t``, made visible in the video camera by :func:`track_visibility`.
    Returns (xyz [T, K, 3], visible [T, K]) of the video frames, or None without ``tracks_at``."""
    from drops_core.scene._pybullet import segmentation_body
    from drops_core.scene.demo import track_visibility

    bg = np.round(np.asarray(background, dtype=np.float64) * 255).astype(np.uint8)
    posed, bodies = None, []
    xyz, vis = {}, {}
    for split, t, view, cam in progress(layout) if progress else layout:
        if t != posed:
            bodies = list(set_frame(t))
            posed = t
        rgb, depth, seg = renderer.render(cam)
        mask = np.isin(segmentation_body(seg), bodies)  # [H, W] object only
        depth = np.where(mask, depth, 0.0).astype(np.float32)  # [H, W] metres, 0 = background
        rgb[seg < 0] = bg
        builder.add(split, t, view, cam, rgb=rgb, mask=mask, depth=depth)
        if split == "video" and tracks_at is not None:
            world = np.asarray(tracks_at(t), dtype=np.float64)
            xyz[t] = world
            vis[t] = track_visibility(world, cam, depth, mask)
    if tracks_at is None:
        return None
    frames = sorted(xyz)
    return np.stack([xyz[t] for t in frames]), np.stack([vis[t] for t in frames])

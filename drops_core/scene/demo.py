"""The built-in demo scene: a procedurally textured articulated creature rendered by pybullet's TinyRenderer.

``generate_demo`` writes a scene-format-v1 folder with a pre-scan (Fibonacci-sphere views of frame 0), a
monocular video (a camera arcing around the creature while it moves), 4 static test cameras over all frames,
GT masks and depth for every image, and GT 3D surface tracks. World frame: metres, z up, object near the origin.

The renderer is independent of our Gaussian rasteriser, so the demo is a fair test of the whole pipeline.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np
import trimesh
from tqdm import tqdm

from drops_core import bounds
from drops_core.cameras import Camera, look_at, project
from drops_core.errors import InputError
from drops_core.io import write_exr, write_png
from drops_core.scene._creature import PARTS, Creature, Motion, transform
from drops_core.scene._pybullet import TinyRenderer, p, segmentation_body
from drops_core.scene.format import write_scene

FPS = 30.0
FOV_DEG = 36.0  # horizontal = vertical field of view (square images)
CAMERA_DISTANCE = 2.1  # metres to the look-at target; the bounding sphere (r ≤ 0.57 m) stays in frame
TARGET = np.zeros(3)  # look-at point (torso centre at rest)
VIDEO_ARC_DEG = (-20.0, 90.0)  # video camera azimuth from start to end (0° = in front of the creature, +x)
VIDEO_ELEVATION_DEG = 15.0
TEST_ELEVATION_DEG = 10.0
TEST_AZIMUTHS = {"front": 0.0, "left": 90.0, "back": 180.0, "right": 270.0}  # view index = insertion order
PLAIN_BACKGROUND = (1.0, 1.0, 1.0)  # TinyRenderer's clear colour
NUM_TRACKS = 800
SUPERSAMPLE = 3  # colour is area-averaged over 3x3 samples per pixel (anti-aliased, like a real sensor)
ROOM_FLOOR_Z = -1.0  # textured variant: floor height, metres
ROOM_HALF_SIZE = 4.5  # textured variant: walls at x, y = ±4.5 m
ROOM_TOP_Z = 3.0
TEXTURED_MIN_ELEVATION_DEG = -15.0  # textured pre-scan stays above the floor


def intrinsics(res: int) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) in pixels for a res×res image (OpenCV: the top-left pixel centre is (0, 0))."""
    f = (res / 2.0) / np.tan(np.deg2rad(FOV_DEG) / 2.0)
    c = (res - 1) / 2.0
    return f, f, c, c


def orbit_w2c(azimuth_deg: float, elevation_deg: float, distance: float = CAMERA_DISTANCE, target=TARGET) -> np.ndarray:
    """World-to-camera 4×4 for a camera on a sphere around ``target`` (default TARGET), looking at it, image-up
    towards world +z."""
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    d = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return sphere_w2c(d, distance, target)


def sphere_w2c(direction: np.ndarray, distance: float = CAMERA_DISTANCE, target=TARGET) -> np.ndarray:
    """World-to-camera 4×4 for a camera at target + distance·direction looking at ``target`` (default TARGET).

    Image-up is the meridian tangent towards +z (``z − (z·d) d``), well defined everywhere except exactly at the
    poles, where any horizontal up is used; this keeps the roll continuous in azimuth."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    up = np.array([0.0, 0.0, 1.0]) - d[2] * d
    if np.linalg.norm(up) < 1e-6:
        up = np.array([1.0, 0.0, 0.0])
    target = np.asarray(target, dtype=np.float64)
    return look_at(target + distance * d, target, up / np.linalg.norm(up))


def fibonacci_directions(n: int, min_elevation_deg: float = -90.0) -> np.ndarray:
    """n unit vectors [n, 3] evenly spread (Fibonacci lattice) over the sphere cap above ``min_elevation_deg``."""
    z_min = np.sin(np.deg2rad(min_elevation_deg))
    i = np.arange(n) + 0.5
    z = 1.0 - i / n * (1.0 - z_min)
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def camera_layout(res: int, frames: int, prescan_views: int, background: str) -> list[tuple[str, int, int, Camera]]:
    """Every image of the scene as (split, frame, view, camera), in render order."""
    fx, fy, cx, cy = intrinsics(res)

    def cam(w2c):
        return Camera(fx, fy, cx, cy, w2c, res, res)

    min_el = TEXTURED_MIN_ELEVATION_DEG if background == "textured" else -90.0
    out = [("prescan", 0, v, cam(sphere_w2c(d))) for v, d in enumerate(fibonacci_directions(prescan_views, min_el))]
    a0, a1 = VIDEO_ARC_DEG
    for t in range(frames):
        s = t / max(frames - 1, 1)
        s = 0.5 - 0.5 * np.cos(np.pi * s)  # ease in/out: the camera starts and stops smoothly
        out.append(("video", t, 0, cam(orbit_w2c(a0 + (a1 - a0) * s, VIDEO_ELEVATION_DEG))))
        for v, az in enumerate(TEST_AZIMUTHS.values()):
            out.append(("test", t, v, cam(orbit_w2c(az, TEST_ELEVATION_DEG))))
    return out


def _seeds(seed: int) -> dict[str, np.random.Generator]:
    """Independent random streams per concern, so e.g. the motion does not change with the room texture."""
    names = ("texture", "motion", "tracks", "room")
    return {n: np.random.default_rng(s) for n, s in zip(names, np.random.SeedSequence(seed).spawn(len(names)))}


def demo_part_poses(seed: int, frames: int) -> np.ndarray:
    """Link-to-world poses of the creature's parts for every frame, [T, P, 4, 4] (pybullet forward kinematics).

    With :func:`demo_part_meshes` this is the demo's GT surface: part i at frame t is
    ``demo_part_meshes()[i]`` transformed by ``poses[t, i]``."""
    motion = Motion.sample(_seeds(seed)["motion"])
    with TinyRenderer() as r:
        creature = Creature(r.client)
        out = []
        for t in range(frames):
            creature.set_pose(*motion.at(t, frames))
            out.append(creature.part_poses())
    return np.stack(out)


def demo_part_meshes() -> list[trimesh.Trimesh]:
    """The creature's part meshes in their link frames (metres), index-aligned with the poses above."""
    return Creature.part_meshes()


def _dead_leaves(rng: np.random.Generator, size: int) -> np.ndarray:
    """Feature-rich but muted texture [size, size, 3] uint8: a dead-leaves image of overlapping random discs and
    rectangles in low-saturation tones, so the creature stays the most saturated thing in the image.

    Shape radii follow a power law from ~3 texels to an eighth of the texture and are drawn largest first, so fine,
    high-contrast detail (what structure from motion needs on small images) covers every part of the texture and
    the coarse shapes still give structure at a distance. Greys span nearly the full range; the tint is
    kept small so colour still separates the creature from the background (GrabCut from a box)."""
    base = rng.uniform(90, 170, 3)
    img = np.empty((size, size, 3), np.uint8)
    img[:] = base.astype(np.uint8)
    n = size * 6  # about two layers of shapes: fine detail everywhere, some coarse shapes show through
    r_min, r_max = max(2.0, size * 0.006), size * 0.12
    # density ∝ r^-3 (scale-invariant dead leaves), sampled by inverting the CDF on [r_min, r_max]
    u = rng.random(n)
    radii = 1.0 / np.sqrt(1.0 / r_min**2 - u * (1.0 / r_min**2 - 1.0 / r_max**2))
    for r in np.sort(radii)[::-1]:
        grey = rng.uniform(15, 240)
        col = tuple(int(c) for c in np.clip(grey + rng.normal(0.0, 8.0, 3), 0, 255))  # near-grey: GrabCut-able
        x, y = (int(v) for v in rng.integers(0, size, 2))
        r = int(round(r))
        if rng.random() < 0.5:
            cv2.circle(img, (x, y), r, col, -1, lineType=cv2.LINE_AA)
        else:
            a = rng.uniform(0.5, 2.0)
            box = ((float(x), float(y)), (2.0 * r * a, 2.0 * r / a), float(rng.uniform(0, 180)))
            cv2.fillConvexPoly(img, np.round(cv2.boxPoints(box)).astype(np.int32), col, lineType=cv2.LINE_AA)
    return img


def _grid_quad(corner, edge_u, edge_v, n: int = 8):
    """A planar quad tessellated n×n → (vertices [V, 3], faces [F, 3], uvs [V, 2]); front = edge_u × edge_v."""
    i, j = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1), indexing="ij")
    verts = np.asarray(corner) + i.reshape(-1, 1) * np.asarray(edge_u) + j.reshape(-1, 1) * np.asarray(edge_v)
    uvs = np.stack([i.reshape(-1), j.reshape(-1)], axis=1)
    faces = []
    for a in range(n):
        for b in range(n):
            k = a * (n + 1) + b
            faces += [(k, k + n + 1, k + 1), (k + 1, k + n + 1, k + n + 2)]
    return verts, np.asarray(faces), uvs


def _add_room(client: int, rng: np.random.Generator, texture_dir: Path) -> None:
    """Static textured floor, ceiling and four backdrop walls (inward-facing), for structure-from-motion features."""
    h, z0, z1 = ROOM_HALF_SIZE, ROOM_FLOOR_Z, ROOM_TOP_Z
    up = (0.0, 0.0, z1 - z0)
    quads = {  # name: (corner, edge u, edge v); the front side (edge u × edge v) faces into the room
        "floor": ((-h, -h, z0), (2 * h, 0.0, 0.0), (0.0, 2 * h, 0.0)),
        "wall_px": ((h, h, z0), (0.0, -2 * h, 0.0), up),
        "wall_nx": ((-h, -h, z0), (0.0, 2 * h, 0.0), up),
        "wall_py": ((-h, h, z0), (2 * h, 0.0, 0.0), up),
        "wall_ny": ((h, -h, z0), (-2 * h, 0.0, 0.0), up),
        "ceiling": ((-h, h, z1), (2 * h, 0.0, 0.0), (0.0, -2 * h, 0.0)),
    }
    for name, (corner, eu, ev) in quads.items():
        verts, faces, uvs = _grid_quad(corner, eu, ev)
        normal = np.cross(eu, ev)
        normal /= np.linalg.norm(normal)
        vs = p.createVisualShape(
            p.GEOM_MESH,
            vertices=verts.tolist(),
            indices=faces.reshape(-1).tolist(),
            normals=np.tile(normal, (len(verts), 1)).tolist(),
            uvs=uvs.tolist(),
            physicsClientId=client,
        )
        body = p.createMultiBody(
            baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=vs, physicsClientId=client
        )
        png = texture_dir / f"{name}.png"
        cv2.imwrite(str(png), _dead_leaves(rng, 512)[:, :, ::-1])
        tex = p.loadTexture(str(png), physicsClientId=client)
        p.changeVisualShape(
            body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], specularColor=[0, 0, 0], physicsClientId=client
        )


def _sample_tracks(rng: np.random.Generator, n: int):
    """Seeded surface points of the creature: (part index [n], link-frame points [n, 3])."""
    meshes = Creature.part_meshes()
    merged = trimesh.util.concatenate(meshes)
    part_of_face = np.concatenate([np.full(len(m.faces), i) for i, m in enumerate(meshes)])
    pts, face = trimesh.sample.sample_surface(merged, n, seed=int(rng.integers(2**31)))
    return part_of_face[face], np.asarray(pts, dtype=np.float64)


def track_visibility(points: np.ndarray, camera: Camera, depth: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Which world points [N, 3] are visible in ``camera``: in frame, on the mask, and within a depth tolerance of
    the rendered depth [H, W] (metres) at their nearest pixel. Tolerance: 2 pixel footprints, at least 1 cm."""
    uv, z = project(points, camera.K, camera.w2c)
    col = np.round(uv[:, 0]).astype(np.int64)
    row = np.round(uv[:, 1]).astype(np.int64)
    inside = (z > 0) & (col >= 0) & (col < camera.width) & (row >= 0) & (row < camera.height)
    vis = np.zeros(len(points), dtype=bool)
    r, c = row[inside], col[inside]
    tol = np.maximum(0.01, 2.0 * z[inside] / camera.fx)
    vis[inside] = mask[r, c] & (np.abs(depth[r, c] - z[inside]) < tol)
    return vis


def _prepare_destination(out: Path) -> Path:
    """A fresh temporary sibling folder of ``out``; refuses to later replace a non-scene folder."""
    if out.exists() and not (out / "scene.json").is_file() and any(out.iterdir()):
        raise InputError(f"{out} exists and is not a scene folder (no scene.json); choose another --out or remove it")
    out.parent.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))


def _move_into_place(tmp: Path, out: Path) -> None:
    """Atomically-ish replace ``out`` with ``tmp`` (an old scene is moved aside, then deleted)."""
    old = None
    if out.exists():
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        out.rename(old)
    tmp.rename(out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def generate_demo(
    out,
    res: int = 128,
    frames: int = 30,
    seed: int = 0,
    background: str = "plain",
    prescan_views: int = 64,
    progress: bool = True,
) -> Path:
    """Render the demo scene into ``out`` (replacing a previous scene there) and return its path.

    ``background``: "plain" (uniform white, scene.json background [1, 1, 1]) or "textured" (static textured
    floor and walls, background null; masks and depth still cover only the creature, depth is 0 elsewhere).
    Deterministic for a given (res, frames, seed, background, prescan_views)."""
    if background not in ("plain", "textured"):
        raise InputError(f"demo background must be 'plain' or 'textured', got {background!r}")
    if res < 16 or frames < 2 or prescan_views < 1:
        raise InputError(
            f"demo needs res >= 16, frames >= 2 and prescan_views >= 1 "
            f"(got res={res}, frames={frames}, prescan_views={prescan_views})"
        )
    bounds.check_number(res, bounds.IMAGE_SIDE, "demo --res")
    bounds.check_number(frames, bounds.NUM_FRAMES, "demo --frames")
    bounds.check_number(prescan_views, bounds.Range(1, 10_000, integer=True), "demo prescan_views")
    out = Path(out)
    rngs = _seeds(seed)
    motion = Motion.sample(rngs["motion"])
    tracks = _sample_tracks(rngs["tracks"], NUM_TRACKS)
    layout = camera_layout(res, frames, prescan_views, background)

    tmp = _prepare_destination(out)
    try:
        with TinyRenderer() as renderer, tempfile.TemporaryDirectory() as texdir:
            creature = Creature(renderer.client, rngs["texture"], Path(texdir))
            if background == "textured":
                _add_room(renderer.client, rngs["room"], Path(texdir))
            bar = tqdm(layout, desc=f"demo scene {out.name}", unit="img", disable=not progress)
            rows, track_cols = _render_layout(tmp, renderer, creature, motion, frames, bar, background, tracks)
            bar.close()
        write_scene(
            tmp,
            name=out.name,
            fps=FPS,
            num_frames=frames,
            background=PLAIN_BACKGROUND if background == "plain" else None,
            rows=rows,
            gt_tracks=track_cols,
            extra_meta={"generator": _description(res, frames, seed, background, prescan_views, motion)},
        )
        _move_into_place(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _render_layout(tmp: Path, renderer, creature, motion: Motion, frames: int, layout, background: str, tracks):
    """Render every (split, frame, view, camera) of ``layout`` into ``tmp`` (RGB, mask, depth), posing the
    creature once per frame → (cameras.parquet rows, gt_tracks columns from the video views)."""
    track_part, track_local = tracks
    bg = np.asarray(PLAIN_BACKGROUND)
    rows, track_cols = [], {"track": [], "frame": [], "x": [], "y": [], "z": [], "visible": []}
    posed_frame = -1
    poses = None
    for split, t, view, cam in layout:
        if t != posed_frame:
            creature.set_pose(*motion.at(t, frames))
            poses = creature.part_poses()
            posed_frame = t
        rgb, depth, seg = renderer.render(
            cam,
            supersample=SUPERSAMPLE,
            background_rgb=np.round(bg * 255).astype(np.uint8) if background == "plain" else None,
        )
        mask = segmentation_body(seg) == creature.body  # [H, W] object only
        depth = np.where(mask, depth, 0.0).astype(np.float32)  # [H, W] metres, 0 = background
        rows.append(_write_view(tmp, split, t, view, cam, rgb, mask, depth))
        if split == "video":
            world = transform(poses, track_part, track_local)  # [K, 3]
            vis = track_visibility(world, cam, depth, mask)
            track_cols["track"] += list(range(len(world)))
            track_cols["frame"] += [t] * len(world)
            for k, col in enumerate("xyz"):
                track_cols[col] += world[:, k].tolist()
            track_cols["visible"] += vis.tolist()
    return rows, track_cols


def _write_view(tmp: Path, split: str, t: int, view: int, cam: Camera, rgb, mask, depth) -> dict:
    """Write one view's ``<split>/{rgb,mask,depth}/f<t>_v<view>`` files → its cameras.parquet row."""
    stem = f"{split}/{{}}/f{t:03d}_v{view:03d}"
    write_png(tmp / (stem.format("rgb") + ".png"), rgb)
    write_png(tmp / (stem.format("mask") + ".png"), mask)
    write_exr(tmp / (stem.format("depth") + ".exr"), depth)
    return dict(
        split=split,
        frame=t,
        view=view,
        image=stem.format("rgb") + ".png",
        mask=stem.format("mask") + ".png",
        depth=stem.format("depth") + ".exr",
        width=cam.width,
        height=cam.height,
        fx=cam.fx,
        fy=cam.fy,
        cx=cam.cx,
        cy=cam.cy,
        w2c=cam.w2c,
    )


def _description(res, frames, seed, background, prescan_views, motion: Motion) -> dict:
    """Informational scene.json extras (the pipeline never reads them)."""
    return {
        "tool": "drops prepare demo",
        "renderer": "pybullet TinyRenderer",
        "seed": seed,
        "res": res,
        "frames": frames,
        "background": background,
        "prescan_views": prescan_views,
        "parts": [part.name for part in PARTS],
        "joint_amplitude_deg": {
            part.name: round(float(np.rad2deg(a)), 2) for part, a in zip(PARTS[1:], motion.amplitude)
        },
    }

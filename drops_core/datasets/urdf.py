"""Articulated URDF assets posed over time → scene format v1, rendered with the paper's protocol (pybullet
``loadURDF`` + TinyRenderer, the same camera layout as ``meshseq``).

Motion spec (YAML or JSON)::

    fps: 30              # optional (default 30)
    frames: 60           # optional (default 60)
    joints:              # joint name → sinusoid or keyframes; revolute joints in degrees, prismatic in metres
      elbow: {amplitude: 40, period: 2.0, phase: 0, offset: 0}      # offset + amplitude·sin(2π t/period + phase°)
      wrist: {keyframes: [[0.0, 0], [1.0, 60], [2.0, 0]]}           # (time s, value), linear, held at the ends

Joints not named stay at 0. GT tracks are surface samples of the links' visual geometry (boxes, spheres,
cylinders, capsules, meshes), moved with their links by pybullet forward kinematics; ``visible`` by a depth test in
the video camera. World frame: the URDF's (z up by default), base fixed at the origin, metres.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh
import yaml

from drops_core import bounds
from drops_core.datasets.common import (
    SceneBuilder,
    bounding_sphere,
    image_progress,
    protocol_layout,
    render_layout,
    track_columns,
)
from drops_core.errors import InputError


def load_motion(path) -> dict:
    """Parse a motion spec file → {"fps": float, "frames": int, "joints": {name: spec}}; errors name the file. Every
    number is checked against :mod:`drops_core.bounds` (fps, frame count, finite joint values, period > 0)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"motion spec not found: {path}")
    try:
        text = path.read_text()
        d = json.loads(text) if path.suffix.lower() == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError, UnicodeDecodeError) as e:
        reason = " ".join(str(e).split())
        raise InputError(f"motion spec {path} cannot be parsed ({reason})") from None
    if not isinstance(d, dict) or not isinstance(d.get("joints"), dict) or not d["joints"]:
        raise InputError(
            f"motion spec {path}: expected a mapping with 'joints: {{name: {{amplitude, period, "
            f"phase}} | {{keyframes: [[t, value], ...]}}}}'"
        )
    for name, spec in d["joints"].items():
        _check_joint_spec(path, name, spec)
    fps = bounds.to_number(d.get("fps", 30.0), bounds.FPS, f"motion spec {path}: 'fps'")
    frames = bounds.to_number(d.get("frames", 60), bounds.NUM_FRAMES, f"motion spec {path}: 'frames'")
    return {"fps": float(fps), "frames": int(frames), "joints": d["joints"]}


def _check_joint_spec(path: Path, name: str, spec) -> None:
    """A joint's spec: amplitude + period (+ phase, offset) or keyframes [[t, value], ...], all finite numbers within
    :data:`drops_core.bounds.SCALAR` (period > 0 s); else InputError naming the joint."""
    ok = isinstance(spec, dict) and (
        (isinstance(spec.get("keyframes"), list) and len(spec["keyframes"]) > 0)
        or ("amplitude" in spec and "period" in spec)
    )
    if not ok:
        raise InputError(
            f"motion spec {path}: joint '{name}' needs amplitude + period (+ phase, offset) or "
            f"keyframes [[t, value], ...], got {spec!r:.80}"
        )
    where = f"motion spec {path}: joint '{name}'"
    for key in ("amplitude", "phase", "offset"):
        if key in spec:
            bounds.to_number(spec[key], bounds.SCALAR, f"{where} {key}")
    if "period" in spec:
        bounds.to_number(spec["period"], bounds.POSITIVE, f"{where} period", "seconds, > 0")
    for k in spec.get("keyframes") or ():
        if not (isinstance(k, (list, tuple)) and len(k) == 2):
            raise InputError(f"{where}: each keyframe is [time s, value], got {k!r:.60}")
        for v in k:
            bounds.to_number(v, bounds.SCALAR, f"{where} keyframe {list(k)!r:.60}")


def joint_value(spec: dict, t: float, revolute: bool) -> float:
    """The joint position at time ``t`` seconds: radians for revolute joints (spec in degrees), metres else."""
    if "keyframes" in spec:
        k = np.asarray(spec["keyframes"], dtype=np.float64).reshape(-1, 2)
        order = np.argsort(k[:, 0])
        v = float(np.interp(t, k[order, 0], k[order, 1]))
    else:
        phase = np.deg2rad(float(spec.get("phase", 0.0)))
        v = float(spec.get("offset", 0.0)) + float(spec["amplitude"]) * np.sin(
            2 * np.pi * t / float(spec["period"]) + phase
        )
    return float(np.deg2rad(v)) if revolute else v


def _pose(pos, quat, p) -> np.ndarray:
    """[4, 4] rigid transform from a pybullet position and (x, y, z, w) quaternion."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(p.getMatrixFromQuaternion(quat), dtype=np.float64).reshape(3, 3)
    T[:3, 3] = pos
    return T


def _geometry_mesh(item, p) -> trimesh.Trimesh | None:
    """One getVisualShapeData entry → a trimesh in its URDF link frame."""
    gtype, dims, fname = item[2], item[3], item[4]
    if gtype == p.GEOM_BOX:
        m = trimesh.creation.box(extents=dims[:3])
    elif gtype == p.GEOM_SPHERE:
        m = trimesh.creation.icosphere(subdivisions=2, radius=dims[0])
    elif gtype == p.GEOM_CYLINDER:
        m = trimesh.creation.cylinder(radius=dims[1], height=dims[0])
    elif gtype == p.GEOM_CAPSULE:
        m = trimesh.creation.capsule(height=dims[0], radius=dims[1])
    elif gtype == p.GEOM_MESH:
        f = fname.decode() if isinstance(fname, bytes) else str(fname)
        try:
            m = trimesh.load(f, force="mesh", process=False)
        except Exception as e:
            raise InputError(f"URDF mesh {f} cannot be read for GT tracks ({type(e).__name__}: {e})") from None
        m = trimesh.Trimesh(np.asarray(m.vertices) * np.asarray(dims[:3]), m.faces, process=False)
    else:
        return None
    m.apply_transform(_pose(item[5], item[6], p))
    return m


class Articulation:
    """A URDF loaded into a pybullet client with its base fixed; poses joints by name, reports link poses."""

    def __init__(self, client: int, urdf: Path):
        from drops_core.scene._pybullet import p

        self.p, self.client = p, client
        try:
            self.body = p.loadURDF(str(urdf), useFixedBase=True, physicsClientId=client)
        except p.error as e:
            raise InputError(f"{urdf}: pybullet cannot load this URDF ({e}); check its XML and mesh paths") from None
        self.joints = {}
        for j in range(p.getNumJoints(self.body, physicsClientId=client)):
            info = p.getJointInfo(self.body, j, physicsClientId=client)
            self.joints[info[1].decode()] = (j, info[2])
        self.links = [-1] + list(range(p.getNumJoints(self.body, physicsClientId=client)))

    def set(self, values: dict) -> None:
        """Joint positions {name: radians or metres}."""
        for name, v in values.items():
            self.p.resetJointState(self.body, self.joints[name][0], v, physicsClientId=self.client)

    def link_poses(self) -> dict:
        """{link index: [4, 4] URDF-link-frame-to-world} (−1 = base). ``getVisualShapeData`` reports visual origins
        in these frames (the URDF ``<visual><origin>``), not in the inertial frames (checked by the tests)."""
        p = self.p
        base_com = _pose(*p.getBasePositionAndOrientation(self.body, physicsClientId=self.client), p)
        info = p.getDynamicsInfo(self.body, -1, physicsClientId=self.client)
        out = {-1: base_com @ np.linalg.inv(_pose(info[3], info[4], p))}  # COM pose · (local inertial)⁻¹
        for j in self.links[1:]:
            st = p.getLinkState(self.body, j, computeForwardKinematics=True, physicsClientId=self.client)
            out[j] = _pose(st[4], st[5], p)  # worldLinkFramePosition/Orientation
        return out

    def visual_meshes(self) -> tuple[list[trimesh.Trimesh], list[int]]:
        """(meshes in their link frame, link index of each)."""
        meshes, links = [], []
        for item in self.p.getVisualShapeData(self.body, physicsClientId=self.client):
            m = _geometry_mesh(item, self.p)
            if m is not None:
                meshes.append(m)
                links.append(int(item[1]))
        return meshes, links


def prepare_urdf(
    urdf,
    motion,
    out,
    res: int = 256,
    prescan_views: int = 150,
    frames: int | None = None,
    fps: float | None = None,
    num_tracks: int = 2000,
    fov_deg: float = 40.0,
    seed: int = 0,
    name: str | None = None,
    progress: bool = False,
) -> Path:
    """Render URDF ``urdf`` moved by the motion spec file ``motion`` into the scene folder ``out``."""
    from drops_core.scene._pybullet import TinyRenderer

    urdf, spec, T, fps = _check_inputs(urdf, motion, frames, fps)
    _check_render_options(res, prescan_views, num_tracks, fov_deg)
    r = TinyRenderer()
    try:
        art = Articulation(r.client, urdf)
        _check_joints(art, spec, motion, urdf)
        tracks_at = _SurfaceTracks(art, spec, fps, urdf, num_tracks, seed)
        centre, radius = bounding_sphere(np.stack([tracks_at(t) for t in range(T)]))  # [T, K, 3] for framing
        layout = protocol_layout(centre, radius, res, T, prescan_views, fov_deg, "z")
        dist = np.linalg.norm(layout[0][3].center - centre)
        r.near, r.far = max(1e-3, 0.05 * dist), 10.0 * dist + radius

        def set_frame(t):
            art.set(tracks_at.joint_values(t))
            return [art.body]

        bar = image_progress(progress, f"urdf {Path(out).name}")
        with SceneBuilder(out) as b:
            xyz, vis = render_layout(b, r, layout, set_frame, tracks_at=tracks_at, progress=bar)
            return b.finish(
                name or Path(out).name,
                fps,
                T,
                (1.0, 1.0, 1.0),
                gt_tracks=track_columns(xyz, vis),
                extra_meta={
                    "generator": {
                        "tool": "drops prepare urdf",
                        "source": str(urdf),
                        "motion": str(motion),
                        "joints": list(spec["joints"]),
                        "renderer": "pybullet TinyRenderer",
                        "res": res,
                        "prescan_views": prescan_views,
                        "fov_deg": fov_deg,
                        "centre": centre.tolist(),
                        "radius": radius,
                        "tracks": f"{num_tracks} link surface samples",
                    }
                },
            )
    finally:
        r.close()


def _check_inputs(urdf, motion, frames: int | None, fps: float | None) -> tuple[Path, dict, int, float]:
    """(URDF path, parsed motion spec, frame count, fps): ``frames`` / ``fps`` override the spec's; the URDF must
    exist and the sequence have at least 2 frames, else InputError."""
    urdf = Path(urdf)
    if not urdf.is_file():
        raise InputError(f"URDF not found: {urdf}")
    spec = load_motion(motion)
    T = spec["frames"] if frames is None else bounds.check_number(frames, bounds.NUM_FRAMES, "--frames")
    fps = spec["fps"] if fps is None else float(bounds.check_number(fps, bounds.FPS, "--fps"))
    if T < 2:
        raise InputError(f"a URDF sequence needs at least 2 frames (got {T})")
    return urdf, spec, T, fps


def _check_render_options(res: int, prescan_views: int, num_tracks: int, fov_deg: float) -> None:
    """--res, --prescan-views, --num-tracks and --fov within :mod:`drops_core.bounds` (else InputError)."""
    bounds.check_number(res, bounds.IMAGE_SIDE, "--res")
    bounds.check_number(prescan_views, bounds.Range(1, 10_000, integer=True), "--prescan-views")
    bounds.check_number(num_tracks, bounds.Range(1, 1_000_000, integer=True), "--num-tracks")
    bounds.check_number(fov_deg, bounds.Range(0, 179, lo_open=True, why="degrees; a pinhole sees under 180°"), "--fov")


def _check_joints(art: Articulation, spec: dict, motion, urdf: Path) -> None:
    """Every joint the motion spec names must be one of the URDF's, else InputError listing the URDF's joints."""
    unknown = [j for j in spec["joints"] if j not in art.joints]
    if unknown:
        raise InputError(
            f"motion spec {motion}: joint(s) {', '.join(unknown)} not in {urdf.name} "
            f"(joints: {', '.join(art.joints) or 'none'})"
        )


class _SurfaceTracks:
    """GT track points: ``num_tracks`` samples of the links' visual surfaces (seeded), each moved with its link;
    called with frame ``t`` it poses the articulation and returns the points [K, 3] in the world."""

    def __init__(self, art: Articulation, spec: dict, fps: float, urdf: Path, num_tracks: int, seed: int):
        self.art, self.spec, self.fps = art, spec, fps
        meshes, links = art.visual_meshes()
        if not meshes:
            raise InputError(f"{urdf}: no visual geometry to render")
        merged = trimesh.util.concatenate(meshes)
        link_of_face = np.concatenate([np.full(len(m.faces), li) for m, li in zip(meshes, links)])
        pts, face = trimesh.sample.sample_surface(merged, num_tracks, seed=seed)
        self.pt_link = link_of_face[face]
        self.pts = np.asarray(pts, dtype=np.float64)

    def joint_values(self, t: int) -> dict:
        """{joint name: position} at frame ``t`` (radians for revolute joints, metres else)."""
        p = self.art.p
        return {
            j: joint_value(s, t / self.fps, self.art.joints[j][1] == p.JOINT_REVOLUTE)
            for j, s in self.spec["joints"].items()
        }

    def __call__(self, t: int) -> np.ndarray:
        self.art.set(self.joint_values(t))
        poses = self.art.link_poses()
        out_pts = np.empty_like(self.pts)
        for li, P in poses.items():
            sel = self.pt_link == li
            out_pts[sel] = self.pts[sel] @ P[:3, :3].T + P[:3, 3]
        return out_pts

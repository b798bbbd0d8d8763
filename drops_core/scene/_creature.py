"""The demo's articulated object: a small textured "creature" of 7 rigid ellipsoid parts and 6 revolute joints,
built as a pybullet multibody (visual shapes only) and posed per frame.

World frame: metres, z up, the creature faces +x, its torso centre is near the origin. Overall extent at rest is
about 1.0 m (x) × 1.0 m (y) × 0.4 m (z). Each part's mesh is stored in its link frame; the link world poses come
from pybullet's forward kinematics, so the GT surface and the rendered images share one source of truth.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import trimesh

from drops_core.scene._pybullet import p


@dataclass(frozen=True)
class PartSpec:
    """One rigid part: an ellipsoid in its link frame, hung from its parent by a revolute joint."""

    name: str
    parent: int  # index into PARTS, −1 for the root (torso)
    joint_origin: tuple  # [3] link-frame origin in the parent's link frame, metres
    joint_axis: tuple  # [3] revolute axis in the link frame
    amplitude_deg: tuple  # (min, max) range the seeded amplitude is drawn from, degrees
    radii: tuple  # [3] ellipsoid semi-axes, metres
    centre: tuple  # [3] ellipsoid centre in the link frame, metres
    pattern: str  # texture pattern: "checker" | "stripes" | "rings" | "spots"


PARTS: tuple[PartSpec, ...] = (
    PartSpec("torso", -1, (0, 0, 0), (0, 0, 1), (0, 0), (0.26, 0.16, 0.14), (0, 0, 0), "checker"),
    PartSpec("head", 0, (0.24, 0, 0.07), (0, 0, 1), (30, 45), (0.13, 0.10, 0.09), (0.11, 0, 0.02), "spots"),
    PartSpec("left_upper_arm", 0, (0.04, 0.13, 0.02), (1, 0, 0), (35, 55), (0.055, 0.12, 0.05), (0, 0.11, 0), "rings"),
    PartSpec("left_forearm", 2, (0, 0.22, 0), (0, 0, 1), (35, 55), (0.045, 0.11, 0.04), (0, 0.10, 0), "stripes"),
    PartSpec(
        "right_upper_arm", 0, (0.04, -0.13, 0.02), (1, 0, 0), (35, 55), (0.055, 0.12, 0.05), (0, -0.11, 0), "rings"
    ),
    PartSpec("right_forearm", 4, (0, -0.22, 0), (0, 0, 1), (35, 55), (0.045, 0.11, 0.04), (0, -0.10, 0), "stripes"),
    PartSpec("tail", 0, (-0.24, 0, 0.03), (0, 0, 1), (40, 60), (0.17, 0.045, 0.04), (-0.15, 0, 0.02), "checker"),
)


def ellipsoid_mesh(radii, centre, n_lon: int = 32, n_lat: int = 16):
    """UV-sphere ellipsoid → (vertices [V, 3], faces [F, 3] outward-wound, normals [V, 3], uvs [V, 2]).

    u runs around the long axis' equator (longitude / 2π), v from the +z pole (0) to the −z pole (1); the seam
    column is duplicated so textures wrap without a smear. Degenerate pole triangles are dropped."""
    a = np.asarray(radii, dtype=np.float64)
    lon = np.linspace(0.0, 2.0 * np.pi, n_lon + 1)  # [n_lon + 1]
    lat = np.linspace(0.0, np.pi, n_lat + 1)  # [n_lat + 1] polar angle
    th, ph = np.meshgrid(lat, lon, indexing="ij")  # [n_lat + 1, n_lon + 1]
    unit = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1).reshape(-1, 3)
    verts = unit * a + np.asarray(centre, dtype=np.float64)
    normals = unit / a
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    uvs = np.stack([ph / (2.0 * np.pi), th / np.pi], axis=-1).reshape(-1, 2)
    faces = []
    row = n_lon + 1
    for i in range(n_lat):
        for j in range(n_lon):
            a0, b0 = i * row + j, i * row + j + 1
            c0, d0 = (i + 1) * row + j, (i + 1) * row + j + 1
            if i > 0:
                faces.append((a0, c0, b0))
            if i < n_lat - 1:
                faces.append((b0, c0, d0))
    faces = np.asarray(faces, dtype=np.int64)
    # Wind outward: the face normal must agree with the vertex normals.
    tri = verts[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    if np.mean(np.einsum("ij,ij->i", fn, normals[faces].mean(axis=1))) < 0:
        faces = faces[:, [0, 2, 1]]
    return verts, faces, normals, uvs


def _smooth_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Seeded value noise in [0, 1], [size, size] (bicubic upsampling of a [cells, cells] grid, wrapping in u)."""
    g = rng.random((cells, cells + 1)).astype(np.float32)
    g[:, -1] = g[:, 0]
    n = cv2.resize(g, (size + size // cells, size), interpolation=cv2.INTER_CUBIC)[:, :size]
    return np.clip(n, 0.0, 1.0)


def _hsv(h, s, v) -> np.ndarray:
    """HSV in [0, 1] (arrays) → RGB float [..., 3]."""
    hsv = np.stack(np.broadcast_arrays(h * 179.0, s * 255.0, v * 255.0), axis=-1).astype(np.uint8)
    shape = hsv.shape
    rgb = cv2.cvtColor(hsv.reshape(-1, 1, 3), cv2.COLOR_HSV2RGB).reshape(shape)
    return rgb.astype(np.float32) / 255.0


def part_texture(pattern: str, rng: np.random.Generator, size: int = 128) -> np.ndarray:
    """Procedural non-uniform texture [size, size, 3] uint8 RGB: a two-hue pattern modulated by value noise."""
    u, v = np.meshgrid((np.arange(size) + 0.5) / size, (np.arange(size) + 0.5) / size)
    hue = rng.random()
    hue2 = (hue + 0.33 + 0.34 * rng.random()) % 1.0
    if pattern == "checker":
        k = int(rng.integers(6, 11))
        sel = ((np.floor(u * 2 * k) + np.floor(v * k)) % 2).astype(bool)
    elif pattern == "stripes":
        k = int(rng.integers(5, 9))
        sel = np.sin(2 * np.pi * (u * k + 2.0 * v)) > 0
    elif pattern == "rings":
        k = int(rng.integers(6, 10))
        sel = np.sin(2 * np.pi * v * k) > 0
    elif pattern == "spots":
        sel = _smooth_noise(rng, size, 8) > 0.55
    else:
        raise ValueError(f"unknown texture pattern {pattern!r}")
    noise = _smooth_noise(rng, size, 6)
    h = np.where(sel, hue, hue2) + 0.05 * (noise - 0.5)
    s = np.where(sel, 0.75, 0.55) + 0.2 * (noise - 0.5)
    val = np.where(sel, 0.9, 0.55) * (0.75 + 0.3 * _smooth_noise(rng, size, 12))
    rgb = _hsv(h % 1.0, np.clip(s, 0, 1), np.clip(val, 0, 1))
    return (np.clip(rgb, 0, 1) * 255.0 + 0.5).astype(np.uint8)


@dataclass(frozen=True)
class Motion:
    """Seeded smooth articulation: per joint ``θ_j(s) = A_j sin(2π c_j s + φ_j)`` with ``s = t / (T − 1)`` in
    [0, 1], plus a small root bob (z, metres) and yaw (radians) of the same form."""

    amplitude: np.ndarray  # [J] radians
    cycles: np.ndarray  # [J] cycles over the clip
    phase: np.ndarray  # [J] radians
    root: np.ndarray  # [2, 3]: rows (bob, yaw), columns (amplitude, cycles, phase)

    @staticmethod
    def sample(rng: np.random.Generator) -> Motion:
        joints = PARTS[1:]
        amp = np.array([np.deg2rad(rng.uniform(*j.amplitude_deg)) for j in joints])
        cyc = rng.uniform(0.5, 0.8, len(joints))
        ph = rng.uniform(0.0, 2.0 * np.pi, len(joints))
        root = np.array(
            [
                [0.03, rng.uniform(0.5, 0.8), rng.uniform(0, 2 * np.pi)],
                [np.deg2rad(10.0), rng.uniform(0.3, 0.6), rng.uniform(0, 2 * np.pi)],
            ]
        )
        return Motion(amp, cyc, ph, root)

    def at(self, t: int, num_frames: int):
        """Pose at frame ``t`` → (joint angles [J] radians, root position [3] m, root quaternion xyzw [4])."""
        s = t / max(num_frames - 1, 1)
        angles = self.amplitude * np.sin(2 * np.pi * self.cycles * s + self.phase)
        bob, yaw = (r[0] * np.sin(2 * np.pi * r[1] * s + r[2]) for r in self.root)
        return angles, np.array([0.0, 0.0, bob]), np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])


class Creature:
    """The creature loaded into a pybullet client (body id ``body``; part i is pybullet link i − 1)."""

    def __init__(self, client: int, texture_rng: np.random.Generator | None = None, texture_dir: Path | None = None):
        """Build the multibody in ``client``; with ``texture_rng`` and ``texture_dir`` also texture it (PNG files
        are written to ``texture_dir``), otherwise it is untextured (for kinematics only)."""
        self.client = client
        visual = []
        for part in PARTS:
            v, f, n, uv = ellipsoid_mesh(part.radii, part.centre)
            visual.append(
                p.createVisualShape(
                    p.GEOM_MESH,
                    vertices=v.tolist(),
                    indices=f.reshape(-1).tolist(),
                    normals=n.tolist(),
                    uvs=uv.tolist(),
                    physicsClientId=client,
                )
            )
        links = PARTS[1:]
        self.body = p.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=-1,
            baseVisualShapeIndex=visual[0],
            linkMasses=[1.0] * len(links),
            linkCollisionShapeIndices=[-1] * len(links),
            linkVisualShapeIndices=visual[1:],
            linkPositions=[list(j.joint_origin) for j in links],
            linkOrientations=[[0, 0, 0, 1]] * len(links),
            linkInertialFramePositions=[[0, 0, 0]] * len(links),
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * len(links),
            linkParentIndices=[j.parent for j in links],  # pybullet: 0 = base, k = link k − 1 = PARTS[k]
            linkJointTypes=[p.JOINT_REVOLUTE] * len(links),
            linkJointAxis=[list(j.joint_axis) for j in links],
            physicsClientId=client,
        )
        if texture_rng is None:
            return
        texture_dir.mkdir(parents=True, exist_ok=True)
        for i, part in enumerate(PARTS):
            png = texture_dir / f"{part.name}.png"
            cv2.imwrite(str(png), part_texture(part.pattern, texture_rng)[:, :, ::-1])
            tex = p.loadTexture(str(png), physicsClientId=client)
            p.changeVisualShape(
                self.body,
                i - 1,
                textureUniqueId=tex,
                rgbaColor=[1, 1, 1, 1],
                specularColor=[0, 0, 0],
                physicsClientId=client,
            )

    @staticmethod
    def part_meshes() -> list[trimesh.Trimesh]:
        """Every part's mesh in its link frame (metres), exactly the triangles that are rendered."""
        out = []
        for part in PARTS:
            v, f, _, _ = ellipsoid_mesh(part.radii, part.centre)
            out.append(trimesh.Trimesh(v, f, process=False))
        return out

    def set_pose(self, angles: np.ndarray, root_position: np.ndarray, root_quaternion: np.ndarray) -> None:
        """Joint angles [J] radians; root position [3] metres; root orientation quaternion [4] (x, y, z, w)."""
        p.resetBasePositionAndOrientation(
            self.body, root_position.tolist(), root_quaternion.tolist(), physicsClientId=self.client
        )
        for j, a in enumerate(angles):
            p.resetJointState(self.body, j, float(a), physicsClientId=self.client)

    def part_poses(self) -> np.ndarray:
        """World poses of every part's link frame for the current pose: [P, 4, 4] (link-to-world)."""
        poses = np.zeros((len(PARTS), 4, 4))
        pos, quat = p.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        frames = [(pos, quat)]
        for j in range(len(PARTS) - 1):
            st = p.getLinkState(self.body, j, computeForwardKinematics=True, physicsClientId=self.client)
            frames.append((st[4], st[5]))  # worldLinkFramePosition / Orientation
        for i, (pos, quat) in enumerate(frames):
            poses[i, :3, :3] = np.asarray(p.getMatrixFromQuaternion(quat), dtype=np.float64).reshape(3, 3)
            poses[i, :3, 3] = pos
            poses[i, 3, 3] = 1.0
        return poses


def transform(poses: np.ndarray, part: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Link-frame points [N, 3] of parts ``part`` [N] → world [N, 3] with link-to-world ``poses`` [P, 4, 4]."""
    R = poses[part, :3, :3]  # [N, 3, 3]
    return np.einsum("nij,nj->ni", R, points) + poses[part, :3, 3]

"""Render an arbitrary mesh (UV texture, vertex / face colours, or none) with pybullet's TinyRenderer, placed in
the world by a similarity transform: RGB, metric depth and mask.

Conventions: OpenCV cameras (``drops_core.cameras.Camera``, w2c 4×4), metres. A *similarity* is a 4×4
``S = [[s R, t], [0, 1]]`` taking mesh-file coordinates to world coordinates.

The mesh is loaded into pybullet once, in its own coordinates; a similarity is applied by moving the camera
instead: a mesh point X sits at camera coordinates ``w2c · S · X = s · (Rc R X + (Rc t + tc) / s)``, so the image
is the render of the unscaled mesh from the camera ``[Rc R | (Rc t + tc) / s]`` and the depth is ``s`` times its
depth. The light direction is rotated into the mesh frame (``Rᵀ l``) so shading stays fixed in the world, as in the
demo (``drops_core.scene._pybullet.TinyRenderer``, whose conventions this module relies on).

Per-part appearance (texture atlas for vertex colours) reuses ``drops_core.datasets.meshseq.MeshAppearance``.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import trimesh

from drops_core.cameras import Camera
from drops_core.errors import InputError

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".off", ".stl")


def load_mesh_parts(path) -> list[trimesh.Trimesh]:
    """A mesh file → its triangle meshes (a GLB/OBJ scene is flattened with its node transforms applied), each with
    its own visual (texture, vertex colours, or none). Units are the file's."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"mesh file not found: {path}")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise InputError(f"{path}: unsupported mesh format (expected one of {', '.join(MESH_SUFFIXES)})")
    try:
        loaded = trimesh.load(str(path), process=False, maintain_order=True)
    except Exception as e:  # trimesh raises many types for bad files
        raise InputError(f"{path}: cannot be read as a mesh ({type(e).__name__}: {e})") from None
    geoms = loaded.dump() if isinstance(loaded, trimesh.Scene) else [loaded]
    parts = [g for g in geoms if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0]
    if not parts:
        raise InputError(f"{path}: contains no triangles")
    return parts


def parts_bounds(parts: list[trimesh.Trimesh]) -> tuple[np.ndarray, float]:
    """(bounding-box centre [3], bounding-sphere radius about that centre) of all parts, in mesh units."""
    v = np.concatenate([np.asarray(m.vertices, dtype=np.float64) for m in parts])
    centre = (v.min(0) + v.max(0)) / 2.0
    return centre, float(np.linalg.norm(v - centre, axis=1).max())


def similarity(R: np.ndarray, t: np.ndarray, s: float) -> np.ndarray:
    """4×4 ``[[s R, t], [0, 1]]`` (mesh → world)."""
    S = np.eye(4)
    S[:3, :3] = float(s) * np.asarray(R, dtype=np.float64)
    S[:3, 3] = np.asarray(t, dtype=np.float64)
    return S


def decompose_similarity(S: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """4×4 similarity → (R [3, 3], t [3], s)."""
    A = np.asarray(S, dtype=np.float64)[:3, :3]
    s = float(np.cbrt(np.linalg.det(A)))
    return A / s, np.asarray(S, dtype=np.float64)[:3, 3].copy(), s


class MeshRenderer:
    """A pybullet DIRECT client holding one mesh (all its parts); :meth:`render` images it from an OpenCV camera
    with the mesh placed by a similarity. Use as a context manager (or call :meth:`close`)."""

    def __init__(
        self,
        parts: list[trimesh.Trimesh],
        light_direction=(0.4, -0.3, 1.0),
        ambient: float = 0.62,
        diffuse: float = 0.35,
        supersample: int = 3,
        background=(255, 255, 255),
    ):
        from drops_core.datasets.meshseq import MeshAppearance
        from drops_core.scene._pybullet import TinyRenderer, p

        self._p = p
        self.centre, self.radius = parts_bounds(parts)
        self.light_world = np.asarray(light_direction, dtype=np.float64)
        self.supersample = int(supersample)  # colour anti-aliasing (as the demo's camera)
        self.background = np.asarray(background, dtype=np.uint8)  # [3] RGB behind the mesh
        self._r = TinyRenderer(light_direction=light_direction, ambient=ambient, diffuse=diffuse)
        self.bodies = []
        with tempfile.TemporaryDirectory() as texdir:
            for i, mesh in enumerate(parts):
                d = Path(texdir) / f"part{i:03d}"
                d.mkdir()
                look = MeshAppearance(mesh, d)
                tex = p.loadTexture(str(look.texture_png), physicsClientId=self._r.client)
                v, idx, n, uv = look.geometry(np.asarray(mesh.vertices, dtype=np.float64))
                vs = p.createVisualShape(
                    p.GEOM_MESH,
                    vertices=np.asarray(v).tolist(),
                    indices=np.asarray(idx).tolist(),
                    normals=np.asarray(n).tolist(),
                    uvs=np.asarray(uv).tolist(),
                    physicsClientId=self._r.client,
                )
                body = p.createMultiBody(
                    baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=vs, physicsClientId=self._r.client
                )
                p.changeVisualShape(
                    body,
                    -1,
                    textureUniqueId=tex,
                    rgbaColor=[1, 1, 1, 1],
                    specularColor=[0, 0, 0],
                    physicsClientId=self._r.client,
                )
                self.bodies.append(body)

    def close(self) -> None:
        self._r.close()

    def __enter__(self) -> MeshRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def render(
        self, camera: Camera, mesh_to_world: np.ndarray | None = None, light_mesh=None, supersample: int | None = None
    ):
        """Render the mesh placed by ``mesh_to_world`` (4×4 similarity, default identity) from ``camera`` →
        (rgb [H, W, 3] uint8 on ``background``, depth [H, W] float32 metric z with 0 off the
        mesh, mask [H, W] bool). The light is the world one unless ``light_mesh`` [3] gives it in mesh axes.
        Colour is area-averaged over ``supersample``² samples per pixel (default: the renderer's; 1 when only
        the mask is needed); depth and mask are point-sampled at pixel centres."""
        S = np.eye(4) if mesh_to_world is None else np.asarray(mesh_to_world, dtype=np.float64)
        R, t, s = decompose_similarity(S)
        w2c = np.asarray(camera.w2c, dtype=np.float64)
        eff = np.eye(4)
        eff[:3, :3] = w2c[:3, :3] @ R
        eff[:3, 3] = (w2c[:3, :3] @ t + w2c[:3, 3]) / s
        cam = Camera(camera.fx, camera.fy, camera.cx, camera.cy, eff, camera.width, camera.height)
        # near / far bracket the mesh's bounding sphere in the effective (mesh-unit) camera
        zc = float((eff[:3, :3] @ self.centre + eff[:3, 3])[2])
        self._r.near = max(1e-4 * self.radius, zc - 1.5 * self.radius, 1e-3 * max(zc, self.radius))
        self._r.far = max(zc + 1.5 * self.radius, 2.0 * self._r.near)
        light = R.T @ self.light_world if light_mesh is None else np.asarray(light_mesh, dtype=np.float64)
        self._r.light_direction = [float(x) for x in light]
        ss = self.supersample if supersample is None else int(supersample)
        rgb, depth, seg = self._r.render(cam, supersample=ss, background_rgb=self.background)
        mask = seg >= 0
        depth = np.where(mask, depth * s, 0.0).astype(np.float32)
        return rgb, depth, mask

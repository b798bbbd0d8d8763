"""The demo creature at video frame 0 as a textured mesh file, and random similarity perturbations of it — the
test object of the mesh-to-video alignment (bench/mesh_prescan.py, tests).

World frame of the demo: metres, z up. The parts carry the demo's own UVs and procedural textures (same random
stream as ``drops_core.scene.demo.generate_demo``), so a render of the exported mesh matches the demo's images.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from drops_core.inthewild.render_mesh import similarity


def demo_frame0_parts(seed: int = 0) -> list[trimesh.Trimesh]:
    """The demo creature (scene seed ``seed``) posed at frame 0 in world coordinates: one textured Trimesh per
    part (UVs in the OBJ/OpenGL convention pybullet uses, texture = the demo's part texture)."""
    from drops_core.scene._creature import PARTS, ellipsoid_mesh, part_texture
    from drops_core.scene.demo import _seeds, demo_part_poses

    poses = demo_part_poses(seed, 2)[0]  # [P, 4, 4] link → world at frame 0
    rng = _seeds(seed)["texture"]
    out = []
    for part, pose in zip(PARTS, poses):
        v, f, _, uv = ellipsoid_mesh(part.radii, part.centre)
        tex = part_texture(part.pattern, rng)  # same draw order as Creature(...)
        world = v @ pose[:3, :3].T + pose[:3, 3]
        vis = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(tex))
        out.append(trimesh.Trimesh(world, f, visual=vis, process=False))
    return out


def random_similarity(rng: np.random.Generator, extent: float, scale_range=(0.5, 2.0)) -> np.ndarray:
    """A random 4×4 similarity: uniform random rotation (any angle), translation uniform in ±``extent`` per
    axis, scale log-uniform in ``scale_range``."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)  # uniform on SO(3)
    x, y, z, w = q
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    s = float(np.exp(rng.uniform(np.log(scale_range[0]), np.log(scale_range[1]))))
    t = rng.uniform(-extent, extent, 3)
    return similarity(R, t, s)


def transformed_parts(parts: list[trimesh.Trimesh], S: np.ndarray) -> list[trimesh.Trimesh]:
    """Copies of ``parts`` with vertices mapped by the 4×4 similarity ``S`` (visuals kept)."""
    out = []
    for m in parts:
        c = m.copy()
        c.vertices = np.asarray(m.vertices) @ S[:3, :3].T + S[:3, 3]
        out.append(c)
    return out


def export_parts(parts: list[trimesh.Trimesh], path) -> Path:
    """Write the parts as one mesh file (GLB recommended: textures embedded); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    scene = trimesh.Scene()
    for i, m in enumerate(parts):
        scene.add_geometry(m, geom_name=f"part{i}")
    scene.export(str(path))
    return path

"""Truebones-style mesh sequences (one mesh per frame, constant topology) → scene format v1, rendered with the
paper's protocol by pybullet's CPU TinyRenderer (``drops_core.scene._pybullet``).

Source layout: a folder of per-frame meshes ``*.obj | *.ply | *.glb | *.gltf`` sorted by the number in their
name (``frame_0000.obj, frame_0001.obj, ...``), all with the same vertex count and faces. Colour: a texture (UVs
+ image, the first frame's texture is used for all frames), per-vertex colours (baked to flat per-face colours,
the mean of the face's vertices) or none (uniform grey). Units are the file's, taken as metres.

Scene: 150 Fibonacci-sphere pre-scan cameras at frame 0, a video camera on a smooth eased arc aimed at the
sequence's bounding-sphere centre, 4 static test cameras (front/left/back/right) at every frame; GT masks and
metric depth for every image; GT tracks = mesh vertices (a seeded subset up to ``max_tracks``), ``visible`` by a
depth test in the video camera. The world frame is the meshes' own (``up`` names its up axis for the cameras).
"""

from __future__ import annotations

import re
import tempfile
from pathlib import Path

import cv2
import numpy as np
import trimesh

from drops_core.datasets.common import (
    SceneBuilder,
    bounding_sphere,
    image_progress,
    parse_frames,
    protocol_layout,
    render_layout,
    track_columns,
)
from drops_core.errors import InputError

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf")
MAX_RENDER_VERTICES = 131_072  # pybullet createVisualShape limit (after per-face duplication for vertex colours)
GREY = (180, 180, 180)


def list_mesh_files(folder) -> list[Path]:
    """Per-frame mesh files of ``folder`` in frame order (natural sort on the digits in the name)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"mesh sequence folder not found: {folder}")
    files = [f for f in folder.iterdir() if f.is_file() and f.suffix.lower() in MESH_SUFFIXES]
    if len(files) < 2:
        raise InputError(
            f"{folder}: expected at least 2 per-frame meshes ({', '.join(MESH_SUFFIXES)}), found {len(files)}"
        )
    key = lambda f: [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", f.stem)]  # noqa: E731
    return sorted(files, key=key)


def load_mesh(path) -> trimesh.Trimesh:
    """One frame's mesh, vertex order and faces as in the file (no merging or reordering)."""
    try:
        m = trimesh.load(str(path), force="mesh", process=False, maintain_order=True)
    except Exception as e:  # trimesh raises many types for bad files
        raise InputError(f"{path}: cannot be read as a mesh ({type(e).__name__}: {e})") from None
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        raise InputError(f"{path}: contains no triangles")
    return m


def check_topology(meshes: list[trimesh.Trimesh], files: list[Path]) -> None:
    """Every mesh must have the first one's vertex count and faces; the error names the first offending file."""
    v0, f0 = len(meshes[0].vertices), np.asarray(meshes[0].faces)
    for m, f in zip(meshes[1:], files[1:]):
        if len(m.vertices) != v0 or m.faces.shape != f0.shape or not np.array_equal(m.faces, f0):
            raise InputError(
                f"{f}: topology differs from {files[0].name} ({len(m.vertices)} vertices / "
                f"{len(m.faces)} faces vs {v0} / {len(f0)}); a mesh sequence needs constant topology "
                f"(the same vertices and faces in every frame)"
            )


def _texture_image(mesh) -> np.ndarray | None:
    """The mesh's texture as [H, W, 3] uint8 RGB, or None."""
    vis = mesh.visual
    if getattr(vis, "kind", None) != "texture" or getattr(vis, "uv", None) is None:
        return None
    mat = vis.material
    img = getattr(mat, "image", None) or getattr(mat, "baseColorTexture", None)
    if img is None:
        return None
    return np.asarray(img.convert("RGB"), dtype=np.uint8)


class MeshAppearance:
    """How one frame's vertices are handed to pybullet: either the mesh as is (UV texture) or duplicated per face
    with UVs into a per-face colour atlas (vertex colours / no colour)."""

    def __init__(self, mesh: trimesh.Trimesh, texture_dir: Path):
        self.faces = np.asarray(mesh.faces, dtype=np.int64)  # [F, 3]
        tex = _texture_image(mesh)
        if tex is not None:
            self.per_face = False
            self.uv = np.asarray(mesh.visual.uv, dtype=np.float64)  # [V, 2], v up (OpenGL), as pybullet wants
            image = tex
        else:
            self.per_face = True
            F = len(self.faces)
            if getattr(mesh.visual, "kind", None) == "vertex":
                vc = np.asarray(mesh.visual.vertex_colors)[:, :3].astype(np.float64)
                colours = vc[self.faces].mean(axis=1)  # [F, 3] flat face colour
            elif getattr(mesh.visual, "kind", None) == "face":
                colours = np.asarray(mesh.visual.face_colors)[:, :3].astype(np.float64)
            else:
                colours = np.tile(np.asarray(GREY, np.float64), (F, 1))
            S = int(np.ceil(np.sqrt(F)))
            image = np.zeros((S * S, 3), np.uint8)
            image[:F] = np.round(colours).astype(np.uint8)
            image = image.reshape(S, S, 3)
            i = np.arange(F)
            uv = np.stack([(i % S + 0.5) / S, 1.0 - (i // S + 0.5) / S], axis=1)  # texel centres, v up
            self.uv = np.repeat(uv, 3, axis=0)  # [3F, 2]
        n = len(self.faces) * 3 if self.per_face else len(mesh.vertices)
        if n > MAX_RENDER_VERTICES:
            raise InputError(
                f"mesh has {n} render vertices (> {MAX_RENDER_VERTICES}, pybullet's limit); decimate "
                f"it (e.g. Blender's Decimate modifier, keeping topology constant over frames)"
            )
        self.texture_png = Path(texture_dir) / "texture.png"
        cv2.imwrite(str(self.texture_png), image[:, :, ::-1])

    def geometry(self, vertices: np.ndarray):
        """(vertices, indices, normals, uvs) lists for ``p.createVisualShape`` from this frame's [V, 3]."""
        v = np.asarray(vertices, dtype=np.float64)
        if self.per_face:
            tri = v[self.faces]  # [F, 3, 3]
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            return (tri.reshape(-1, 3), np.arange(3 * len(tri)), np.repeat(n, 3, axis=0), self.uv)
        normals = trimesh.Trimesh(v, self.faces, process=False).vertex_normals
        return v, self.faces.reshape(-1), normals, self.uv


def prepare_meshseq(
    src,
    out,
    res: int = 256,
    prescan_views: int = 150,
    frames: str | None = None,
    fps: float = 30.0,
    up: str = "z",
    fov_deg: float = 40.0,
    max_tracks: int = 10_000,
    seed: int = 0,
    name: str | None = None,
    progress: bool = False,
) -> Path:
    """Render the mesh sequence folder ``src`` into the scene folder ``out``; returns its path."""
    from drops_core.scene._pybullet import TinyRenderer, p

    files, meshes, verts = _load_sequence(src, frames)
    centre, radius = bounding_sphere(verts)
    layout = protocol_layout(centre, radius, res, len(files), prescan_views, fov_deg, up)
    ids = _track_ids(verts.shape[1], max_tracks, seed)
    dist = np.linalg.norm(layout[0][3].center - centre)

    with (
        SceneBuilder(out) as b,
        tempfile.TemporaryDirectory() as texdir,
        TinyRenderer(near=max(1e-3, 0.05 * dist), far=10.0 * dist + radius) as r,
    ):
        look = MeshAppearance(meshes[0], Path(texdir))
        tex = p.loadTexture(str(look.texture_png), physicsClientId=r.client)
        set_frame = _frame_setter(r.client, look, tex, verts)
        bar = image_progress(progress, f"meshseq {Path(out).name}")
        xyz, vis = render_layout(b, r, layout, set_frame, tracks_at=lambda t: verts[t, ids], progress=bar)
        return b.finish(
            name or Path(out).name,
            fps,
            len(files),
            (1.0, 1.0, 1.0),
            gt_tracks=track_columns(xyz, vis, ids),
            extra_meta={
                "generator": {
                    "tool": "drops prepare meshseq",
                    "source": str(src),
                    "files": [f.name for f in files],
                    "renderer": "pybullet TinyRenderer",
                    "res": res,
                    "prescan_views": prescan_views,
                    "up": up,
                    "fov_deg": fov_deg,
                    "centre": centre.tolist(),
                    "radius": radius,
                    "tracks": "mesh vertices (track id = vertex index)",
                }
            },
        )


def _load_sequence(src, frames: str | None) -> tuple[list[Path], list[trimesh.Trimesh], np.ndarray]:
    """(the ``frames`` selection of ``src``'s mesh files, their meshes, their vertices [T, V, 3]); at least 2
    frames with constant topology, else InputError."""
    files = list_mesh_files(src)
    files = [files[i] for i in parse_frames(frames, len(files))]
    if len(files) < 2:
        raise InputError(f"{src}: --frames selects {len(files)} mesh(es); a sequence needs at least 2")
    meshes = [load_mesh(f) for f in files]
    check_topology(meshes, files)
    verts = np.stack([np.asarray(m.vertices, dtype=np.float64) for m in meshes])  # [T, V, 3]
    return files, meshes, verts


def _track_ids(V: int, max_tracks: int, seed: int) -> np.ndarray:
    """Vertex indices used as GT tracks: all ``V``, or a sorted seeded subset of ``max_tracks`` when there are more."""
    rng = np.random.default_rng(seed)
    return np.arange(V) if V <= max_tracks else np.sort(rng.choice(V, max_tracks, replace=False))


def _frame_setter(client: int, look: MeshAppearance, tex: int, verts: np.ndarray):
    """``set_frame(t)`` for :func:`render_layout`: replaces the previous frame's body in pybullet ``client`` by
    frame ``t``'s mesh (``look``'s geometry, texture ``tex``) and returns [its body id]."""
    from drops_core.scene._pybullet import p

    current = {"body": None}

    def set_frame(t):
        if current["body"] is not None:
            p.removeBody(current["body"], physicsClientId=client)
        v, idx, n, uv = look.geometry(verts[t])
        vs = p.createVisualShape(
            p.GEOM_MESH,
            vertices=v.tolist(),
            indices=idx.tolist(),
            normals=n.tolist(),
            uvs=uv.tolist(),
            physicsClientId=client,
        )
        body = p.createMultiBody(
            baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=vs, physicsClientId=client
        )
        p.changeVisualShape(
            body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], specularColor=[0, 0, 0], physicsClientId=client
        )
        current["body"] = body
        return [body]

    return set_frame

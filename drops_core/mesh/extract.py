"""The object's triangle mesh in the canonical pose (= video frame 0, scene format v1), world metres.

Two sources: the **pre-scan mesh** where the scene has one (``drops prepare mesh-prescan`` records the mesh file and
its similarity mesh → world in scene.json's ``mesh_prescan``), else **extracted from the canonical model**: the
foreground Gaussians are rendered opaque (depth + alpha) from ``views`` cameras on a Fibonacci sphere around them;
each on-object pixel's depth is kept only where at least ``min_views`` other views see the same surface there (its
back-projected point within one voxel of their depth at its pixel or a neighbour: the geometric consistency check of
multi-view depth fusion); the kept depths are fused into a truncated signed distance field on a voxel grid over their
box (pixels off the object, alpha < 0.5, carve free space; free pockets enclosed by the object are filled), the zero
level set is triangulated by marching cubes (scikit-image), and the mesh is cleaned (largest connected component,
degenerate faces dropped) and decimated to at most ``max_faces`` faces (quadric decimation, fast-simplification).
Vertex colours: the inverse-distance blend of the nearest canonical Gaussians' colours.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from drops_core.cameras import Camera, look_at
from drops_core.errors import DropsError


class MeshError(DropsError):
    """No usable mesh (no foreground, an empty extraction, nothing left after cleaning); the message says why."""


@dataclass
class Mesh:
    vertices: np.ndarray  # [V, 3] float64, world metres, canonical pose
    faces: np.ndarray  # [F, 3] int64
    colors: np.ndarray  # [V, 3] float32 RGB in [0, 1]
    source: str  # "prescan" | "extracted"


@dataclass(frozen=True)
class ExtractConfig:
    max_faces: int  # decimate to at most this many faces
    resolution: int  # TSDF voxels along the longest side of the foreground box
    views: int  # fusion cameras on a Fibonacci sphere
    view_size: int  # their image size, pixels (square)
    fg_threshold: float  # Gaussians with foreground probability >= this are the object
    backend: str  # rasteriser
    min_views: int = 2  # a pixel's depth is fused only where this many other views agree (0: every depth)


def foreground(canonical, fg_threshold: float):
    """The canonical Gaussians that are the object; MeshError if there are none."""
    keep = canonical.fg >= fg_threshold
    if not bool(keep.any()):
        raise MeshError(f"no foreground Gaussians (none has fg >= {fg_threshold}): nothing to mesh")
    return canonical.subset(keep).detach().to("cpu")


def fusion_cameras(centre, radius: float, n: int, size: int) -> list[Camera]:
    """``n`` square pinholes [size²] on a Fibonacci sphere at 3 radii from ``centre`` [3], the sphere of ``radius``
    filling 80 % of the image."""
    from drops_core.inthewild.select_view import fibonacci_sphere

    dist = 3.0 * radius
    f = 0.8 * (size / 2.0) / np.tan(np.arcsin(radius / dist))
    c = (size - 1) / 2.0
    cams = []
    for d in fibonacci_sphere(n):
        up = (0.0, 0.0, 1.0) if abs(d[2]) < 0.95 else (1.0, 0.0, 0.0)
        cams.append(Camera(f, f, c, c, look_at(centre + dist * d, centre, up), size, size))
    return cams


def render_depths(g, cams: list[Camera], backend: str):
    """[(depth [H, W], alpha [H, W])] of GaussianSet ``g`` from each camera, rendered opaque (every opacity 1), so
    the alpha-normalised depth is the first surface's: with the model's own opacities it blends the front surface
    with what shows through it (centimetres inside a torso on the demo)."""
    from dataclasses import replace

    from drops_core.dynamic import DynamicModel
    from drops_core.novel_view import render_model

    g = replace(g, opacities=torch.ones_like(g.opacities))
    model = DynamicModel(g, g.means[None], g.quats[None])
    out = []
    for cam in cams:
        r = render_model(model, cam, 0, backend=backend)
        out.append((r.depth, r.alpha))
    return out


NEIGHBOURS = [(du, dv) for dv in (-1, 0, 1) for du in (-1, 0, 1)]


def consistent_depths(renders, cams: list[Camera], tol: float, min_views: int):
    """``renders`` [(depth, alpha)] with the depth of each on-object pixel (alpha ≥ 0.5) that fewer than
    ``min_views`` other views confirm set to NaN (unknown: :func:`fuse_tsdf` skips it; alpha kept, so the pixel
    still does not carve). Confirmed: the pixel's back-projected point projects onto another view's object within
    ``tol`` of that view's depth.

    Why: the alpha-normalised depth of a splat render is the opacity-weighted mean of the Gaussians a pixel sees —
    where the front surface does not cover the pixel alone (between splats, at occlusion edges) it mixes in what
    lies behind or beside it: depths centimetres inside the object or in the free space between parts. A single such
    view carves the inside of the object (the other views see those voxels far behind their surface and say
    nothing), leaving inner shells joined to the outer surface; on the demo they were 16 % of the mesh's vertices,
    2–12 cm inside the GT surface. Such depths agree with no other view, true surface depths with many."""
    if min_views <= 0 or len(cams) < 2:
        return renders
    D = [torch.as_tensor(np.asarray(d), dtype=torch.float32) for d, _ in renders]
    A = [torch.as_tensor(np.asarray(a), dtype=torch.float32) for _, a in renders]
    out = []
    for i, ci in enumerate(cams):
        vv, uu = torch.nonzero((A[i] >= 0.5) & (D[i] > 0), as_tuple=True)
        z = D[i][vv, uu]
        x = torch.stack([(uu - ci.cx) / ci.fx * z, (vv - ci.cy) / ci.fy * z, z], 1)
        c2w = torch.as_tensor(np.linalg.inv(ci.w2c), dtype=torch.float32)
        p = x @ c2w[:3, :3].T + c2w[:3, 3]
        agree = torch.zeros(len(p), dtype=torch.int32)
        for j, cj in enumerate(cams):
            if j == i:
                continue
            w2c = torch.as_tensor(cj.w2c, dtype=torch.float32)
            q = p @ w2c[:3, :3].T + w2c[:3, 3]
            u = torch.round(cj.fx * q[:, 0] / q[:, 2] + cj.cx).long()
            v = torch.round(cj.fy * q[:, 1] / q[:, 2] + cj.cy).long()
            ok = (q[:, 2] > 0) & (u >= 0) & (u < cj.width) & (v >= 0) & (v < cj.height)
            k = torch.nonzero(ok)[:, 0]
            hit = torch.zeros(len(k), dtype=torch.bool)
            for du, dv in NEIGHBOURS:  # the point's projection is only known to a pixel: it or a neighbour agrees
                uj = (u[k] + du).clamp(0, cj.width - 1)
                vj = (v[k] + dv).clamp(0, cj.height - 1)
                hit |= (A[j][vj, uj] >= 0.5) & ((q[k, 2] - D[j][vj, uj]).abs() < tol)
            agree[k] += hit.int()
        d = D[i].clone()
        bad = agree < min_views
        d[vv[bad], uu[bad]] = float("nan")
        out.append((d.numpy(), renders[i][1]))
    return out


def grid_points(lo: np.ndarray, hi: np.ndarray, resolution: int):
    """(voxel centres [X, Y, Z, 3], voxel size) of a grid over the box [lo, hi] with ``resolution`` voxels along its
    longest side."""
    voxel = float((hi - lo).max()) / resolution
    n = np.maximum(np.ceil((hi - lo) / voxel).astype(int), 2)
    axes = [lo[i] + voxel * (np.arange(n[i]) + 0.5) for i in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1), voxel


def fuse_tsdf(points: np.ndarray, renders, cams: list[Camera], trunc: float):
    """(tsdf [X, Y, Z] in [-1, 1], weight [X, Y, Z]) of voxel centres ``points`` [X, Y, Z, 3]: the mean over views
    of clip((depth − z) / trunc, −1, 1) where the voxel projects onto the object (alpha ≥ 0.5) and lies at most
    ``trunc`` behind its surface; +1 (free) where it projects off the object; nothing where the depth is NaN
    (unknown, :func:`consistent_depths`). A voxel no view measured (more than ``trunc`` behind the surface wherever
    it is seen) is inside: −1 (float32, torch on the CPU)."""
    p = torch.as_tensor(points.reshape(-1, 3), dtype=torch.float32)
    acc = torch.zeros(len(p))
    wsum = torch.zeros(len(p))
    for (depth, alpha), cam in zip(renders, cams):
        w2c = torch.as_tensor(cam.w2c, dtype=torch.float32)
        pc = p @ w2c[:3, :3].T + w2c[:3, 3]
        z = pc[:, 2]
        u = torch.round(cam.fx * pc[:, 0] / z + cam.cx).long()
        v = torch.round(cam.fy * pc[:, 1] / z + cam.cy).long()
        i = torch.nonzero((z > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height))[:, 0]
        flat = v[i] * cam.width + u[i]
        a = torch.as_tensor(alpha, dtype=torch.float32).reshape(-1)[flat]
        gap = torch.as_tensor(depth, dtype=torch.float32).reshape(-1)[flat] - z[i]  # > 0: in front of the surface
        on = a >= 0.5
        sdf = torch.where(on, torch.clamp(gap / trunc, -1.0, 1.0), torch.ones_like(gap))
        use = ~on | (gap > -trunc)  # False for an unknown (NaN) depth
        acc.index_add_(0, i[use], sdf[use])
        wsum.index_add_(0, i[use], torch.ones(int(use.sum())))
    tsdf = torch.where(wsum > 0, acc / wsum.clamp(min=1), -torch.ones_like(acc))
    return tsdf.numpy().reshape(points.shape[:3]), wsum.numpy().reshape(points.shape[:3])


def fill_cavities(tsdf: np.ndarray) -> np.ndarray:
    """``tsdf`` with every free region (> 0) that does not reach the grid's border set inside (−1): cavities that
    views seeing through a thin or sparse front surface carved inside the object (no inner shells)."""
    from scipy.ndimage import label

    lab, _ = label(np.pad(tsdf > 0, 1, constant_values=True))
    outside = lab == lab[0, 0, 0]
    pocket = (tsdf > 0) & ~outside[1:-1, 1:-1, 1:-1]
    return np.where(pocket, -1.0, tsdf).astype(tsdf.dtype)


def marching_cubes(tsdf: np.ndarray, lo: np.ndarray, voxel: float):
    """(vertices [V, 3] world, faces [F, 3]) of the zero level set; MeshError if the field has no surface."""
    from skimage.measure import marching_cubes as mc

    if not (tsdf.min() < 0 < tsdf.max()):
        raise MeshError("empty extraction: the fused distance field has no surface (nothing inside the object)")
    padded = np.pad(tsdf, 1, constant_values=1.0)  # free outside the box: closed surfaces at its faces
    verts, faces, _, _ = mc(padded, level=0.0, spacing=(voxel, voxel, voxel))
    return verts + lo - voxel * 0.5, faces.astype(np.int64)


def clean(vertices: np.ndarray, faces: np.ndarray, max_faces: int):
    """(vertices, faces): degenerate faces and unused vertices dropped, the largest connected component (by faces)
    kept, decimated to at most ``max_faces`` faces; MeshError if nothing is left."""
    import trimesh

    m = trimesh.Trimesh(vertices, faces, process=True)
    m = _largest_component(_drop_degenerate(m))
    if len(m.faces) > max_faces:
        m = _drop_degenerate(_decimate(m, max_faces))
        m = _largest_component(m)
    if len(m.faces) == 0:
        raise MeshError("empty extraction: no faces left after cleaning")
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def _drop_degenerate(m):
    """Faces with a repeated vertex or zero area removed, then the vertices no face uses."""
    m.update_faces(m.nondegenerate_faces(height=1e-12))
    m.remove_unreferenced_vertices()
    return m


def _largest_component(m):
    if len(m.faces) == 0:
        return m
    parts = m.split(only_watertight=False)
    return max(parts, key=lambda p: len(p.faces)) if len(parts) else m


def _decimate(m, max_faces: int):
    """Quadric decimation (fast-simplification) to at most ``max_faces`` faces."""
    import fast_simplification
    import trimesh

    reduction = 1.0 - max_faces / len(m.faces)
    v, f = fast_simplification.simplify(
        np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.int32), target_reduction=reduction
    )
    while len(f) > max_faces:  # the target is approximate: tighten until within the bound
        reduction = 1.0 - (1.0 - reduction) * 0.95
        v, f = fast_simplification.simplify(
            np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.int32), target_reduction=reduction
        )
    return trimesh.Trimesh(np.asarray(v, np.float64), np.asarray(f, np.int64), process=True)


def vertex_colors(vertices: np.ndarray, g, k: int = 4) -> np.ndarray:
    """[V, 3] float32: the inverse-distance blend of the ``k`` nearest Gaussians' colours (GaussianSet ``g``)."""
    from scipy.spatial import cKDTree

    means = g.means.numpy().astype(np.float64)
    k = min(k, len(means))
    d, i = cKDTree(means).query(vertices, k=k)
    d, i = d.reshape(len(vertices), k), i.reshape(len(vertices), k)
    w = 1.0 / np.maximum(d, 1e-6)
    w /= w.sum(1, keepdims=True)
    return np.clip((w[..., None] * g.colors.numpy()[i]).sum(1), 0, 1).astype(np.float32)


def extract_mesh(canonical, cfg: ExtractConfig) -> Mesh:
    """The mesh of the canonical model (module docstring); MeshError with the reason when there is none."""
    g = foreground(canonical, cfg.fg_threshold)
    means = g.means.numpy().astype(np.float64)
    pad = 3.0 * float(g.scales.max())  # the splats reach past their centres
    lo, hi = means.min(0) - pad, means.max(0) + pad
    centre = (lo + hi) / 2.0
    radius = max(float(np.linalg.norm(hi - lo)) / 2.0, 1e-6)
    cams = fusion_cameras(centre, radius, cfg.views, cfg.view_size)
    with torch.no_grad():
        renders = render_depths(g, cams, cfg.backend)
    points, voxel = grid_points(lo, hi, cfg.resolution)
    renders = consistent_depths(renders, cams, tol=voxel, min_views=cfg.min_views)
    tsdf, _ = fuse_tsdf(points, renders, cams, trunc=3.0 * voxel)
    tsdf = fill_cavities(tsdf)
    verts, faces = marching_cubes(tsdf, lo, voxel)
    verts, faces = clean(verts, faces, cfg.max_faces)
    return Mesh(verts, faces, vertex_colors(verts, g), "extracted")


def prescan_mesh_file(scene):
    """(scene.json's ``mesh_prescan`` entry or {} when the scene names no pre-scan mesh, its mesh file or None when
    that file is not there). A relative ``mesh`` path is tried as recorded (``drops prepare mesh-prescan`` keeps the
    path it was given), then relative to the scene folder."""
    from pathlib import Path

    info = (getattr(scene, "meta", None) or {}).get("mesh_prescan") or {}
    if not isinstance(info, dict) or "mesh_to_world" not in info or not info.get("mesh"):
        return {}, None
    path = Path(str(info["mesh"]))
    root = getattr(scene, "root", None)
    tries = [path] if path.is_absolute() or root is None else [path, Path(root) / path]
    return info, next((p for p in tries if p.is_file()), None)


def prescan_mesh(scene, canonical, max_faces: int) -> Mesh | None:
    """The scene's pre-scan mesh (scene.json ``mesh_prescan``: ``mesh`` file, ``mesh_to_world`` 4×4 similarity)
    in the world, cleaned like an extraction; None when the scene names none or its file is gone
    (:func:`prescan_mesh_file`). Vertex colours from the canonical Gaussians (the model's own colours, whatever the
    file carries)."""
    info, path = prescan_mesh_file(scene)
    if path is None:
        return None
    import trimesh

    from drops_core.inthewild.render_mesh import load_mesh_parts

    m = trimesh.util.concatenate(load_mesh_parts(path))
    T = np.asarray(info["mesh_to_world"], np.float64)
    verts = np.asarray(m.vertices, np.float64) @ T[:3, :3].T + T[:3, 3]
    verts, faces = clean(verts, np.asarray(m.faces, np.int64), max_faces)
    return Mesh(verts, faces, vertex_colors(verts, canonical.detach().to("cpu")), "prescan")

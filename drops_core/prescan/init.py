"""Initial Gaussians for the pre-scan fit: depth back-projection or a visual hull carved from the masks.

Conventions: OpenCV pinholes, world-to-camera 4×4, metres. Both return a :class:`GaussianSet` with isotropic
scales from the nearest-neighbour distance (3DGS: RMS distance to the 3 nearest points), identity rotations,
opacity 0.1, colours sampled from the images and ``fg`` from the masks (hull points are all foreground).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from drops_core.cameras import backproject_depth, project
from drops_core.gaussians import GaussianSet
from drops_core.prescan.views import PrescanView, camera_extent, look_at_point

INIT_OPACITY = 0.1


def knn_scales(points: np.ndarray, k: int = 3) -> np.ndarray:
    """[M] RMS distance of each point to its ``k`` nearest neighbours (metres), floored at a tiny positive value."""
    if len(points) <= 1:
        return np.full(len(points), 1e-3)
    kk = min(k + 1, len(points))
    d, _ = cKDTree(points).query(points, k=kk)
    d = np.sqrt(np.mean(d[:, 1:] ** 2, axis=1))
    floor = max(float(np.median(d)) * 1e-2, 1e-7)
    return np.maximum(d, floor)


def make_gaussians(points, colors, fg, opacity: float = INIT_OPACITY) -> GaussianSet:
    """Isotropic Gaussians at ``points`` [M, 3] with ``colors`` [M, 3] and ``fg`` [M] (numpy)."""
    m = len(points)
    s = knn_scales(points)
    f32 = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    quats = torch.zeros(m, 4)
    quats[:, 0] = 1
    return GaussianSet(
        means=f32(points),
        quats=quats,
        scales=f32(np.repeat(s[:, None], 3, 1)),
        opacities=torch.full((m,), float(opacity)),
        colors=f32(colors).clamp(0, 1),
        fg=f32(fg).clamp(0, 1),
    )


def init_from_depth(
    views: list[PrescanView], budget: int, rng: np.random.Generator, fg_share: float = 0.7
) -> GaussianSet:
    """Back-project every valid depth pixel of every view, then subsample to ``budget`` points. Foreground
    (mask > 0.5) and background pixels are drawn separately so that at most ``1 - fg_share`` of the budget goes
    to the background when there is foreground to spend it on. Colours and fg come from the pixels."""
    pts, cols, fgs = [], [], []
    for v in views:
        if v.depth is None:
            continue
        p, rc = backproject_depth(v.depth, v.camera.K, v.camera.w2c)
        pts.append(p)
        cols.append(v.image[rc[:, 0], rc[:, 1]])
        fgs.append(v.mask[rc[:, 0], rc[:, 1]])
    if not pts or sum(len(p) for p in pts) == 0:
        raise ValueError("depth initialisation needs pre-scan depth with valid pixels")
    pts, cols, fgs = np.concatenate(pts), np.concatenate(cols), np.concatenate(fgs)
    is_fg = fgs > 0.5
    i_fg, i_bg = np.flatnonzero(is_fg), np.flatnonzero(~is_fg)
    n_fg = min(len(i_fg), budget if len(i_bg) == 0 else int(round(budget * fg_share)))
    n_bg = min(len(i_bg), budget - n_fg)
    n_fg = min(len(i_fg), budget - n_bg)
    pick = np.concatenate([rng.choice(i_fg, n_fg, replace=False), rng.choice(i_bg, n_bg, replace=False)])
    return make_gaussians(pts[pick], cols[pick], fgs[pick])


def _carve(views: list[PrescanView], lo: np.ndarray, hi: np.ndarray, res: int, min_fraction: float, min_views: int):
    """Voxel centres [R, R, R, 3] of the box [lo, hi] and the kept mask [R, R, R]: a voxel is kept when it
    projects inside the mask in ≥ ``min_fraction`` of the views whose image it falls in (and at least
    ``min_views`` views see it)."""
    axes = [lo[i] + (np.arange(res) + 0.5) * (hi[i] - lo[i]) / res for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1)  # [R, R, R, 3]
    pts = grid.reshape(-1, 3)
    seen = np.zeros(len(pts), np.int32)
    inside = np.zeros(len(pts), np.int32)
    for v in views:
        cam = v.camera
        uv, z = project(pts, cam.K, cam.w2c)
        u, r = np.rint(uv[:, 0]), np.rint(uv[:, 1])
        ok = (z > 0) & (u >= 0) & (u < cam.width) & (r >= 0) & (r < cam.height)
        seen += ok
        inside[ok] += v.mask[r[ok].astype(np.int64), u[ok].astype(np.int64)] > 0.5
    keep = (seen >= min_views) & (inside >= np.ceil(min_fraction * seen - 1e-9))
    return grid, keep.reshape(res, res, res)


def _surface(keep: np.ndarray) -> np.ndarray:
    """Kept voxels with at least one 6-neighbour that is not kept ([R, R, R] bool)."""
    p = np.pad(keep, 1, constant_values=False)
    interior = p[1:-1, 1:-1, 1:-1].copy()
    for ax in range(3):
        for s in (-1, 1):
            interior &= np.roll(p, s, axis=ax)[1:-1, 1:-1, 1:-1]
    return keep & ~interior


def visual_hull(views: list[PrescanView], resolution: int, min_fraction: float, coarse: int = 40):
    """Carve the masks' visual hull. Returns (surface points [M, 3], all kept voxel centres [K, 3], voxel size).

    The search box is a cube around the cameras' common look-at point with the half-size of the median camera's
    field of view at that point (1.5×); a coarse pass finds the hull's bounding box, a second pass at
    ``resolution`` voxels along its longest side carves it finely."""
    cams = [v.camera for v in views]
    target, _ = look_at_point(cams)
    dist = np.array([np.linalg.norm(c.center - target) for c in cams])
    half = np.median(dist * np.array([min(c.width / (2 * c.fx), c.height / (2 * c.fy)) for c in cams])) * 1.5
    min_views = max(2, int(np.ceil(0.25 * len(views))))
    lo, hi = target - half, target + half
    _, keep = _carve(views, lo, hi, coarse, min_fraction, min_views)
    if not keep.any():
        raise ValueError("visual hull is empty: the pre-scan masks do not agree on any 3D region")
    idx = np.argwhere(keep)
    vox = (hi - lo) / coarse
    lo2 = lo + (idx.min(0) - 1) * vox
    hi2 = lo + (idx.max(0) + 2) * vox
    size = float((hi2 - lo2).max()) / resolution
    res_axes = np.maximum(np.ceil((hi2 - lo2) / size).astype(int), 1)
    # carve on a cube grid of the finest axis count (cells of edge ``size``), then crop to the box
    r = int(res_axes.max())
    grid, keep = _carve(views, lo2, lo2 + size * r, r, min_fraction, min_views)
    surf = _surface(keep)
    return grid[surf], grid[keep], size


def _hull_colors(views: list[PrescanView], pts: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Colour of each point from the view that looks most directly at it from outside (camera direction closest
    to the point's outward direction from ``centre``) among views where it falls inside the mask."""
    out_dir = pts - centre
    out_dir /= np.maximum(np.linalg.norm(out_dir, axis=1, keepdims=True), 1e-12)
    best = np.full(len(pts), -np.inf)
    cols = np.full((len(pts), 3), 0.5, np.float32)
    for v in views:
        cam = v.camera
        uv, z = project(pts, cam.K, cam.w2c)
        u, r = np.rint(uv[:, 0]), np.rint(uv[:, 1])
        ok = (z > 0) & (u >= 0) & (u < cam.width) & (r >= 0) & (r < cam.height)
        ui, ri = np.where(ok, u, 0).astype(np.int64), np.where(ok, r, 0).astype(np.int64)
        ok &= v.mask[ri, ui] > 0.5
        d = cam.center - pts
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        score = np.where(ok, np.einsum("ij,ij->i", d, out_dir), -np.inf)
        better = score > best
        best[better] = score[better]
        cols[better] = v.image[ri[better], ui[better]]
    return cols


def init_from_hull(
    views: list[PrescanView],
    budget: int,
    rng: np.random.Generator,
    resolution: int,
    min_fraction: float,
    background_points: int = 0,
) -> GaussianSet:
    """``budget`` Gaussians on the surface voxels of the masks' visual hull (jittered within their voxel, fg = 1), plus
    ``background_points`` fg = 0 Gaussians on a sphere enclosing the cameras (for scenes whose background is not
    a plain colour), coloured with the images' mean background colour."""
    surf, kept, size = visual_hull(views, resolution, min_fraction)
    n = max(budget - background_points, 1)  # fewer surface voxels than that: several jittered copies of each
    pts = surf[rng.choice(len(surf), n, replace=n > len(surf))] + rng.uniform(-0.5, 0.5, (n, 3)) * size
    cols = _hull_colors(views, pts, kept.mean(0))
    fg = np.ones(n)
    if background_points > 0:
        centre, radius = camera_extent([v.camera for v in views])
        d = rng.normal(size=(background_points, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        bg_pts = centre + d * radius * 2.0
        bg_col = np.mean(
            [v.image[v.mask <= 0.5].mean(0) if (v.mask <= 0.5).any() else np.full(3, 0.5) for v in views], axis=0
        )
        pts = np.concatenate([pts, bg_pts])
        cols = np.concatenate([cols, np.repeat(bg_col[None], background_points, 0)])
        fg = np.concatenate([fg, np.zeros(background_points)])
    return make_gaussians(pts, cols, fg)


def initialise(
    views: list[PrescanView],
    mode: str,
    budget: int,
    rng: np.random.Generator,
    plain_background: bool,
    hull_resolution: int,
    hull_min_fraction: float,
) -> tuple[GaussianSet, str]:
    """Pick the initialisation (``auto``: depth when every view has depth, else hull) → (at most ``budget``
    Gaussians, the mode used). Without a ``plain_background`` a hull spends a fifth of the budget on background
    Gaussians."""
    if mode not in ("auto", "depth", "hull"):
        raise ValueError(f"init must be auto|depth|hull, got {mode!r}")
    if mode == "auto":
        mode = "depth" if all(v.depth is not None and (v.depth > 0).any() for v in views) else "hull"
    if mode == "depth":
        return init_from_depth(views, budget, rng), mode
    bg = 0 if plain_background else budget // 5
    return init_from_hull(views, budget, rng, hull_resolution, hull_min_fraction, bg), mode

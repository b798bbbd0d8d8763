"""A user's trained 3D Gaussian Splatting PLY as the pre-scan model (``prescan_3dgs.provider: ply``).

The PLY is the INRIA layout (graphdeco-inria/gaussian-splatting ``point_cloud.ply``): ``x y z``, ``f_dc_0..2``,
``f_rest_*`` (3·((d+1)² − 1) of them for SH degree d), ``opacity`` (logit), ``scale_0..2`` (log) and ``rot_0..3``
(w, x, y, z). drops' Gaussians are view-independent, so the DC term gives the colour and higher SH bands are
dropped. A foreign PLY has no foreground probability: a Gaussian is foreground in the fraction of the pre-scan
views, among those whose image its centre projects into, where it lands inside the object mask
(:func:`foreground_from_masks`; > 0.5 = foreground in most views).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from drops_core.bounds import MAX_COORDINATE
from drops_core.errors import InputError
from drops_core.gaussians import PLY_FIELDS, PLY_NORMALS, GaussianSet

REQUIRED = tuple(f for f in PLY_FIELDS if f not in PLY_NORMALS)


def sh_degree(num_rest: int) -> int | None:
    """SH degree from the number of ``f_rest_*`` fields (0, 9, 24, 45, … → 0, 1, 2, 3, …); None if not one."""
    for d in range(0, 8):
        if 3 * ((d + 1) ** 2 - 1) == num_rest:
            return d
    return None


def load_3dgs_ply(path) -> tuple[GaussianSet, int]:
    """Read an INRIA-layout 3DGS PLY → (GaussianSet with fg = 1, the file's SH degree); a file that is not one
    raises :class:`InputError` naming what is missing."""
    from plyfile import PlyData

    path = Path(path)
    if not path.is_file():
        raise InputError(f"prescan_3dgs.path {path}: file not found (a trained 3DGS point_cloud.ply)")
    try:
        ply = PlyData.read(str(path))
    except Exception as e:  # plyfile raises several types on malformed headers / bodies
        raise InputError(f"{path}: not a readable PLY ({e})") from None
    if "vertex" not in [el.name for el in ply.elements]:
        raise InputError(f"{path}: not a 3DGS PLY (no 'vertex' element)")
    names = set(ply["vertex"].data.dtype.names)
    missing = [k for k in REQUIRED if k not in names]
    if missing:
        raise InputError(
            f"{path}: not a 3DGS PLY (missing {', '.join(missing)}; the INRIA layout has x y z "
            f"f_dc_0..2 f_rest_* opacity scale_0..2 rot_0..3)"
        )
    rest = sum(1 for n in names if n.startswith("f_rest_"))
    degree = sh_degree(rest)
    if degree is None:
        raise InputError(f"{path}: {rest} f_rest_* fields is no SH degree (expected 0, 9, 24 or 45)")
    if len(ply["vertex"].data) == 0:
        raise InputError(f"{path}: the PLY has no Gaussians")
    g = GaussianSet.load_ply(path)
    if not all(torch.isfinite(t).all() for t in (g.means, g.scales, g.opacities, g.colors, g.quats)):
        raise InputError(f"{path}: non-finite values in the Gaussians (NaN / inf)")
    if float(g.means.abs().max()) > MAX_COORDINATE:
        raise InputError(f"{path}: Gaussian positions beyond ±{MAX_COORDINATE:g} scene units (metres)")
    return g, degree


def foreground_from_masks(means: np.ndarray, cameras: list, masks: list) -> np.ndarray:
    """Per Gaussian [N] the fraction of the views (``cameras`` with [H, W] ``masks``, > 0.5 = object) whose image
    its centre projects into (in front of the camera) where it falls inside the mask; 0 where it is in none."""
    from drops_core.cameras import project

    means = np.asarray(means, dtype=np.float64)
    inside = np.zeros(len(means))
    seen = np.zeros(len(means))
    for cam, m in zip(cameras, masks):
        uv, z = project(means, cam.K, cam.w2c)
        col, row = np.round(uv[:, 0]).astype(np.int64), np.round(uv[:, 1]).astype(np.int64)
        ok = (z > 0) & (col >= 0) & (col < cam.width) & (row >= 0) & (row < cam.height)
        seen += ok
        hit = np.zeros(len(means), dtype=bool)
        hit[ok] = np.asarray(m)[row[ok], col[ok]] > 0.5
        inside += hit
    return np.where(seen > 0, inside / np.maximum(seen, 1), 0.0)


def gaussians_from_ply(path, cameras: list, masks: list, scale: float = 1.0):
    """The PLY as a pre-scan GaussianSet (positions and sizes times ``scale``, the scene's metres per model unit)
    with the foreground probability from the masks → (GaussianSet, SH degree of the file)."""
    g, degree = load_3dgs_ply(path)
    if scale != 1.0:
        g = GaussianSet(g.means * scale, g.quats, g.scales * scale, g.opacities, g.colors, g.fg)
    fg = foreground_from_masks(g.means.numpy(), cameras, masks)
    g.fg = torch.from_numpy(fg.astype(np.float32))
    return g, degree

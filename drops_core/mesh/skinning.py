"""Mesh vertices moved by the fitted motion: linear blend skinning over the rigid motions of driver Gaussians.

Driver j (a canonical Gaussian: centre c_j, orientation q_j) is at frame t at m_tj with orientation q_tj; its rigid
motion canonical → t is x ↦ R_tj (x − c_j) + m_tj with R_tj = R(q_tj) R(q_j)ᵀ. A vertex x with drivers j ∈ N(x)
(its ``k`` nearest) and weights w_j ∝ 1 / (d_j² + ε) (Σ w = 1) moves to Σ_j w_j (R_tj (x − c_j) + m_tj).

Drivers (``method``): ``lbs`` — every foreground Gaussian (skinning to the nearest Gaussians); ``bones`` — the
coarse Gaussians only (a farthest-point sample of ``bone_fraction`` of the foreground, at least ``min_bones``), as
bones. :func:`holdout_error` measures which follows the Gaussians better (bench/animated_mesh.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drops_core.errors import DropsError
from drops_core.quaternion import quat_to_matrix_numpy

METHODS = ("lbs", "bones")
EPS = 1e-10  # m², keeps the weight finite on a driver's centre


@dataclass
class Drivers:
    centres: np.ndarray  # [n, 3] canonical centres
    rotations: np.ndarray  # [T, n, 3, 3] canonical → frame t
    positions: np.ndarray  # [T, n, 3] centres at frame t


@dataclass
class Skin:
    index: np.ndarray  # [V, k] driver indices
    weight: np.ndarray  # [V, k] weights, rows sum to 1


def drivers(model, ids: np.ndarray) -> Drivers:
    """The rigid motions of Gaussians ``ids`` [n] of ``model`` (a DynamicModel) at every frame."""
    c = model.canonical
    q0 = c.quats.detach().cpu().numpy().astype(np.float64)[ids]  # [n, 4]
    qt = model.quats.detach().cpu().numpy().astype(np.float64)[:, ids]  # [T, n, 4]
    R0, Rt = quat_to_matrix_numpy(q0), quat_to_matrix_numpy(qt)  # normalised there
    return Drivers(
        centres=c.means.detach().cpu().numpy().astype(np.float64)[ids],
        rotations=Rt @ np.swapaxes(R0, -1, -2)[None],
        positions=model.means.detach().cpu().numpy().astype(np.float64)[:, ids],
    )


def driver_ids(model, method: str, fg_threshold: float, bone_fraction: float, min_bones: int, exclude=None):
    """[n] the driver Gaussians of ``method`` (module docstring), never those in ``exclude``."""
    if method not in METHODS:
        raise DropsError(f"export.mesh_skinning {method!r}: expected one of {', '.join(METHODS)}")
    fg = model.canonical.fg.detach().cpu().numpy() >= fg_threshold
    if exclude is not None:
        fg[exclude] = False
    ids = np.nonzero(fg)[0]
    if len(ids) == 0:
        raise DropsError(f"no foreground Gaussians (fg >= {fg_threshold}) to drive the mesh")
    if method == "bones":
        n = min(len(ids), max(int(min_bones), int(round(bone_fraction * len(ids)))))
        ids = ids[farthest_points(model.canonical.means.detach().cpu().numpy()[ids], n)]
    return ids


def farthest_points(points: np.ndarray, n: int) -> np.ndarray:
    """[n] indices of a farthest-point sample of ``points`` [N, 3], starting from the one nearest their mean."""
    p = np.asarray(points, np.float64)
    out = np.empty(n, np.int64)
    out[0] = int(np.argmin(np.linalg.norm(p - p.mean(0), axis=1)))
    d = np.linalg.norm(p - p[out[0]], axis=1)
    for i in range(1, n):
        out[i] = int(np.argmax(d))
        d = np.minimum(d, np.linalg.norm(p - p[out[i]], axis=1))
    return out


def bind(vertices: np.ndarray, drv: Drivers, k: int) -> Skin:
    """Each vertex [V, 3] bound to its ``k`` nearest drivers with normalised inverse-square-distance weights."""
    from scipy.spatial import cKDTree

    k = min(int(k), len(drv.centres))
    d, i = cKDTree(drv.centres).query(vertices, k=k)
    d, i = d.reshape(len(vertices), k), i.reshape(len(vertices), k)
    w = 1.0 / (d * d + EPS)
    return Skin(i, w / w.sum(1, keepdims=True))


def animate(vertices: np.ndarray, drv: Drivers, skin: Skin) -> np.ndarray:
    """[T, V, 3] float64: the skinned vertex positions at every frame (module docstring)."""
    T = drv.positions.shape[0]
    out = np.empty((T, len(vertices), 3), np.float64)
    rel = vertices[:, None, :] - drv.centres[skin.index]  # [V, k, 3]
    for t in range(T):
        moved = np.einsum("vkij,vkj->vki", drv.rotations[t][skin.index], rel) + drv.positions[t][skin.index]
        out[t] = (skin.weight[..., None] * moved).sum(1)
    return out


def skin_mesh(model, vertices, method: str, k: int, fg_threshold: float, bone_fraction: float, min_bones: int):
    """[T, V, 3]: mesh ``vertices`` (canonical pose) moved by ``model``'s fitted motion with ``method``."""
    drv = drivers(model, driver_ids(model, method, fg_threshold, bone_fraction, min_bones))
    return animate(np.asarray(vertices, np.float64), drv, bind(np.asarray(vertices, np.float64), drv, k))


def holdout_error(model, method: str, k: int, fg_threshold: float, bone_fraction: float, min_bones: int, seed=0):
    """Mean distance (m) between held-out foreground Gaussians' fitted trajectories and where ``method`` moves their
    canonical centres when driven by the other Gaussians: 10 % of the foreground held out, every frame."""
    fg = np.nonzero(model.canonical.fg.detach().cpu().numpy() >= fg_threshold)[0]
    rng = np.random.default_rng(seed)
    held = rng.choice(fg, size=max(1, len(fg) // 10), replace=False)
    drv = drivers(model, driver_ids(model, method, fg_threshold, bone_fraction, min_bones, exclude=held))
    x = model.canonical.means.detach().cpu().numpy().astype(np.float64)[held]
    pred = animate(x, drv, bind(x, drv, k))
    true = model.means.detach().cpu().numpy().astype(np.float64)[:, held]
    return float(np.linalg.norm(pred - true, axis=-1).mean())

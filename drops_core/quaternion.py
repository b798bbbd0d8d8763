"""Quaternions: the one implementation of the rotation helpers used by the renderer, the 3DGS densifier and the
motion models, and a NumPy rotation for the viewer.

Conventions: quaternions are (w, x, y, z), Hamilton product, ``q ⊗ p`` applies ``p`` first; rotating a point is
``v' = q v q*``.  All functions broadcast over leading dims.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

NORM_EPS = 1e-12  # smallest norm a quaternion is divided by in quat_normalize (same as torch's F.normalize)


def quat_normalize(q: Tensor, eps: float | None = NORM_EPS) -> Tensor:
    """q [..., 4] -> unit quaternion [..., 4].

    The norm is clamped to at least ``eps``; ``eps=None`` divides by the plain norm (a zero quaternion then gives
    NaN), which is the arithmetic the projection has always used."""
    norm = q.norm(dim=-1, keepdim=True)
    return q / (norm if eps is None else norm.clamp(min=eps))


def quat_multiply(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product a ⊗ b, [..., 4] x [..., 4] -> [..., 4] (rotation b, then a)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def quat_conjugate(q: Tensor) -> Tensor:
    """q* [..., 4] (the inverse of a unit quaternion)."""
    return q * q.new_tensor([1.0, -1.0, -1.0, -1.0])


def unit_quat_to_matrix(q: Tensor) -> Tensor:
    """Unit quaternion [..., 4] -> rotation matrix [..., 3, 3]; ``q`` is used as given (not normalised)."""
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(q.shape[:-1] + (3, 3))


def quat_to_matrix(q: Tensor, eps: float | None = NORM_EPS) -> Tensor:
    """Quaternion [..., 4], not necessarily unit -> rotation matrix [..., 3, 3] (normalises first, see
    :func:`quat_normalize` for ``eps``)."""
    return unit_quat_to_matrix(quat_normalize(q, eps))


def quat_from_matrix(rot: Tensor) -> Tensor:
    """Rotation matrices [..., 3, 3] -> unit quaternions [..., 4] (w, x, y, z) with w >= 0.

    Shepperd's method: of the four candidate formulas the one with the largest pivot (4w^2, 4x^2, 4y^2 or 4z^2)
    is used, so the result is accurate for every rotation, 180-degree turns included.
    """
    m = rot
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    pivots = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    d21, d02, d10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    s21, s02, s10 = m[..., 2, 1] + m[..., 1, 2], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 0] + m[..., 0, 1]
    candidates = torch.stack(
        [
            torch.stack([pivots[..., 0], d21, d02, d10], -1),
            torch.stack([d21, pivots[..., 1], s10, s02], -1),
            torch.stack([d02, s10, pivots[..., 2], s21], -1),
            torch.stack([d10, s02, s21, pivots[..., 3]], -1),
        ],
        -2,
    )  # [..., 4 candidates, 4]
    best = pivots.argmax(-1)
    q = torch.gather(candidates, -2, best[..., None, None].expand(*best.shape, 1, 4))[..., 0, :]
    q = quat_normalize(q)
    return torch.where(q[..., :1] < 0, -q, q)


def quat_rotate(q: Tensor, v: Tensor) -> Tensor:
    """Rotate points v [..., 3] by unit quaternions q [..., 4] -> [..., 3].

    Uses v' = v + 2w (u × v) + 2 u × (u × v), u = (x, y, z); q must be unit length.
    """
    w, u = q[..., :1], q[..., 1:]
    uv = torch.cross(u, v, dim=-1)
    return v + 2.0 * (w * uv + torch.cross(u, uv, dim=-1))


def identity_quats(n: int, device=None, dtype=torch.float32) -> Tensor:
    """[n, 4] identity quaternions (1, 0, 0, 0)."""
    q = torch.zeros(n, 4, device=device, dtype=dtype)
    q[:, 0] = 1.0
    return q


def quat_to_matrix_numpy(q: np.ndarray) -> np.ndarray:
    """[..., 4] (w, x, y, z) quaternions (normalised here, norm clamped at ``NORM_EPS``) → [..., 3, 3] float64
    rotation matrices, in NumPy: the viewer's (no autograd, float64 for viser)."""
    q = np.asarray(q, np.float64)
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), NORM_EPS)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )

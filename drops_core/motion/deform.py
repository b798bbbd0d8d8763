"""The per-Gaussian rigid deformation (quaternions follow :mod:`drops_core.quaternion`'s conventions)."""

from __future__ import annotations

from torch import Tensor

from drops_core.quaternion import quat_multiply, quat_rotate


def deform(
    means: Tensor, quats_canon: Tensor, dq: Tensor, dt: Tensor, center: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """Apply per-Gaussian rigid motions.

    means [N, 3] canonical positions (world), quats_canon [N, 4] canonical orientations,
    dq [N, 4] unit rotation, dt [N, 3] translation (world units), center [3] or None.

    mu_t = R(dq) (mu - c) + c + dt,   q_t = dq ⊗ q_canon.

    The paper writes mu_t = R mu + dt (rotation about the world origin).  Rotating about
    the canonical bounding-box centre c is an exact reparametrisation (dt_paper =
    dt + (I - R) c) that decouples rotation from translation when the object is far
    from the origin; ``center=None`` gives the paper's form.
    """
    if center is None:
        means_t = quat_rotate(dq, means) + dt  # [N, 3]
    else:
        c = center.to(means)
        means_t = quat_rotate(dq, means - c) + c + dt  # [N, 3]
    quats_t = quat_multiply(dq, quats_canon)  # [N, 4]
    return means_t, quats_t

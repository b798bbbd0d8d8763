"""drops_core.quaternion: gradients (float64 gradcheck), identities, and bit-equality with the three helpers it
replaced (motion/deform.py, render/projection.py, prescan/densify.py), whose formulas are copied here verbatim."""

import pytest
import torch

from drops_core.quaternion import (
    identity_quats,
    quat_conjugate,
    quat_from_matrix,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    quat_to_matrix,
    unit_quat_to_matrix,
)
from drops_core.render.projection import covariance_3d

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _quats(n, seed, dtype=torch.float64):
    return torch.randn(n, 4, generator=torch.Generator().manual_seed(seed), dtype=dtype)


# ---------------------------------------------------------------- the replaced helpers, as they were (commit 4e2daaf)


def _old_deform_normalize(q, eps=1e-12):
    return q / q.norm(dim=-1, keepdim=True).clamp(min=eps)


def _old_deform_to_matrix(q):
    w, x, y, z = _old_deform_normalize(q).unbind(-1)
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


def _old_projection_to_rotmat(quats):
    q = quats / quats.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    R = torch.stack(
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
    )
    return R.reshape(q.shape[:-1] + (3, 3))


def _old_densify_to_rotmat(q):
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
        -1,
    ).reshape(*q.shape[:-1], 3, 3)


def _value_and_grad(fn, q):
    q = q.clone().requires_grad_(True)
    out = fn(q)
    (out * torch.linspace(-1, 1, out.numel(), dtype=out.dtype).reshape(out.shape)).sum().backward()
    return out.detach(), q.grad


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_call_sites_bit_identical_to_the_old_helpers(dtype):
    q = _quats(257, 0, dtype) * 3.0
    # motion/deform.py: quat_to_matrix normalised with the clamped norm
    for new, old in [
        (quat_to_matrix, _old_deform_to_matrix),
        (quat_normalize, _old_deform_normalize),
        # render/projection.py: divides by the plain norm
        (lambda x: quat_to_matrix(x, eps=None), _old_projection_to_rotmat),
    ]:
        (v_new, g_new), (v_old, g_old) = _value_and_grad(new, q), _value_and_grad(old, q)
        assert torch.equal(v_new, v_old) and torch.equal(g_new, g_old)
    # prescan/densify.py: normalises with F.normalize at the call site, then the unnormalised formula
    unit = torch.nn.functional.normalize(q, dim=-1)
    assert torch.equal(unit_quat_to_matrix(unit), _old_densify_to_rotmat(unit))
    # the projection's covariance uses the same rotation
    scales = torch.rand(257, 3, dtype=dtype, generator=torch.Generator().manual_seed(1))
    rot = _old_projection_to_rotmat(q) * scales[:, None, :]
    assert torch.equal(covariance_3d(q, scales), rot @ rot.transpose(-1, -2))


def test_densify_and_projection_use_the_module():
    import drops_core.prescan.densify as densify
    import drops_core.render.projection as projection

    assert densify.unit_quat_to_matrix is unit_quat_to_matrix
    assert projection.quat_to_matrix is quat_to_matrix


def test_zero_quaternion_eps_choice():
    zero = torch.zeros(1, 4, dtype=torch.float64)
    assert torch.equal(quat_normalize(zero), zero)  # clamped norm: stays zero
    assert torch.isnan(quat_normalize(zero, eps=None)).all()  # plain norm: 0 / 0


def test_gradcheck_float64():
    q, p = _quats(6, 1).requires_grad_(True), _quats(6, 2).requires_grad_(True)
    v = torch.randn(6, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(3), requires_grad=True)
    assert torch.autograd.gradcheck(quat_normalize, (q,))
    assert torch.autograd.gradcheck(lambda x: quat_normalize(x, eps=None), (q,))
    assert torch.autograd.gradcheck(quat_to_matrix, (q,))
    assert torch.autograd.gradcheck(unit_quat_to_matrix, (q,))
    assert torch.autograd.gradcheck(quat_multiply, (q, p))
    assert torch.autograd.gradcheck(quat_conjugate, (q,))
    assert torch.autograd.gradcheck(lambda a, b: quat_rotate(quat_normalize(a), b), (q, v))
    rot = quat_to_matrix(_quats(6, 4)).requires_grad_(True)
    assert torch.autograd.gradcheck(quat_from_matrix, (rot,))


def test_identities_float64():
    a, b = quat_normalize(_quats(50, 5)), quat_normalize(_quats(50, 6))
    v = torch.randn(50, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(7))
    rot_a = quat_to_matrix(a)
    torch.testing.assert_close(rot_a @ rot_a.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(50, 3, 3))
    torch.testing.assert_close(torch.linalg.det(rot_a), torch.ones(50, dtype=torch.float64))
    torch.testing.assert_close(quat_rotate(a, v), (rot_a @ v[..., None])[..., 0])
    torch.testing.assert_close(quat_to_matrix(quat_multiply(a, b)), rot_a @ quat_to_matrix(b))
    identity = identity_quats(50, dtype=torch.float64)
    torch.testing.assert_close(quat_multiply(a, quat_conjugate(a)), identity)
    q = quat_from_matrix(rot_a)
    assert (q[:, 0] >= 0).all()
    torch.testing.assert_close(q, torch.where(a[:, :1] < 0, -a, a))
    assert identity_quats(3).dtype == torch.float32 and identity_quats(3)[:, 0].eq(1).all()

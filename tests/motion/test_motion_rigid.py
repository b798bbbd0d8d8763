"""Rigid motion from 3D tracks (Procrustes, per-Gaussian interpolation), track lifting and the warm start."""

import math

import numpy as np
import pytest
import torch

from drops_core.canonical_grids import CanonicalGrids
from drops_core.dynamic import DynamicModel
from drops_core.evaluation.ceilings import motion_oracle_model, static_model
from drops_core.gaussians import GaussianSet
from drops_core.motion import FrameData, build_motion_model
from drops_core.motion.rigid import motion_from_tracks, weighted_procrustes
from drops_core.motion.warm_start import distill, lift_tracks, warm_start_motion
from drops_core.params.dmp_fit import ModelOptions
from drops_core.pipeline.config import stage_config
from drops_core.quaternion import quat_from_matrix, quat_normalize, quat_to_matrix

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _rot(axis, angle):
    axis = torch.as_tensor(axis, dtype=torch.float64)
    axis = axis / axis.norm()
    q = torch.cat([torch.tensor([math.cos(angle / 2)], dtype=torch.float64), math.sin(angle / 2) * axis])
    return quat_to_matrix(q)


def test_quat_from_matrix_round_trip_including_half_turns():
    g = torch.Generator().manual_seed(0)
    q = quat_normalize(torch.randn(500, 4, generator=g, dtype=torch.float64))
    q = torch.where(q[:, :1] < 0, -q, q)
    assert torch.allclose(quat_from_matrix(quat_to_matrix(q)), q, atol=1e-12)
    half = torch.eye(4, dtype=torch.float64)[1:]  # 180 degrees about x, y, z
    assert torch.allclose(quat_from_matrix(quat_to_matrix(half)), half, atol=1e-12)


def test_weighted_procrustes_recovers_a_known_motion_and_ignores_zero_weight_outliers():
    g = torch.Generator().manual_seed(1)
    src = torch.randn(5, 20, 3, generator=g, dtype=torch.float64)
    rot = torch.stack([_rot(torch.randn(3, generator=g), 0.3 + i) for i in range(5)])
    trans = torch.randn(5, 3, generator=g, dtype=torch.float64)
    dst = torch.einsum("bij,bkj->bki", rot, src) + trans[:, None]
    weight = torch.rand(5, 20, generator=g, dtype=torch.float64) + 0.1
    dst[:, :4] += 5.0  # outliers ...
    weight[:, :4] = 0.0  # ... with no weight
    r, t = weighted_procrustes(src, dst, weight, prior=0.0)
    assert torch.allclose(r, rot, atol=1e-9) and torch.allclose(t, trans, atol=1e-9)
    r_empty, t_empty = weighted_procrustes(src[:1], dst[:1], torch.zeros(1, 20, dtype=torch.float64))
    assert torch.allclose(r_empty[0], torch.eye(3, dtype=torch.float64)) and t_empty.abs().max() == 0


def _two_part_motion(points, frames):
    """Part A (x < 0) translates; part B (x >= 0) rotates about the joint at the origin: [T, N, 3]."""
    out = []
    for t in range(frames):
        a = 0.6 * t / (frames - 1)
        shift = torch.tensor([0.0, 0.05 * t, 0.0], dtype=torch.float64)
        moved_b = points @ _rot([0.0, 0.0, 1.0], a).T
        out.append(torch.where(points[:, :1] < 0, points, moved_b) + shift)
    return torch.stack(out)


def _box_surface(n, seed):
    g = torch.Generator().manual_seed(seed)
    p = torch.rand(n, 3, generator=g, dtype=torch.float64) * torch.tensor([1.0, 0.3, 0.3]) - torch.tensor(
        [0.5, 0.15, 0.15]
    )
    face = torch.randint(3, (n,), generator=g) + 1  # push each point onto a y or z face
    axis = torch.where(face == 3, 2, 1)
    side = torch.where(torch.rand(n, generator=g) < 0.5, -0.15, 0.15).to(torch.float64)
    p[torch.arange(n), axis] = side
    return p


def test_motion_from_tracks_follows_an_articulated_motion():
    T = 6
    tracks = _box_surface(600, seed=2)
    points = _box_surface(2000, seed=3)
    truth = _two_part_motion(points, T)
    xyz = _two_part_motion(tracks, T)
    weight = torch.ones(T, len(tracks), dtype=torch.float64)
    weight[3:, ::3] = 0.0  # some tracks unobserved late
    motion = motion_from_tracks(points, xyz, weight, k=12, robust_scale=0.01)
    err = (motion.apply(points).double() - truth).norm(dim=-1)  # [T, N]
    away = points[:, 0].abs() > 0.05  # not at the joint itself
    assert err[0].max() < 1e-6  # frame 0 is the identity
    assert err[:, away].median() < 1e-4 and err[:, away].quantile(0.95) < 2e-3
    assert err.median() < 1e-3 and err.quantile(0.99) < 0.05  # the box tears at the joint itself


def _plane_frame(t, shift_x, size=32):
    """A fronto-parallel plane at z = 2 m (camera at the origin), the object mask everywhere."""
    K = torch.tensor([[30.0, 0, 15.5], [0, 30.0, 15.5], [0, 0, 1]])
    depth = torch.full((size, size), 2.0)
    query = torch.tensor([[10.0, 12.0], [20.0, 8.0], [15.5, 15.5]])
    track = query + torch.tensor([shift_x * 30.0 / 2.0, 0.0])  # a world shift of shift_x metres
    return FrameData(
        t=t,
        image=torch.zeros(size, size, 3),
        K=K,
        w2c=torch.eye(4),
        mask=torch.ones(size, size, dtype=torch.bool),
        depth=depth,
        video_K=K.expand(2, 3, 3),
        video_w2c=torch.eye(4).expand(2, 4, 4),
        query_xy=query,
        query_frame=torch.zeros(3, dtype=torch.long),
        track_xy=track,
        visible=torch.tensor([True, True, False]),
        confidence=torch.ones(3),
    )


def test_lift_tracks_back_projects_with_depth_and_drops_invisible_cells():
    frames = [_plane_frame(0, 0.0), _plane_frame(1, 0.1)]
    frames[0].track_xy = frames[0].query_xy.clone()
    lifted = lift_tracks(frames)
    assert lifted.xyz.shape == (2, 3, 3)
    assert torch.allclose(lifted.xyz[0, 2], torch.tensor([0.0, 0.0, 2.0]), atol=1e-5)
    assert torch.allclose(lifted.xyz[1, :2] - lifted.xyz[0, :2], torch.tensor([0.1, 0.0, 0.0]).expand(2, 3), atol=1e-5)
    assert lifted.weight[1].tolist() == [1.0, 1.0, 0.0]
    frames[1].depth = None
    assert lift_tracks(frames) is None


def _grids():
    V, H, W = 2, 12, 12
    ys, xs = torch.meshgrid(torch.linspace(-0.4, 0.4, H), torch.linspace(-0.4, 0.4, W), indexing="ij")
    pos = torch.stack([xs, ys, torch.zeros_like(xs)], -1)[None].repeat(V, 1, 1, 1)
    pos[1, ..., 2] = 0.1
    return CanonicalGrids.from_tensors(pos, torch.ones(V, H, W, dtype=torch.bool), scales=torch.full((V, H, W), 0.02))


def _rigid_motion_targets(model, T):
    """A known rigid motion (rotation about z + translation) of the model's canonical Gaussians as tracks."""
    pts = model.canon_means.double()
    xyz = torch.stack([pts @ _rot([0, 0, 1], 0.3 * t).T + torch.tensor([0.05 * t, 0, 0]) for t in range(T)])
    return xyz


@pytest.mark.parametrize("kind", ["dmp", "mlp", "direct"])
def test_distill_fits_each_motion_model_to_a_known_motion(kind):
    T = 3
    grids = _grids()
    torch.manual_seed(0)
    model = build_motion_model(kind, grids, T, ModelOptions())
    xyz = _rigid_motion_targets(model, T)
    motion = motion_from_tracks(model.canon_means, xyz, torch.ones(T, xyz.shape[1]), k=8)
    history = distill(model, motion, iterations=150, lr=5e-3, length_scale=grids.bbox()[1], seed=0)
    with torch.no_grad():
        err = torch.stack([(model.deformed(t)[0].double() - xyz[t]).norm(dim=-1) for t in range(T)])
    if kind == "direct":
        assert history == [] and err.max() < 1e-4  # held exactly (float32)
    else:
        assert history[-1] < 0.2 * history[0]
        assert err.median() < 0.02  # 2 cm on a 0.8 m object


def test_warm_start_without_depth_is_none():
    grids = _grids()
    model = build_motion_model("direct", grids, 2, ModelOptions())
    frames = [_plane_frame(0, 0.0), _plane_frame(1, 0.1)]
    frames[1].depth = None
    assert warm_start_motion(model, frames, length_scale=1.0, config=stage_config("dmp_fit")) is None


def test_static_and_oracle_references():
    T = 4
    pts = _box_surface(300, seed=4).float()
    n = len(pts)
    canon = GaussianSet(
        pts,
        torch.tensor([1.0, 0, 0, 0]).repeat(n, 1),
        torch.full((n, 3), 0.01),
        torch.ones(n),
        torch.rand(n, 3),
        torch.ones(n),
    )
    fitted = DynamicModel(canon, pts[None].repeat(T, 1, 1) + 0.3, canon.quats[None].repeat(T, 1, 1))
    gt = _two_part_motion(_box_surface(500, seed=5), T).numpy()
    gt[2, :10] = np.nan  # missing cells are allowed
    still = static_model(fitted)
    assert torch.equal(still.means[3], pts)
    oracle = motion_oracle_model(fitted, gt)
    truth = _two_part_motion(pts.double(), T)
    err = (oracle.means.double() - truth).norm(dim=-1)
    assert err[:, pts[:, 0].abs() > 0.05].median() < 1e-3
    assert torch.allclose(oracle.quats.norm(dim=-1), torch.ones(T, n), atol=1e-5)

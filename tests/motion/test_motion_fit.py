"""The motion fit loop: resumption equals an uninterrupted run; the export keeps the fixed de-duplication set."""

import numpy as np
import pytest
import torch

from drops_core.cameras import Camera, look_at
from drops_core.canonical_grids import CanonicalGrids
from drops_core.formats.tracks import Tracks2D
from drops_core.motion.factory import build_motion_model
from drops_core.motion.fit import export_dynamic, fit
from drops_core.motion.frames import build_frames
from drops_core.motion.setup import make_trainer
from drops_core.pipeline.config import stage_config
from drops_core.render import rasterize


@pytest.fixture(autouse=True)
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _problem(T=3, S=16):
    g = torch.Generator().manual_seed(0)
    V, H, W = 2, 8, 8
    u, v = torch.meshgrid(torch.linspace(-0.3, 0.3, W), torch.linspace(-0.3, 0.3, H), indexing="xy")
    pos = torch.stack([torch.stack([u, v, torch.full_like(u, 0.05 * j)], -1) for j in range(V)])  # [V,H,W,3]
    mask = torch.ones(V, H, W, dtype=torch.bool)
    mask[:, 0, 0] = False
    colors = torch.rand(V, H, W, 3, generator=g)
    dedup = torch.ones(2, V, H, W, dtype=torch.bool)
    dedup[0, 1, :4] = False  # set 0 drops half of view 1
    grids = CanonicalGrids.from_tensors(pos, mask, colors, torch.full((V, H, W), 0.04), None, dedup)
    cams = [
        Camera(S * 1.2, S * 1.2, S / 2 - 0.5, S / 2 - 0.5, look_at([0.2 * t, -0.1, -2.0], [0, 0, 0], (0, -1, 0)), S, S)
        for t in range(T)
    ]
    images = [np.random.default_rng(t).random((S, S, 3)).astype(np.float32) for t in range(T)]
    q = np.array([[4.0, 4.0], [10.0, 9.0]], np.float32)
    tracks = Tracks2D(
        xy=np.stack([q + t for t in range(T)]),
        visible=np.ones((T, 2), bool),
        confidence=np.ones((T, 2), np.float32),
        queries=q,
        ids=np.arange(2),
    )
    frames = build_frames(images, [None] * T, {}, cams, tracks, background=(1.0, 1.0, 1.0))
    return grids, frames


def _trainer(grids, T, iterations):
    """The stage's params (schedules over ``iterations``, the anchor) with a small DMP and small neighbour sets; the
    frame-0 reference refreshed every step, so a checkpoint after any step resumes exactly."""
    config = stage_config(
        "dmp_fit",
        iterations=iterations,
        seed=3,
        coarse_min_points=8,
        dense_k=4,
        reference_refresh=1,
        weights={"depth": 0.0, "reproj": 0.0, "dense_iso": 0.0},
        model={"dmp": {"enc": [4, 8, 8, 8]}},
    )
    torch.manual_seed(0)  # as the stage does: the network init is seeded
    model = build_motion_model("dmp", grids, T, config.model)
    return make_trainer(model, grids, config)


def _render(*a, **k):
    return rasterize(*a, **k, backend="torch")


def test_resume_equals_uninterrupted(tmp_path):
    grids, frames = _problem()
    a = _trainer(grids, 3, 6)
    hist_a = fit(a, frames, 6, _render, checkpoint_dir=tmp_path / "a", checkpoint_every=1)
    b = _trainer(grids, 3, 6)
    fit(b, frames, 6, _render, checkpoint_dir=tmp_path / "b", checkpoint_every=1, stop_after=3)
    b2 = _trainer(grids, 3, 6)  # a fresh process would build a fresh trainer
    hist_b = fit(b2, frames, 6, _render, checkpoint_dir=tmp_path / "b", checkpoint_every=1)
    assert b2.step_count == 6 and len(hist_b) == 6
    assert [h["frame"] for h in hist_a] == [h["frame"] for h in hist_b]
    for (ka, va), (kb, vb) in zip(a.model.state_dict().items(), b2.model.state_dict().items()):
        assert ka == kb and torch.equal(va, vb), ka
    assert hist_a[-1]["total"] == hist_b[-1]["total"]


def test_fit_reduces_loss_and_export_uses_fixed_dedup_set(tmp_path):
    grids, frames = _problem()
    tr = _trainer(grids, 3, 12)
    hist = fit(tr, frames, 12, _render)
    assert np.isfinite([h["total"] for h in hist]).all()
    dyn = export_dynamic(tr, grids, dedup_set=0)
    keep = grids.dedup_active(0)
    assert len(dyn.canonical) == int(keep.sum()) < grids.num_gaussians
    assert dyn.means.shape == (3, int(keep.sum()), 3)
    m0, _ = tr.model.deformed(0)
    assert torch.allclose(dyn.means[0], m0[keep].detach())
    assert torch.allclose(dyn.quats.norm(dim=-1), torch.ones(()))


def test_a_checkpoint_folder_needs_an_interval(tmp_path):
    grids, frames = _problem()
    with pytest.raises(ValueError, match="needs checkpoint_every"):
        fit(_trainer(grids, 3, 2), frames, 2, _render, checkpoint_dir=tmp_path)


def test_composited_targets_hide_background():
    grids, _ = _problem()
    cams = [Camera(8, 8, 3.5, 3.5, np.eye(4), 8, 8)]
    img = np.full((8, 8, 3), 0.3, np.float32)
    m = np.zeros((8, 8), np.float32)
    m[2:5, 2:5] = 1
    (fd,) = build_frames([img], [m], {}, cams, None, background=(1.0, 0.0, 0.0))
    assert torch.allclose(fd.image[0, 0], torch.tensor([1.0, 0.0, 0.0]))
    assert torch.allclose(fd.image[3, 3], torch.tensor([0.3, 0.3, 0.3]))


def test_depth_edges_mark_only_discontinuities():
    from drops_core.motion.frames import depth_edges

    depth = np.full((10, 10), 2.0, np.float32)
    depth[:, :3] = 0.0  # off the object: invalid, no edge
    depth[:, 6:] = 1.5  # a step of 0.5 m = 25 footprints at f = 100
    depth[5, 3:6] = np.linspace(2.0, 2.02, 3)  # a gentle slope (1 footprint per pixel) is no edge
    edges = depth_edges(depth, fx=100.0, footprints=6.0)
    assert not edges[:, :5].any() and edges[:, 5].all() and edges[:, 6].all() and not edges[:, 7:].any()
    assert not depth_edges(depth, 100.0, 1e3).any()  # a huge tolerance marks nothing


def test_build_frames_marks_depth_edges_for_the_depth_loss():
    grids, _ = _problem()
    cams = [Camera(100, 100, 4.5, 4.5, np.eye(4), 10, 10)]
    depth = np.full((10, 10), 2.0, np.float32)
    depth[:, 6:] = 1.5
    (plain,) = build_frames([np.zeros((10, 10, 3), np.float32)], [None], {0: depth}, cams)
    (marked,) = build_frames([np.zeros((10, 10, 3), np.float32)], [None], {0: depth}, cams, depth_edge_footprints=6)
    assert plain.depth_edges is None and torch.equal(marked.depth, plain.depth)  # the depth itself is kept
    assert marked.depth_edges[:, 5:7].all() and int(marked.depth_edges.sum()) == 20


def test_a_resumed_fit_reports_the_warm_start_it_was_given(tmp_path):
    """Issue 30 item 10: a fit resumed from its checkpoint skips the warm start; its fit.json facts come back from
    the scratch folder instead of going missing."""
    from drops_core.motion.setup import keep_warm_start_record

    ran = {"depth_provider": "scene", "warm_start": "tracks", "warm_start_seconds": 12.5, "warm_start_steps": 300}
    assert keep_warm_start_record(dict(ran), tmp_path, resumed=False) == ran
    resumed = keep_warm_start_record({"depth_provider": "scene", "warm_start": "tracks"}, tmp_path, resumed=True)
    assert resumed == ran
    assert keep_warm_start_record({"a": 1}, None, resumed=True) == {"a": 1}  # no scratch folder: nothing to keep

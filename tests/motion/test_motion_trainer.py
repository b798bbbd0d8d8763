"""MotionTrainer: exact resume, loss switches, a toy fit (with a differentiable test double)."""

import io

import numpy as np
import pytest
import torch

from drops_core.errors import DropsError
from drops_core.motion import FrameData, build_motion_model
from drops_core.motion.objective import track_scale_pixels
from drops_core.motion.setup import make_trainer as trainer_for
from drops_core.pipeline.config import stage_config
from tests.helpers.motion_toys import soft_splat_render_fn, toy_problem

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tiny tensors (tests/conftest.py)


# constant learning rate and weights, the frame-0 reference refreshed every step, no anchor: the plain trainer the
# tests below start from (each sets what it tests)
PLAIN = {"lr_final_factor": 1.0, "anneal": {"track": 1.0, "reproj": 1.0}, "reference_refresh": 1}


def make_trainer(grids, T, kind="dmp", weights=None, **params):
    """A trainer with the stage's params (pipeline.yaml), the toy's small neighbour structures, PLAIN and
    ``params`` / ``weights`` overlaid."""
    config = stage_config(
        "dmp_fit",
        seed=7,
        coarse_min_points=16,
        dense_k=8,
        beta=2000.0,
        weights={"anchor": 0.0, **(weights or {})},
        **{**PLAIN, **params},
    )
    torch.manual_seed(123)  # network init
    model = build_motion_model(kind, grids, T, config.model)
    return trainer_for(model, grids, config)


def run(trainer, frames, n):
    for _ in range(n):
        trainer.step(frames[trainer.sample_frame()], soft_splat_render_fn)


def test_resume_equivalence():
    grids, frames = toy_problem()
    a = make_trainer(grids, len(frames))
    run(a, frames, 10)

    b = make_trainer(grids, len(frames))
    run(b, frames, 5)
    buf = io.BytesIO()
    torch.save(b.state_dict(), buf)
    buf.seek(0)
    c = make_trainer(grids, len(frames))
    c.load_state_dict(torch.load(buf, weights_only=True))
    run(c, frames, 5)
    assert c.step_count == a.step_count == 10
    for (n1, p1), (n2, p2) in zip(a.model.state_dict().items(), c.model.state_dict().items()):
        assert n1 == n2 and torch.equal(p1, p2), n1
    assert torch.equal(a.generator.get_state(), c.generator.get_state())


def test_all_terms_and_zero_weight_disables():
    grids, frames = toy_problem()
    tr = make_trainer(grids, len(frames))
    rep = tr.step(frames[2], soft_splat_render_fn)
    assert set(rep) == {"l1", "ssim", "depth", "track", "reproj", "coarse_iso", "dense_iso", "rigid", "total"}
    # at the identity init the regularisers vanish and the track error is the GT shift
    assert rep["coarse_iso"] == rep["dense_iso"] == rep["rigid"] == 0.0
    assert abs(rep["track"] - (0.08 + 0.04) * 8) < 0.1
    tr2 = make_trainer(grids, len(frames), weights={"track": 0, "reproj": 0, "dense_iso": 0})
    rep2 = tr2.step(frames[2], soft_splat_render_fn)
    assert not {"track", "reproj", "dense_iso"} & set(rep2) and "rigid" in rep2


def test_toy_fit_reduces_loss():
    grids, frames = toy_problem()
    tr = make_trainer(grids, len(frames), kind="direct", lr=2e-2, weights={"ssim": 0, "depth": 10, "reproj": 10})
    first = tr.step(frames[3], soft_splat_render_fn)["total"]
    for _ in range(30):
        last = tr.step(frames[3], soft_splat_render_fn)["total"]
    assert last < 0.5 * first


def test_track_loss_skips_queries_the_model_does_not_cover():
    """A query pixel with no rendered Gaussian at frame 0 has no point to move: it must not enter the track loss
    (its empty feature would otherwise project to the image origin)."""
    grids, frames = toy_problem()
    tr = make_trainer(grids, len(frames))
    rng = tr.generator.get_state()  # the same de-duplication set for both evaluations
    with torch.no_grad():
        base = tr.losses(frames[2], soft_splat_render_fn)["track"]
    tr.generator.set_state(rng)
    f = frames[2]
    extra = FrameData(
        **{
            **vars(f),
            "query_xy": torch.cat([f.query_xy, torch.tensor([[15.0, 0.0]])]),
            "track_xy": torch.cat([f.track_xy, torch.tensor([[15.5, 0.0]])]),
            "visible": torch.ones(4, dtype=torch.bool),
            "confidence": torch.ones(4),
            "query_frame": torch.zeros(4, dtype=torch.long),
        }
    )
    # the toy plane projects to pixels ~[0, 16) around the centre; (15, 0) is a masked-out corner region
    with torch.no_grad():
        ref = soft_splat_render_fn(
            grids.flat_positions(),
            None,
            None,
            torch.full((grids.num_gaussians,), 0.98),
            grids.flat_colors(),
            f.K,
            f.w2c,
            16,
            16,
        )
    assert float(ref.alpha[0, 0, 15, 0]) < 0.5 < float(ref.alpha[0, 5, 4, 0])
    with torch.no_grad():
        assert abs(float(tr.losses(extra, soft_splat_render_fn)["track"]) - float(base)) < 1e-6


def test_schedules_anneal_weights_and_decay_the_learning_rate_by_step():
    grids, frames = toy_problem()
    tr = make_trainer(
        grids, len(frames), lr=1e-2, iterations=5, lr_final_factor=0.1, anneal={"track": 0.2, "reproj": 0.0}
    )
    seen = []
    for _ in range(5):
        seen.append(
            (
                tr.current_lr(),
                tr.objective.current_weights(tr.step_count)["track"],
                tr.objective.current_weights(tr.step_count)["reproj"],
            )
        )
        rep = tr.step(frames[1], soft_splat_render_fn)
        assert tr.optimizer.param_groups[0]["lr"] == seen[-1][0]
    assert seen[0] == (1e-2, 1.0, 100.0)  # the configured values at the first step ...
    assert abs(seen[-1][0] - 1e-3) < 1e-12 and abs(seen[-1][1] - 0.2) < 1e-12 and seen[-1][2] == 0.0  # ... the last
    assert all(a[0] > b[0] and a[1] > b[1] for a, b in zip(seen, seen[1:]))  # monotone in between
    assert tr.objective.current_weights(tr.step_count)["l1"] == 1.0 and np.isfinite(rep["total"])
    with pytest.raises(DropsError, match="unknown param 'trak'"):
        make_trainer(grids, len(frames), anneal={"trak": 0.1})


def test_weights_are_the_stage_params_and_track_scale_resolves_image():
    grids, frames = toy_problem()
    tr = make_trainer(grids, len(frames), weights={"ssim": 0.5})
    config = stage_config("dmp_fit")
    assert list(tr.objective.weights) == [
        "l1",
        "ssim",
        "track",
        "depth",
        "reproj",
        "coarse_iso",
        "dense_iso",
        "rigid",
        "anchor",
        "silhouette",
        "temporal",
    ]
    assert tr.objective.weights["ssim"] == 0.5 and tr.objective.weights["track"] == config.weights.track
    assert tr.objective.anneal == {}  # factors of 1 (PLAIN): constant weights
    assert make_trainer(grids, len(frames), anneal={"track": 0.5, "reproj": 1.0}).objective.anneal == {"track": 0.5}
    stage_schedule = trainer_for(build_motion_model("direct", grids, len(frames), config.model), grids, config)
    assert stage_schedule.objective.anneal == {"track": config.anneal.track, "reproj": config.anneal.reproj}
    assert track_scale_pixels(1.0, None) == 1.0 and track_scale_pixels("image", (16, 24)) == 24.0
    with pytest.raises(ValueError, match="needs the image size"):
        make_trainer(grids, len(frames), track_scale="image")
    image_scaled = stage_config("dmp_fit", track_scale="image")
    model = build_motion_model("direct", grids, len(frames), image_scaled.model)
    assert trainer_for(model, grids, image_scaled, image_size=(16, 24)).objective.track_scale == 24.0


def test_anchor_pulls_the_frame0_pose_back_and_keeps_resume_exact():
    grids, frames = toy_problem()
    only_anchor = {k: 0.0 for k in ("ssim", "track", "depth", "reproj", "coarse_iso", "dense_iso", "rigid")}
    tr = make_trainer(
        grids,
        len(frames),
        kind="direct",
        lr=1e-2,
        reference_refresh=2,
        weights={**only_anchor, "l1": 0.0, "anchor": 1.0},
    )
    with torch.no_grad():
        tr.model.trans[0] += 0.05  # frame 0 pushed off the canonical model
    shift = lambda: float((tr.model.deformed(0)[0].detach() - tr.model.canon_means).norm(dim=-1).median())  # noqa: E731
    before = shift()
    reps = [tr.step(frames[1], soft_splat_render_fn) for _ in range(6)]
    assert ["anchor" in r for r in reps] == [True, False] * 3  # only on the steps that refresh the reference
    assert shift() < 0.8 * before
    a = make_trainer(grids, len(frames), reference_refresh=2, weights={"anchor": 100.0})
    run(a, frames, 6)
    b = make_trainer(grids, len(frames), reference_refresh=2, weights={"anchor": 100.0})
    run(b, frames, 4)
    c = make_trainer(grids, len(frames), reference_refresh=2, weights={"anchor": 100.0})
    c.load_state_dict(b.state_dict())
    run(c, frames, 2)
    for (n1, p1), (_, p2) in zip(a.model.state_dict().items(), c.model.state_dict().items()):
        assert torch.equal(p1, p2), n1


def test_paper_profile_overrides_reach_the_trainer():
    """pipeline.yaml's paper profile: the Appendix schedule (constant lr and weights, no anchor, every depth pixel)."""
    paper, cpu = stage_config("dmp_fit", profile="paper"), stage_config("dmp_fit")
    assert (paper.iterations, paper.checkpoint_every, paper.lr_final_factor) == (50000, 1000, 1.0)
    assert paper.depth_edge_footprints is None and cpu.depth_edge_footprints == 6.0
    assert paper.weights.anchor == 0.0 and paper.weights.track == cpu.weights.track
    grids, frames = toy_problem()
    tr = trainer_for(build_motion_model("direct", grids, len(frames), paper.model), grids, paper)
    tr.step_count = 25000
    assert tr.objective.anneal == {} and tr.current_lr() == paper.lr
    assert tr.objective.current_weights(tr.step_count) == tr.objective.weights

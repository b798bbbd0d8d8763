"""Temporal coupling and silhouette (issue 26, steps 4-5): the curriculum's frame order, the temporal and
silhouette terms on known answers."""

import pytest
import torch

from drops_core.motion import build_motion_model
from drops_core.motion.losses import silhouette_loss, temporal_loss
from drops_core.motion.setup import make_trainer
from drops_core.pipeline.config import stage_config
from tests.helpers.motion_toys import soft_splat_render_fn, toy_problem

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def trainer(schedule: str, iterations: int = 20, T: int = 5, **params):
    grids, _ = toy_problem(T=T)
    config = stage_config(
        "dmp_fit", iterations=iterations, frame_schedule=schedule, curriculum_fraction=0.5, dense_k=8, **params
    )
    return make_trainer(build_motion_model("direct", grids, T, config.model), grids, config)


def test_curriculum_admits_frames_in_order_and_replays_earlier_ones():
    tr = trainer("curriculum")
    admitted, drawn = [], []
    for step in range(20):
        tr.step_count = step
        admitted.append(tr.admitted_frames())
        drawn.append(tr.sample_frame())
    # 5 frames over the first half (10 steps) of a 20-step fit: one more every 2.5 steps, then all of them
    assert admitted == [1, 1, 1, 2, 2, 3, 3, 3, 4, 4, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5]
    assert all(d < a for d, a in zip(drawn, admitted))
    assert drawn[0] == 0 and min(drawn[10:]) < 4  # frame 0 first; earlier frames replayed once all are in


def test_uniform_schedule_draws_as_before():
    tr = trainer("uniform")
    g = torch.Generator().manual_seed(tr.seed)
    expected = [int(torch.randint(5, (1,), generator=g)) for _ in range(12)]
    assert [tr.sample_frame() for _ in range(12)] == expected and tr.admitted_frames() == 5


def test_temporal_loss_is_the_discrete_acceleration():
    before, now, after = torch.zeros(2, 3), torch.ones(2, 3), torch.full((2, 3), 4.0)
    assert float(temporal_loss(now, before, after, length_scale=2.0)) == pytest.approx(1.5)  # 3 axes x 1 / 2
    assert float(temporal_loss(now, None, after, length_scale=1.0)) == pytest.approx(9.0)  # one-sided at the end
    steady = torch.arange(3.0)[:, None, None].expand(3, 2, 3)
    assert float(temporal_loss(steady[1], steady[0], steady[2], 1.0)) == 0.0  # constant velocity costs nothing


def test_silhouette_loss_counts_the_pixels_where_coverage_and_mask_disagree():
    mask = torch.zeros(4, 4, dtype=torch.bool)
    mask[:2] = True
    alpha = mask.float()[..., None].clone()
    assert float(silhouette_loss(alpha, mask)) == 0.0
    alpha[3, 3] = 1.0  # one stray pixel of 16
    alpha[0, 0] = 0.5  # half a missing one
    assert float(silhouette_loss(alpha, mask)) == pytest.approx(1.5 / 16)


def test_temporal_and_silhouette_terms_join_the_objective_when_weighted():
    grids, frames = toy_problem(T=4)
    config = stage_config("dmp_fit", dense_k=8, weights={"silhouette": 1.0, "temporal": 1.0, "anchor": 0.0})
    tr = make_trainer(build_motion_model("direct", grids, 4, config.model), grids, config)
    terms = tr.losses(frames[2], soft_splat_render_fn)
    assert "silhouette" in terms and "temporal" in terms
    assert float(terms["temporal"].detach()) == 0.0  # the direct model starts at rest: no acceleration
    off = make_trainer(build_motion_model("direct", grids, 4, config.model), grids, stage_config("dmp_fit", dense_k=8))
    assert not {"silhouette", "temporal"} & set(off.losses(frames[2], soft_splat_render_fn))

"""Track terms and warm start from any query frame (issue 26, step 3): known answers on a translating plane."""

import pytest
import torch

from drops_core.canonical_grids import CanonicalGrids
from drops_core.motion import FrameData, build_motion_model
from drops_core.motion.setup import make_trainer
from drops_core.motion.warm_start import lift_tracks, warm_start_motion
from drops_core.pipeline.config import stage_config
from tests.helpers.motion_toys import soft_splat_render_fn

pytestmark = pytest.mark.usefixtures("one_torch_thread")

T, SIZE, DEPTH, FOCAL, SPACING = 5, 24, 2.0, 24.0, 2.0 / 24.0  # one grid point per pixel at depth 2
SHIFTS = torch.tensor([[0.25 * t, -0.125 * t, 0.0] for t in range(T)])  # world metres: 3 px right, 1.5 px up / frame
K = torch.tensor([[FOCAL, 0.0, (SIZE - 1) / 2], [0.0, FOCAL, (SIZE - 1) / 2], [0.0, 0.0, 1.0]])
W2C = torch.eye(4)
W2C[2, 3] = DEPTH  # the plane z = 0 is 2 m in front of the camera


def plane_grids() -> CanonicalGrids:
    """One 40x40 grid of Gaussians on z = 0, one pixel apart as the camera sees them."""
    n = 40
    coords = (torch.arange(n, dtype=torch.float32) - (n - 1) / 2) * SPACING
    ys, xs = torch.meshgrid(coords, coords, indexing="ij")
    pos = torch.stack([xs, ys, torch.zeros_like(xs)], -1)[None]  # [1, n, n, 3]
    return CanonicalGrids.from_tensors(
        pos,
        torch.ones(1, n, n, dtype=torch.bool),
        colors=torch.full((1, n, n, 3), 0.5),
        scales=torch.full((1, n, n), 0.02),
    )


def project(points: torch.Tensor) -> torch.Tensor:
    cam = points @ W2C[:3, :3].T + W2C[:3, 3]
    uv = cam @ K.T
    return uv[:, :2] / uv[:, 2:]


def frames_with_queries(grids: CanonicalGrids, picks: dict[int, list[int]]) -> list[FrameData]:
    """Frames of the plane translating by SHIFTS, with queries ``picks`` {query frame: Gaussian indices} placed at
    those Gaussians' pixels at their query frame and tracked exactly (GT) through every frame."""
    means = grids.flat_positions()
    ids = [i for q in sorted(picks) for i in picks[q]]
    query_frame = torch.tensor([q for q in sorted(picks) for _ in picks[q]], dtype=torch.long)
    tracked = torch.stack([project(means[ids] + SHIFTS[t]) for t in range(T)])  # [T, K, 2]
    query_xy = tracked[query_frame, torch.arange(len(ids))]
    frames = []
    for t in range(T):
        frames.append(
            FrameData(
                t=t,
                image=torch.zeros(SIZE, SIZE, 3),
                K=K,
                w2c=W2C,
                mask=torch.ones(SIZE, SIZE, dtype=torch.bool),
                depth=torch.full((SIZE, SIZE), DEPTH),
                video_K=K.expand(T, 3, 3),
                video_w2c=W2C.expand(T, 4, 4),
                query_xy=query_xy,
                query_frame=query_frame,
                query_frames=tuple(sorted(picks)),
                track_xy=tracked[t],
                visible=torch.ones(len(ids), dtype=torch.bool),
                confidence=torch.ones(len(ids)),
            )
        )
    return frames


def trainer_at(grids, motion_shifts: torch.Tensor):
    """A direct-motion trainer holding the translation ``motion_shifts`` [T, 3] of every Gaussian."""
    config = stage_config("dmp_fit", weights={"anchor": 0.0, "reproj": 0.0}, reference_refresh=1, dense_k=8)
    model = build_motion_model("direct", grids, T, config.model)
    n = grids.num_gaussians
    dq = torch.zeros(T, n, 4)
    dq[..., 0] = 1.0
    model.load_motion(dq, motion_shifts[:, None].expand(T, n, 3))
    return make_trainer(model, grids, config)


# interior Gaussians (the splat's blend is symmetric around them, so it renders their own position)
PICKS = {0: [15 * 40 + 14, 20 * 40 + 18], 2: [18 * 40 + 10], 4: [22 * 40 + 17, 16 * 40 + 12]}  # stay in view


@pytest.mark.parametrize("t", range(T))
def test_track_loss_from_every_query_frame_is_zero_at_the_gt_motion(t):
    grids = plane_grids()
    frames = frames_with_queries(grids, PICKS)
    with torch.no_grad():
        at_gt = trainer_at(grids, SHIFTS).losses(frames[t], soft_splat_render_fn)["track"]
        static = trainer_at(grids, torch.zeros(T, 3)).losses(frames[t], soft_splat_render_fn)["track"]
    assert float(at_gt) < 1e-3  # pixels
    if t not in (0,):
        assert float(static) > 1.0  # a wrong motion is seen from every query frame


def test_a_later_query_alone_measures_the_motion_relative_to_its_frame():
    """Queries at frame 4 only: at frame 4 they sit on their query pixels whatever the motion before; at frame 0 the
    error of a static model is the motion from 0 to 4 (12 px right, 6 px up: L1 18 px)."""
    grids = plane_grids()
    frames = frames_with_queries(grids, {4: PICKS[4]})
    static = trainer_at(grids, torch.zeros(T, 3))
    with torch.no_grad():
        assert float(static.losses(frames[4], soft_splat_render_fn)["track"]) < 1e-3
        assert float(static.losses(frames[0], soft_splat_render_fn)["track"]) == pytest.approx(18.0, abs=0.05)


def test_lift_tracks_places_each_query_at_its_own_frame():
    grids = plane_grids()
    frames = frames_with_queries(grids, PICKS)
    lifted = lift_tracks(frames)
    means = grids.flat_positions()
    ids = [i for q in sorted(PICKS) for i in PICKS[q]]
    for t in range(T):
        assert torch.allclose(lifted.xyz[t], means[ids] + SHIFTS[t], atol=1e-4)
    assert lifted.query_frame.tolist() == [0, 0, 2, 4, 4]
    assert bool((lifted.weight > 0).all())


def test_warm_start_uses_tracks_that_frame_0_did_not_see():
    """A track queried at frame 2 and invisible at frames 0-1 (it turned into view) is carried back to the canonical
    model by the frame-0 tracks' motion at frame 2 and then gives the motion of frames 3-4 near it."""
    grids = plane_grids()
    frames = frames_with_queries(grids, {0: [15 * 40 + 14], 2: [18 * 40 + 19, 22 * 40 + 17]})
    for f in frames:  # the frame-0 track is lost after frame 2; the later ones are unseen before frame 2
        f.visible = torch.tensor([f.t <= 2, f.t >= 2, f.t >= 2])
    config = stage_config("dmp_fit", warm_k=4, warm_rotation_prior=1.0)
    model = build_motion_model("direct", grids, T, config.model)
    motion = warm_start_motion(model, frames, grids.bbox()[1], config)
    moved = motion.apply(grids.flat_positions())  # [T, N, 3]
    expected = grids.flat_positions() + SHIFTS[:, None]
    assert torch.allclose(moved, expected, atol=1e-3)  # every frame, frames 3-4 included


def test_resume_is_exact_with_references_from_several_query_frames():
    """The detached reference of each query frame is computed once per refresh window, so a fit resumed at a window
    boundary (a checkpoint) recomputes exactly what the uninterrupted fit used."""
    grids = plane_grids()
    frames = frames_with_queries(grids, PICKS)
    config = stage_config("dmp_fit", weights={"anchor": 0.0}, reference_refresh=3, dense_k=8, seed=3, lr=0.01)

    def fresh():
        torch.manual_seed(0)
        return make_trainer(build_motion_model("mlp", grids, T, config.model), grids, config)

    def run(trainer, n):
        for _ in range(n):
            trainer.step(frames[trainer.sample_frame()], soft_splat_render_fn)

    whole = fresh()
    run(whole, 12)
    first = fresh()
    run(first, 6)
    state = first.state_dict()
    resumed = fresh()
    resumed.load_state_dict(state)
    run(resumed, 6)
    for a, b in zip(whole.model.parameters(), resumed.model.parameters()):
        assert torch.equal(a, b)

"""Per-Gaussian scale and opacity of the canonical grids (issue 20): off by default (the paper's fixed values, bit
for bit), learnable in the refinement, carried by the canonical artifact and used by the motion trainer."""

import numpy as np
import torch

from drops_core.cameras import Camera, look_at
from drops_core.canonical.grids import grids_from_depth
from drops_core.canonical.metrics import overhang
from drops_core.canonical.refine import GridModel, mask_border, refine, render_alpha, render_model
from drops_core.formats.grids import load_canonical, save_canonical
from drops_core.pipeline.config import stage_config
from drops_core.splats import OPACITY, SCALE_FACTOR

S = 16


def _plane(mask_rows=slice(2, 14), mask_cols=slice(3, 13)):
    """A plane at depth 2 seen by its own 16×16 grid camera, a patch of it in the mask, random colours."""
    cam = Camera(20.0, 20.0, (S - 1) / 2, (S - 1) / 2, look_at([0, 0, 2.0], [0, 0, 0], up=(0, 1, 0)), S, S)
    depth = np.full((1, S, S), 2.0, np.float32)
    mask = np.zeros((1, S, S), bool)
    mask[0, mask_rows, mask_cols] = True
    colors = np.random.default_rng(0).uniform(0.2, 0.8, (1, S, S, 3)).astype(np.float32)
    return cam, depth, mask, colors


def test_fixed_scale_and_opacity_are_the_papers_values_bit_for_bit():
    cam, depth, mask, colors = _plane()
    model = GridModel(depth, colors, mask, [cam])
    _, _, scales, opacities, _ = model.gaussians()
    expected = torch.as_tensor(depth)[torch.as_tensor(mask)] / 20.0 * SCALE_FACTOR
    assert torch.equal(scales[:, 0], expected)
    assert torch.equal(opacities, torch.full_like(opacities, OPACITY))
    assert not model.log_scale.requires_grad and not model.opacity_logit.requires_grad


def test_scale_is_clamped_to_its_range():
    cam, depth, mask, colors = _plane()
    model = GridModel(depth, colors, mask, [cam], learn_scale=True, scale_range=(0.5, 1.5))
    with torch.no_grad():
        model.log_scale.fill_(-5.0)
    nominal = 2.0 / 20.0 * SCALE_FACTOR
    assert torch.allclose(model.scales()[torch.as_tensor(mask)], torch.tensor(0.5 * nominal))


def test_refinement_recovers_smaller_splats_and_lower_opacity():
    """Target images rendered with splats 0.6× the nominal size and opacity 0.6; a refinement of scale and
    opacity alone (depth and colours fixed) moves both towards the truth and lowers the loss."""
    cam, depth, mask, colors = _plane()
    views = [
        Camera(22.0, 22.0, (S - 1) / 2, (S - 1) / 2, look_at([x, 0.0, 2.2], [0, 0, 0], up=(0, 1, 0)), S, S)
        for x in (0.0, 0.1, -0.1)
    ]
    truth = GridModel(
        depth,
        colors,
        mask,
        [cam],
        learn_scale=True,
        learn_opacity=True,
        scale_range=(0.5, 1.5),
        log_scale0=np.full(depth.shape, np.log(0.6), np.float32),
        opacity0=np.full(depth.shape, 0.6, np.float32),
    )
    bg = np.ones(3, np.float32)
    with torch.no_grad():
        images = render_model(truth, views, bg).numpy()
    model = GridModel(depth, colors, mask, [cam], learn_scale=True, learn_opacity=True, scale_range=(0.5, 1.5))
    cfg = stage_config(
        "canonical_refine",
        iterations=150,
        batch_views=3,
        lr_depth=0.0,
        lr_color=0.0,
        ssim_weight=0.0,
        tv_weight=0.0,
        lr_final_factor=1.0,
        lr_scale=0.02,
        lr_opacity=0.05,
    )
    history = refine(model, views, images, bg, cfg)
    m = torch.as_tensor(mask)
    with torch.no_grad():
        factor = float((model.scales()[m] / (2.0 / 20.0 * SCALE_FACTOR)).median())
        opacity = float(model.opacities()[m].median())
    assert history[-1] < 0.5 * history[0]
    assert abs(factor - 0.6) < 0.15, factor
    assert abs(opacity - 0.6) < 0.15, opacity


def test_opacity_free_only_on_the_mask_border():
    cam, depth, mask, colors = _plane()
    border = mask_border(torch.as_tensor(mask), 1)[0]
    assert border[2, 5] and border[5, 3] and border[13, 12]  # the patch's outer ring
    assert not border[5, 5] and not border[0, 0]  # interior; outside the mask
    model = GridModel(
        depth, colors, mask, [cam], learn_opacity=True, opacity_border=1, opacity0=np.full(depth.shape, 0.3, np.float32)
    )
    o = model.opacities()[0]
    assert torch.allclose(o[2, 5], torch.tensor(0.3)) and o[5, 5] == torch.tensor(OPACITY)


def test_overhang_counts_alpha_outside_the_mask():
    cam, depth, mask, colors = _plane()
    with torch.no_grad():
        alpha = render_alpha(GridModel(depth, colors, mask, [cam]), [cam])[0].numpy()
    spill = overhang(alpha, mask[0])
    assert 0 < spill < 0.6  # the nominal splats overhang their patch
    assert overhang(mask[0].astype(np.float32), mask[0]) == 0.0


def test_artifact_carries_refined_opacity_and_scale(tmp_path):
    cam, depth, mask, colors = _plane()
    opac = np.random.default_rng(1).uniform(0.1, 0.9, depth.shape).astype(np.float32)
    scales = np.full(depth.shape, 0.07, np.float32)
    grids = grids_from_depth(depth, mask, colors, [cam], scales=scales, opacities=opac)
    save_canonical(tmp_path / "with", grids, [cam])
    back, _ = load_canonical(tmp_path / "with")
    assert torch.equal(back.flat_opacities(), torch.as_tensor(opac)[torch.as_tensor(mask)])
    assert torch.allclose(back.flat_scales(), torch.full((int(mask.sum()),), 0.07))
    plain = grids_from_depth(depth, mask, colors, [cam])
    save_canonical(tmp_path / "plain", plain, [cam])
    assert load_canonical(tmp_path / "plain")[0].opacities is None  # no channel: the fixed opacity


def test_trainer_uses_the_grids_own_opacities():
    from drops_core.motion.factory import build_motion_model
    from drops_core.motion.setup import make_trainer
    from drops_core.pipeline.config import stage_config

    cam, depth, mask, colors = _plane()
    opac = np.full(depth.shape, 0.4, np.float32)
    grids = grids_from_depth(depth, mask, colors, [cam], opacities=opac)
    config = stage_config("dmp_fit", weights={"coarse_iso": 0, "rigid": 0, "dense_iso": 0})
    trainer = make_trainer(build_motion_model("direct", grids, 3, config.model), grids, config)
    assert torch.allclose(trainer.objective.splats.opacities, torch.full((int(mask.sum()),), 0.4))
    plain = grids_from_depth(depth, mask, colors, [cam])
    trainer = make_trainer(build_motion_model("direct", plain, 3, config.model), plain, config)
    assert torch.allclose(trainer.objective.splats.opacities, torch.full((int(mask.sum()),), 0.98))


def test_fit_health_footprint_is_the_grid_spacing_not_the_splat_size():
    """dmp_fit's divergence check compares the frame-0 shift with the Gaussians' spacing: a refined (smaller)
    splat scale must not make a healthy fit look diverged."""
    from drops_core.motion.health import grid_spacing

    xs, ys = np.meshgrid(np.arange(10) * 0.007, np.arange(8) * 0.007)
    points = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], 1)
    assert abs(grid_spacing(points) - 0.007) < 1e-12
    assert grid_spacing(points[:1]) == 0.0


def test_nominal_splats_restore_the_papers_values():
    from drops_core.canonical_grids import nominal_splats

    cam, depth, mask, colors = _plane()
    refined = grids_from_depth(
        depth,
        mask,
        colors,
        [cam],
        scales=np.full(depth.shape, 0.01, np.float32),
        opacities=np.full(depth.shape, 0.3, np.float32),
    )
    nominal = nominal_splats(refined, [cam])
    plain = grids_from_depth(depth, mask, colors, [cam])
    assert nominal.opacities is None
    assert torch.allclose(nominal.flat_scales(), plain.flat_scales())
    assert torch.equal(nominal.positions, refined.positions) and torch.equal(nominal.colors, refined.colors)


def test_export_takes_the_refined_splats_after_a_nominal_fit():
    from drops_core.canonical_grids import nominal_splats
    from drops_core.motion.factory import build_motion_model
    from drops_core.motion.fit import export_dynamic
    from drops_core.motion.setup import make_trainer
    from drops_core.pipeline.config import stage_config

    cam, depth, mask, colors = _plane()
    refined = grids_from_depth(
        depth,
        mask,
        colors,
        [cam],
        scales=np.full(depth.shape, 0.01, np.float32),
        opacities=np.full(depth.shape, 0.3, np.float32),
    )
    fit_grids = nominal_splats(refined, [cam])
    config = stage_config("dmp_fit", weights={"coarse_iso": 0, "rigid": 0, "dense_iso": 0})
    trainer = make_trainer(build_motion_model("direct", fit_grids, 2, config.model), fit_grids, config)
    assert torch.allclose(trainer.objective.splats.opacities, torch.tensor(OPACITY))
    dyn = export_dynamic(trainer, refined, dedup_set=None, splats=refined)
    assert torch.allclose(dyn.canonical.opacities, torch.tensor(0.3))
    assert torch.allclose(dyn.canonical.scales, torch.tensor(0.01))
    same = export_dynamic(trainer, refined, dedup_set=None)
    assert torch.allclose(same.canonical.opacities, torch.tensor(OPACITY))

"""canonical_refine's typed params, the canonical artifact format and the stage's named steps."""

import dataclasses

import numpy as np
import pytest
import torch

from drops_core.cameras import Camera, look_at
from drops_core.canonical.grids import grids_from_depth
from drops_core.canonical.prescan_views import PrescanViews
from drops_core.canonical.refine import GridModel
from drops_core.canonical.report import CanonicalReport, held_out_psnr, model_renderer
from drops_core.canonical.steps import StereoViews, color_weights, dedup_sets, refined_grids
from drops_core.errors import DropsError, InputError
from drops_core.formats.grids import GRID_CHANNELS, load_canonical, save_canonical
from drops_core.io.exr import read_exr_channels
from drops_core.params.canonical_refine import Params
from drops_core.pipeline.config import stage_config

S = 12


def _views(num: int = 2) -> StereoViews:
    """``num`` cameras 2 m from a unit plane patch, looking at it from slightly different sides."""
    cams = [
        Camera(16.0, 16.0, (S - 1) / 2, (S - 1) / 2, look_at([0.2 * k, 0.0, 2.0], [0, 0, 0], up=(0, 1, 0)), S, S)
        for k in range(num)
    ]
    depth = np.full((num, S, S), 2.0, np.float32)
    colors = np.random.default_rng(0).uniform(0.2, 0.8, (num, S, S, 3)).astype(np.float32)
    return StereoViews(cams, colors, np.ones((num, S, S), bool), depth, None)


def test_params_defaults_and_the_tuned_fields():
    cfg = stage_config("canonical_refine")
    assert cfg.lr_final_factor == 0.5  # what the demo ran with (not RefineConfig's 0.05)
    untuned = {f.name for f in dataclasses.fields(Params) if f.default is dataclasses.MISSING}
    assert untuned == {"iterations", "batch_views", "lr_depth", "lr_color", "lr_scale", "lr_opacity"}
    with pytest.raises(DropsError, match="unknown param 'lr_final'.*lr_final_factor"):
        stage_config("canonical_refine", lr_final=0.1)


def test_canonical_format_roundtrip_with_opacity_channel(tmp_path):
    views = _views()
    opac = np.random.default_rng(2).uniform(0.1, 0.9, (2, S, S)).astype(np.float32)
    dd = np.random.default_rng(3).random((2, 2, S, S)) > 0.5
    grids = grids_from_depth(views.depths, views.masks, views.colors, views.cameras, dedup_masks=dd, opacities=opac)
    save_canonical(tmp_path, grids, views.cameras, 0.05)
    _, names = read_exr_channels(tmp_path / "grid_01.exr")
    assert tuple(names) == GRID_CHANNELS + ("opacity",)
    back, cams = load_canonical(tmp_path)
    assert torch.equal(back.dedup_masks, grids.dedup_masks) and torch.equal(back.opacities, grids.opacities)
    assert torch.equal(back.colors, grids.colors) and len(cams) == 2
    with pytest.raises(InputError, match="not a canonical artifact"):
        load_canonical(tmp_path / "nothing")


def test_color_weights_and_grid_model_need_their_settings():
    masks = np.ones((1, 2, 2), bool)
    assert color_weights(masks, "mask") is masks and color_weights(masks, "all") is None
    with pytest.raises(ValueError, match="ls_weights"):
        color_weights(masks, "silhouette")
    views = _views(1)
    with pytest.raises(ValueError, match="scale_range"):
        GridModel(views.depths, views.colors, views.masks, views.cameras, learn_scale=True)


def test_refined_grids_carry_the_dedup_sets_of_their_own_geometry():
    """The refined grids' de-duplication sets are those of grids rebuilt from the refined depth and the view
    masks (what the stage computed before its steps were split), and the colour solve changes only colours."""
    views = _views()
    views.masks[:, :3] = False  # outside the mask
    views.depths[:, 5, 5] = 0.0  # in the mask without depth: not a Gaussian
    cfg = stage_config("canonical_refine", ls_final_iterations=2)
    model = GridModel(views.depths, views.colors, views.masks, views.cameras)
    with torch.no_grad():
        model.log_offset.copy_(torch.linspace(-0.05, 0.05, S)[None, None, :].expand(2, S, S))
    prescan = PrescanViews(
        np.full((2, S, S, 3), 0.5, np.float32),
        np.ones((2, S, S), bool),
        views.cameras,
        [0, 1],
        [],
        np.zeros(3, np.float32),
    )
    report = CanonicalReport(prescan)
    grids, depth, colors = refined_grids(model, views, None, prescan, cfg, report)
    rebuilt = grids_from_depth(depth, views.masks, views.colors, views.cameras)
    assert torch.equal(grids.dedup_masks, dedup_sets(rebuilt, depth, views.cameras, cfg))
    assert torch.equal(grids.positions, rebuilt.positions) and torch.equal(grids.colors, torch.from_numpy(colors))
    assert torch.equal(grids.mask, model.mask) and not bool(grids.mask[:, 5, 5].any())
    assert report.metrics["ls_final"]["iterations"] <= 2
    assert not np.allclose(colors, views.colors)  # solved towards the grey images


def test_held_out_psnr_and_the_report():
    views = _views()
    model = GridModel(views.depths, views.colors, views.masks, views.cameras)
    with torch.no_grad():
        images = model_renderer(model, np.zeros(3, np.float32))(views.cameras).numpy()
    prescan = PrescanViews(images, np.ones((2, S, S), bool), views.cameras, [0], [1], np.zeros(3, np.float32))
    report = CanonicalReport(prescan)
    assert report.add_psnr("self", model_renderer(model, prescan.background)) > 60  # its own render
    assert report.metrics["psnr_full"]["self"] > 60 and report.metrics["held_out_views"] == [1]
    no_held = dataclasses.replace(prescan, held=[])
    assert all(np.isnan(v) for v in held_out_psnr(model_renderer(model, prescan.background), no_held))

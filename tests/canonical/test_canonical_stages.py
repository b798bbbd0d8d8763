"""Smoke test: stages virtual_stereo and canonical_refine on the tiny scene with a hand-made pre-scan GaussianSet."""

import json
import logging
import shutil

import numpy as np
import torch

from drops_core.formats.bbox import read_bbox
from drops_core.formats.grids import load_canonical
from drops_core.gaussians import GaussianSet
from drops_core.pipeline.config import stage_config
from drops_core.pipeline.context import StageContext
from drops_core.pipeline.params import to_dict
from drops_core.scene import load_scene
from stages import canonical_refine, virtual_stereo

VS = dict(
    num_views=6,
    placement="faces",
    resolution=16,
    baseline=0.1,
    provider="render",
    render_depth="median",
    fg_threshold=0.5,
    margin=0.05,
    distance=1.0,
    alpha_threshold=0.5,
    bbox_quantile=0.0,
    sgbm_block=5,
    checkpoint=None,
    dino_checkpoint=None,
    dino_hub_dir=None,
    feature_dim=8,
)
CR = dict(
    iterations=2,
    batch_views=1,
    lr_depth=0.002,
    lr_color=0.01,
    ssim_weight=0.25,
    tv_weight=0.1,
    dedup_transmittance=0.1,
    dedup_depth_tau=0.01,
    ls_iterations=2,
    ls_final_iterations=2,
    oracle_iterations=2,
)


def _ctx(stage, scene, params, out, inputs):
    out.mkdir(parents=True)
    (out / "manifest.json").write_text(json.dumps({"info": {"provider": "render"}}))
    config = stage_config(stage, **params)
    return StageContext(
        stage,
        scene,
        to_dict(config),
        out,
        out.parent / "outputs",
        "cpu",
        inputs,
        log=logging.getLogger("drops"),
        show_progress=False,
        config=config,
    )


def test_stages_smoke(tiny_scene, tmp_path, caplog):
    scene = load_scene(tiny_scene)
    pre = tmp_path / "prescan"
    pre.mkdir()
    g = torch.Generator().manual_seed(0)
    n = 400
    d = torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=-1) * 0.3  # a sphere of radius 0.3
    q = torch.zeros(n, 4)
    q[:, 0] = 1
    GaussianSet(
        d, q, torch.full((n, 3), 0.04), torch.full((n,), 0.9), torch.rand(n, 3, generator=g), torch.ones(n)
    ).save(pre / "gaussians.parquet")
    (pre / "holdout.json").write_text(json.dumps({"every": 10, "indices": [0], "keys": [["prescan", 0, 0]]}))
    cams = tmp_path / "cameras"
    cams.mkdir()
    shutil.copy(tiny_scene / "cameras.parquet", cams / "cameras.parquet")

    vs = tmp_path / "vs"
    with caplog.at_level(logging.INFO, logger="drops"):
        virtual_stereo.run(_ctx("virtual_stereo", scene, VS, vs, {"prescan_3dgs": pre}))
    assert "no DINO checkpoint: feature weights w_ij = 1" in caplog.text
    for f in ["views.parquet", "bbox.json", "views.png"] + [f"view_{j:02d}.exr" for j in range(6)]:
        assert (vs / f).is_file(), f
    assert 0.9 < read_bbox(vs).box.diagonal / (np.sqrt(3) * 0.6) < 1.01

    cr = tmp_path / "cr"
    canonical_refine.run(
        _ctx("canonical_refine", scene, CR, cr, {"prescan_3dgs": pre, "virtual_stereo": vs, "cameras": cams})
    )
    grids, vcams = load_canonical(cr)
    assert grids.num_views == 6 and grids.num_gaussians > 50 and grids.dedup_masks.shape[0] == 6
    assert grids.features is None
    r = grids.flat_positions().norm(dim=-1)
    assert (r - 0.3).abs().median() < 0.05  # the sphere surface, roughly
    m = json.loads((cr / "metrics.json").read_text())
    assert m["held_out_views"] == [0] and "grids_after" in m["psnr_masked"]
    for k in ("prescan_3dgs", "grids_before", "grids_ls_init", "grids_after", "grids_after_oracle"):
        assert np.isfinite(m["psnr_masked"][k]) and np.isfinite(m["psnr_full"][k]), k
    assert m["ls_init"]["iterations"] <= 2 and m["ls_final"]["iterations"] <= 2
    assert (cr / "canonical.ply").is_file() and (cr / "grids.png").is_file()
    ply = GaussianSet.load_ply(cr / "canonical.ply")
    assert len(ply) == int((grids.dedup_masks[0] & grids.mask).sum())

"""The evaluate stage, called with a hand-built StageContext on a toy model whose GT is its own render."""

from __future__ import annotations

import json
import logging

import pytest
import torch

from drops_core.errors import MissingCheckpointError
from drops_core.io import read_table
from drops_core.pipeline import StageContext
from drops_core.pipeline.config import stage_config
from drops_core.pipeline.params import to_dict
from drops_core.scene import load_scene
from stages import evaluate as evaluate_stage
from tests.helpers.toy_dynamic import make_toy_scene, toy_model


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    root = tmp_path_factory.mktemp("evalstage")
    model = toy_model()
    model.save(root / "dmp_fit")
    scene = load_scene(make_toy_scene(root / "scene", model))
    return root, model, scene


def _ctx(root, scene, name, **params):
    out = root / name
    out.mkdir()
    config = stage_config("evaluate", **params)
    return StageContext(
        stage="evaluate",
        scene=scene,
        params=to_dict(config),
        config=config,
        out=out,
        outputs_dir=root / "outputs",
        device="cpu",
        inputs={"dmp_fit": root / "dmp_fit"},
        log=logging.getLogger("drops"),
        show_progress=False,
    )


def test_evaluate_exact_model_and_tables(toy):
    root, model, scene = toy
    ctx = _ctx(root, scene, "ev_exact", num_previews=2)
    evaluate_stage.run(ctx)
    m = json.loads((ctx.out / "metrics.json").read_text())
    assert m["num_views"] == len(scene.split("test")) == 8
    assert m["psnr"] > 40 and m["ssim"] > 0.99 and m["psnr_full"] > 40  # GT = own render (8-bit quantised)
    assert m["lpips"] == "unavailable" and m["clip"] == "unavailable"
    assert m["epe"] == pytest.approx(0.0, abs=1e-6) and m["delta_0.05"] == 1.0 and m["delta_0.1_vis"] == 1.0
    assert m["num_tracks"] == 20
    pv = read_table(ctx.out / "per_view.parquet").to_pydict()
    assert len(pv["psnr"]) == 8 and set(pv["frame"]) == {0, 1, 2, 3}
    assert pv["lpips"] == [None] * 8
    pf = read_table(ctx.out / "per_frame_tracking.parquet").to_pydict()
    assert pf["frame"] == [0, 1, 2, 3] and "epe_vis" in pf
    assert len(list((ctx.out / "previews").glob("*_render.png"))) == 2
    assert ctx.info["provider"] == "drops"


def test_evaluate_perturbed_model_is_worse(toy):
    root, model, scene = toy
    bad = toy_model()
    bad.means = bad.means + torch.tensor([0.06, 0.0, 0.0])  # 6 cm off at every frame
    bad.save(root / "dmp_bad")
    ctx = _ctx(root, scene, "ev_bad")
    ctx.inputs = {"dmp_fit": root / "dmp_bad"}
    evaluate_stage.run(ctx)
    m = json.loads((ctx.out / "metrics.json").read_text())
    assert m["psnr"] < 30
    # a rigid 6 cm offset: the frame-0 nearest Gaussian is at most 6 cm off at every frame
    assert 0.01 < m["epe"] < 0.07 and m["delta_0.1"] == 1.0 and m["delta_0.05"] < 1.0


def test_missing_checkpoint_is_an_error_naming_it(toy, tmp_path):
    root, model, scene = toy
    ctx = _ctx(root, scene, "ev_ckpt", lpips_checkpoint=str(tmp_path / "absent_lpips.pth"))
    with pytest.raises(MissingCheckpointError, match="absent_lpips.pth"):
        evaluate_stage.run(ctx)

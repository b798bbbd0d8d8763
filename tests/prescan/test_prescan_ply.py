"""`prescan_3dgs.provider: ply`: a user's trained 3DGS PLY (INRIA layout) as the pre-scan model. A PLY written by
drops and a fabricated SH-degree-3 PLY both load (DC colour kept, higher bands dropped with a note), a PLY that is
not 3DGS is refused with one clear line, and the foreground probability comes from the pre-scan masks by
projection."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
import torch

from drops_core.cameras import Camera, look_at
from drops_core.errors import InputError
from drops_core.gaussians import SH_C0, GaussianSet
from drops_core.pipeline.config import load_pipeline, stage_config
from drops_core.pipeline.context import StageContext
from drops_core.pipeline.params import to_dict
from drops_core.prescan.from_ply import foreground_from_masks, load_3dgs_ply, sh_degree
from drops_core.scene import load_scene


def _gaussians(n=50, seed=0) -> GaussianSet:
    g = torch.Generator().manual_seed(seed)
    q = torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1)
    return GaussianSet(
        torch.randn(n, 3, generator=g) * 0.2,
        q,
        torch.rand(n, 3, generator=g) * 0.05 + 0.01,
        torch.rand(n, generator=g) * 0.8 + 0.1,
        torch.rand(n, 3, generator=g) * 0.8 + 0.1,
        torch.ones(n),
    )


def _inria_ply(path, n=40, degree=3, seed=1):
    """A PLY in the graphdeco-inria layout (x y z nx ny nz f_dc f_rest opacity scale rot), SH degree ``degree``."""
    from plyfile import PlyData, PlyElement

    rng = np.random.default_rng(seed)
    rest = 3 * ((degree + 1) ** 2 - 1)
    names = (
        ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
        + [f"f_rest_{i}" for i in range(rest)]
        + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    )
    a = np.zeros(n, dtype=[(k, "f4") for k in names])
    for k in names:
        a[k] = rng.normal(0, 1, n)
    for k in ("scale_0", "scale_1", "scale_2"):
        a[k] = rng.uniform(-5, -3, n)
    PlyData([PlyElement.describe(a, "vertex")]).write(str(path))
    return a


def test_drops_written_ply_loads(tmp_path):
    g = _gaussians()
    g.save_ply(tmp_path / "g.ply")
    back, degree = load_3dgs_ply(tmp_path / "g.ply")
    assert degree == 0 and len(back) == len(g)
    for k in ("means", "scales", "opacities", "colors"):
        np.testing.assert_allclose(getattr(back, k).numpy(), getattr(g, k).numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose((back.quats * g.quats).sum(-1).abs().numpy(), 1.0, atol=1e-6)


def test_sh_degree_3_ply_loads_with_its_dc_colour(tmp_path):
    a = _inria_ply(tmp_path / "point_cloud.ply", degree=3)
    g, degree = load_3dgs_ply(tmp_path / "point_cloud.ply")
    assert degree == 3 and len(g) == 40
    dc = np.stack([a[f"f_dc_{i}"] for i in range(3)], 1)
    np.testing.assert_allclose(g.colors.numpy(), np.clip(dc * SH_C0 + 0.5, 0, 1), atol=1e-6)
    np.testing.assert_allclose(g.opacities.numpy(), 1 / (1 + np.exp(-a["opacity"])), atol=1e-6)
    np.testing.assert_allclose(g.scales.numpy(), np.exp(np.stack([a[f"scale_{i}"] for i in range(3)], 1)), rtol=1e-5)
    assert [sh_degree(k) for k in (0, 9, 24, 45, 10)] == [0, 1, 2, 3, None]


def test_a_mesh_ply_is_not_3dgs(tmp_path):
    import trimesh

    trimesh.creation.box().export(tmp_path / "mesh.ply")
    with pytest.raises(InputError, match="not a 3DGS PLY.*f_dc_0"):
        load_3dgs_ply(tmp_path / "mesh.ply")
    (tmp_path / "junk.ply").write_text("not a ply")
    with pytest.raises(InputError, match="not a readable PLY"):
        load_3dgs_ply(tmp_path / "junk.ply")


def test_foreground_from_masks_is_the_fraction_of_views_inside():
    cams = [
        Camera(40.0, 40.0, 19.5, 19.5, look_at(np.array(e, float), np.zeros(3)), 40, 40)
        for e in ((2.0, 0, 0.3), (0, 2.0, 0.3))
    ]
    pts = np.array(
        [
            [0.0, 0.0, 0.0],  # image centre in both
            [0.0, 0.0, 0.0],
            [0.0, 0.0, 50.0],
        ]
    )  # behind / outside every camera
    full = np.ones((40, 40), bool)
    empty = np.zeros((40, 40), bool)
    np.testing.assert_allclose(foreground_from_masks(pts, cams, [full, full]), [1, 1, 0])
    np.testing.assert_allclose(foreground_from_masks(pts, cams, [full, empty]), [0.5, 0.5, 0])


def _ctx(stage, scene, params, out, inputs):
    """A hand-made context of ``stage``: its Params from pipeline.yaml with ``params`` overlaid (a stage without
    Params gets ``params`` as they are)."""
    out.mkdir(parents=True)
    config = None
    if load_pipeline().stages[stage].params_class is not None:
        config = stage_config(stage, **params)
    return StageContext(
        stage,
        scene,
        params if config is None else to_dict(config),
        out,
        out.parent / "outputs",
        "cpu",
        inputs,
        log=logging.getLogger("drops"),
        show_progress=False,
        config=config,
    )


def test_stage_with_a_ply(tiny_scene, tmp_path, caplog):
    """The stage on the tiny scene with its cameras and masks: a PLY whose Gaussians sit on the object and off it
    gets fg from the masks, and an SH-3 file logs the dropped bands."""
    from stages import cameras, masks, prescan_3dgs

    scene = load_scene(tiny_scene)
    cam_dir, mask_dir = tmp_path / "cameras", tmp_path / "masks"
    cameras.run(_ctx("cameras", scene, dict(provider="auto", threads=1), cam_dir, {}))
    masks.run(_ctx("masks", scene, dict(provider="auto", refine=False), mask_dir, {}))
    a = _inria_ply(tmp_path / "pc.ply", n=30, degree=3)
    params = {"provider": "ply", "path": str(tmp_path / "pc.ply"), "holdout_every": 2}
    out = tmp_path / "pre"
    with caplog.at_level(logging.WARNING, logger="drops"):
        prescan_3dgs.run(_ctx("prescan_3dgs", scene, params, out, {"cameras": cam_dir, "masks": mask_dir}))
    assert "bands 1..3 are dropped" in caplog.text
    m = json.loads((out / "metrics.json").read_text())
    assert m["provider"] == "ply" and m["sh_degree_source"] == 3 and m["num_gaussians"] == 30
    g = GaussianSet.load(out / "gaussians.parquet")
    views = [v for v in scene.split("prescan")]
    want = foreground_from_masks(
        np.stack([a["x"], a["y"], a["z"]], 1), [v.camera for v in views], [v.load_mask() for v in views]
    )
    np.testing.assert_allclose(g.fg.numpy(), want, atol=1e-6)
    assert 0 < int((g.fg > 0.5).sum()) < len(g)  # some on the object, some off it
    for f in ("prescan_3dgs.ply", "holdout.json", "preview.png"):
        assert (out / f).is_file()
    with pytest.raises(InputError, match="needs the PLY"):
        prescan_3dgs.run(
            _ctx(
                "prescan_3dgs",
                scene,
                dict(params, path=None),
                tmp_path / "pre2",
                {"cameras": cam_dir, "masks": mask_dir},
            )
        )

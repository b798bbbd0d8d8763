"""`drops render`: round trip (the training camera at frame 0 reproduces the fitted model's training render), file
naming, depth EXR, and the clear error when no fitted model is cached."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from drops_core.cli import cli
from drops_core.io import read_exr, read_table, write_table
from drops_core.novel_view import read_camera_table, render_model
from drops_core.pipeline import Runner, load_pipeline
from drops_core.scene import load_scene
from tests.helpers.toy_dynamic import BG, make_toy_project, toy_model


@pytest.fixture
def project(tmp_path, monkeypatch):
    return make_toy_project(tmp_path, monkeypatch)


def _cameras_file(scene_dir, path, keep):
    """Scene-format rows (a subset of the scene's own cameras.parquet, image columns dropped)."""
    t = read_table(scene_dir / "cameras.parquet").to_pylist()
    rows = [r for r in t if keep(r)]
    cols = {
        k: [r[k] for r in rows] for k in ("split", "view", "frame", "fx", "fy", "cx", "cy", "w2c", "width", "height")
    }
    write_table(path, cols)
    return path


def test_render_round_trip(project, tmp_path):
    pipe, scene_dir = project
    cfg = load_pipeline(pipe, profile="cpu")
    Runner(cfg, scene_dir, show_progress=False).run(until="dmp_fit")
    cams = _cameras_file(
        scene_dir,
        tmp_path / "cams.parquet",
        lambda r: (r["split"] == "video" and r["frame"] == 0) or (r["split"] == "test" and r["frame"] == 2),
    )
    res = CliRunner().invoke(
        cli, ["render", str(scene_dir), "--cameras", str(cams), "--out", str(tmp_path / "r"), "--pipeline", str(pipe)]
    )
    assert res.exit_code == 0, res.output
    names = sorted(p.name for p in (tmp_path / "r").glob("*.png"))
    assert names == ["test_000_0002.png", "test_001_0002.png", "video_000_0000.png"]

    import cv2

    rgba = cv2.imread(str(tmp_path / "r" / "video_000_0000.png"), cv2.IMREAD_UNCHANGED)
    assert rgba.shape[2] == 4
    rgba = rgba[..., [2, 1, 0, 3]].astype(np.float64) / 255
    scene = load_scene(scene_dir)
    view = scene.video_frame(0)
    ref = render_model(toy_model(), view.camera, 0, background=BG)  # the fitted model's training render
    np.testing.assert_allclose(rgba[..., 3], ref.alpha, atol=1 / 255)
    comp = rgba[..., :3] * rgba[..., 3:] + np.asarray(BG) * (1 - rgba[..., 3:])
    assert np.abs(comp - ref.rgb).max() < 4 / 255
    assert np.abs(comp - view.load_image_float()).mean() < 1 / 255  # the training image is that render
    depth = read_exr(tmp_path / "r" / "video_000_0000_depth.exr")
    assert depth.dtype == np.float32 and depth.shape == ref.depth.shape
    np.testing.assert_allclose(depth, ref.depth, rtol=1e-5, atol=1e-6)
    assert 1.0 < depth[ref.alpha > 0.5].mean() < 2.0  # camera 1.5 m from a 0.3 m sphere


def test_camera_table_defaults_and_errors(tmp_path):
    from drops_core.errors import InputError

    write_table(
        tmp_path / "c.parquet",
        {
            "frame": [1],
            "fx": [10.0],
            "fy": [10.0],
            "cx": [7.5],
            "cy": [7.5],
            "w2c": [list(np.eye(4).reshape(-1))],
            "width": [16],
            "height": [16],
        },
    )
    (row,) = read_camera_table(tmp_path / "c.parquet")
    assert row.stem == "render_000_0001" and row.camera.width == 16
    write_table(tmp_path / "bad.parquet", {"frame": [1]})
    with pytest.raises(InputError, match="lacks column"):
        read_camera_table(tmp_path / "bad.parquet")


def test_render_without_fitted_model_says_run_first(project, tmp_path):
    pipe, scene_dir = project
    cams = _cameras_file(scene_dir, tmp_path / "cams.parquet", lambda r: r["split"] == "video")
    res = CliRunner().invoke(
        cli, ["render", str(scene_dir), "--cameras", str(cams), "--out", str(tmp_path / "r"), "--pipeline", str(pipe)]
    )
    assert res.exit_code == 2
    assert "run `drops run" in res.output

"""outputs/<scene>/tracks_tapvid3d.npz: the predicted tracks in the TAP-Vid-3D layout, read back by the repo's
TAP-Vid-3D reader (:mod:`drops_core.datasets.tapvid3d`) exactly, and back in world coordinates equal to the model's
trajectories of the Gaussians the evaluation matches to the GT tracks."""

from __future__ import annotations

import numpy as np

from drops_core.cameras import project
from drops_core.datasets.tapvid3d import load_tapvid3d, tapvid3d_gt_tracks, write_tapvid3d
from drops_core.export import tapvid3d_tracks
from drops_core.scene import load_scene
from tests.helpers.toy_dynamic import make_toy_scene, toy_model


def test_npz_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(0)
    data = {
        "queries_xyt": rng.uniform(0, 50, (7, 3)).astype(np.float32),
        "tracks_xyz": rng.normal(0, 1, (5, 7, 3)).astype(np.float32),
        "visibility": rng.random((5, 7)) > 0.3,
        "fx_fy_cx_cy": np.array([50, 51, 20, 21], np.float32),
    }
    back = load_tapvid3d(write_tapvid3d(tmp_path / "t.npz", **data))
    for k, kk in (
        ("queries_xyt", "queries_xyt"),
        ("tracks_xyz", "tracks_XYZ"),
        ("visibility", "visibility"),
        ("fx_fy_cx_cy", "fx_fy_cx_cy"),
    ):
        assert np.array_equal(back[kk], data[k]), k


def test_export_tracks_match_the_model_and_the_gt(tmp_path):
    model = toy_model()
    scene = load_scene(make_toy_scene(tmp_path / "toy", model))
    tr = tapvid3d_tracks(model, scene, fg_threshold=0.5, backend="auto")
    path = write_tapvid3d(tmp_path / "tracks_tapvid3d.npz", **tr)
    data = load_tapvid3d(path)
    T = scene.num_frames
    w2c = np.stack([scene.video_frame(t).camera.w2c for t in range(T)])
    world = tapvid3d_gt_tracks(data, w2c)[0]
    gt_xyz, _, gt_ids = scene.load_gt_tracks()
    ids = tr["gaussian_ids"]
    assert np.array_equal(ids, gt_ids)  # the GT tracks are these Gaussians' paths
    np.testing.assert_allclose(world, model.means.numpy()[:, ids], atol=2e-6)
    np.testing.assert_allclose(world, gt_xyz, atol=2e-6)
    cam0 = scene.video_frame(0).camera
    uv, _ = project(gt_xyz[0], cam0.K, cam0.w2c)
    np.testing.assert_allclose(data["queries_xyt"][:, :2], uv, atol=1e-3)
    assert (data["queries_xyt"][:, 2] == 0).all()
    np.testing.assert_allclose(data["fx_fy_cx_cy"], [cam0.fx, cam0.fy, cam0.cx, cam0.cy], rtol=1e-6)
    # visibility: the sphere's near side (towards the camera) is visible, the far side is not
    pts = model.means.numpy()[:, ids]  # [T, K, 3]
    centre = model.means.numpy().mean(1, keepdims=True)  # [T, 1, 3]
    cams = np.stack([scene.video_frame(t).camera.center for t in range(T)])[:, None]
    unit = lambda v: v / np.linalg.norm(v, axis=-1, keepdims=True)  # noqa: E731
    cos = (unit(pts - centre) * unit(cams - centre)).sum(-1)
    facing, away = cos > 0.5, cos < -0.5
    assert facing.sum() >= 8 and away.sum() >= 8
    assert data["visibility"][facing].mean() > 0.9 and data["visibility"][away].mean() < 0.1


def test_export_all_writes_the_npz(tmp_path):
    from drops_core.export import export_all
    from drops_core.pipeline.config import stage_config

    model = toy_model()
    scene = load_scene(make_toy_scene(tmp_path / "toy", model))
    cfg = stage_config("export", orbit_frames=2, num_tracks=5, gltf=False, usd=False)  # the mesh: tests/mesh/
    written = export_all(model, scene, tmp_path / "out", cfg)
    assert tmp_path / "out" / "tracks_tapvid3d.npz" in written
    d = load_tapvid3d(tmp_path / "out" / "tracks_tapvid3d.npz")
    assert d["tracks_XYZ"].shape == (scene.num_frames, 20, 3) and d["visibility"].dtype == bool


def test_export_without_tapvid3d_writes_no_npz(tmp_path):
    from drops_core.export import export_all
    from drops_core.pipeline.config import stage_config

    model = toy_model()
    scene = load_scene(make_toy_scene(tmp_path / "toy", model))
    cfg = stage_config("export", orbit_frames=2, num_tracks=5, tapvid3d=False, recording=False, gltf=False, usd=False)
    written = export_all(model, scene, tmp_path / "out", cfg)
    assert not (tmp_path / "out" / "tracks_tapvid3d.npz").exists() and not (tmp_path / "out" / "viewer.html").exists()
    assert tmp_path / "out" / "report.html" in written

"""Cameras from structure from motion (pycolmap, ``cameras.provider=colmap``): a small textured-background demo with
known poses is recovered up to a similarity, the depth scale and the scene alignment are right, and the helpers."""

import numpy as np
import pytest

from drops_core.cameras import look_at
from drops_core.errors import DropsError
from drops_core.formats.cameras import read_cameras
from drops_core.pipeline.config import load_pipeline
from drops_core.pipeline.runner import Runner
from drops_core.pipeline.store import ArtifactStore
from drops_core.preprocess import metrics as M
from drops_core.preprocess.sfm import SfMResult, run_sfm, scale_from_depth, scale_w2c
from drops_core.scene.format import load_scene


def _name(v):
    return f"{v.split}_{v.frame:04d}_{v.view:02d}"


@pytest.fixture(scope="module")
def textured(tmp_path_factory):
    from drops_core.scene.demo import generate_demo

    root = tmp_path_factory.mktemp("scene") / "textured"
    generate_demo(root, res=96, frames=6, prescan_views=64, seed=1, background="textured", progress=False)
    return load_scene(root, validate=False)


def test_sfm_recovers_the_textured_demo_cameras(textured):
    views = textured.split("prescan") + textured.split("video")
    res = run_sfm(
        {_name(v): v.load_image() for v in views},
        {_name(v): (v.camera.fx, v.camera.fy, v.camera.cx, v.camera.cy) for v in views},
        {_name(v): v.load_mask() for v in views if v.split == "video"},
        upsample=1,
        num_threads=1,
    )
    gt = {_name(v): v.camera.w2c for v in views}
    m = M.camera_metrics(res.w2c, gt)
    assert m["registered"] >= 0.9 * len(views)
    assert m["fraction_ok"] >= 0.85, m  # within 1° and 2 % of the extent (measured 0.97 at 96², 1.0 at 128²)
    assert m["rot_err_median_deg"] < 0.5 and m["centre_err_median_rel"] < 0.01
    # metric scale from the object's depth (pre-scan observations) matches the best similarity's scale
    s = scale_from_depth(res, {_name(v): v.load_depth() for v in views})
    assert s is not None and abs(s / m["scale"] - 1.0) < 0.03
    # observations are in the given images' pixels (scene convention): they reproject onto their points
    k = "video_0003_00"
    uv, xyz = res.points[k]
    cam = next(v.camera for v in views if _name(v) == k)
    T = res.w2c[k]
    pc = xyz @ T[:3, :3].T + T[:3, 3]
    proj = pc[:, :2] / pc[:, 2:] * [cam.fx, cam.fy] + [cam.cx, cam.cy]
    assert len(uv) > 30 and np.median(np.linalg.norm(proj - uv, axis=1)) < 0.5


def test_colmap_provider_through_the_runner(textured, tmp_path, monkeypatch):
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "out"))
    cfg = load_pipeline(overrides=["cameras.provider=colmap", "cameras.threads=1", "cameras.align_to_scene=true"])
    r = Runner(cfg, textured, ArtifactStore(tmp_path / "store"), show_progress=False)
    r.run(until="cameras")
    info = {s.stage: s for s in r.status()}["cameras"].info
    assert info["provider"] == "colmap" and info["mapper"] == "global" and info["scale_source"] == "aligned to scene"
    cams = read_cameras(r.artifact("cameras"))
    views = textured.split("prescan") + textured.split("video")
    got = [(v, cams[(v.split, v.frame, v.view)]) for v in views if (v.split, v.frame, v.view) in cams]
    assert len(got) >= 0.9 * len(views)
    cen = np.array([np.linalg.norm(c.center - v.camera.center) for v, c in got])
    rot = np.array([M.rotation_angle_deg(c.w2c[:3, :3], v.camera.w2c[:3, :3]) for v, c in got])
    assert np.median(cen) < 0.02 and np.median(rot) < 0.5  # metres (cameras 2.1 m from the object), degrees
    assert all(c.fx == v.camera.fx and c.cx == v.camera.cx for v, c in got)  # intrinsics are the scene's
    assert ("test", 0, 0) in cams  # aligned: the scene's test cameras ride along


def test_scale_from_depth_and_scale_w2c():
    rng = np.random.default_rng(0)
    K = np.array([[100.0, 0, 32], [0, 100.0, 32], [0, 0, 1]])
    w2c = look_at(np.array([0.0, -3.0, 0.5]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
    X = rng.uniform(-0.5, 0.5, (50, 3))  # metric world points
    pc = X @ w2c[:3, :3].T + w2c[:3, 3]
    uv = pc[:, :2] / pc[:, 2:] @ K[:2, :2].T + K[:2, 2]
    depth = np.zeros((64, 64), np.float32)
    c = np.round(uv).astype(int)
    depth[c[:, 1], c[:, 0]] = pc[:, 2]
    s = 2.5  # the reconstruction is 1/s of the metric world
    res = SfMResult({"a": scale_w2c(w2c, 1.0 / s)}, {"a": (uv, X / s)})
    assert abs(scale_from_depth(res, {"a": depth}) - s) < 1e-3 * s  # nearest-pixel depth: tiny rounding error
    assert scale_from_depth(res, {"a": np.zeros_like(depth)}) is None  # no depth anywhere → unknown
    assert scale_from_depth(res, {"b": depth}) is None
    assert np.allclose(scale_w2c(res.w2c["a"], s), w2c)


def test_unknown_mapper_is_an_error():
    with pytest.raises(DropsError, match="mapper"):
        run_sfm(
            {"a": np.zeros((8, 8, 3), np.uint8)}, (10.0, 10.0, 3.5, 3.5), upsample=1, num_threads=1, mapper="sequential"
        )


def test_textured_demo_background_is_detailed_and_muted():
    from drops_core.scene.demo import _dead_leaves

    tex = _dead_leaves(np.random.default_rng(0), 256).astype(np.float64)
    grey = tex.mean(axis=2)
    assert grey.std() > 40  # high contrast
    gx = np.abs(np.diff(grey, axis=1))
    # fine detail everywhere: every 16×16 tile has edges
    tiles = gx[:, :240].reshape(16, 16, 15, 16).transpose(0, 2, 1, 3).reshape(16, 15, -1)
    assert (tiles.max(axis=2) > 30).all()
    assert np.abs(tex - tex.mean(axis=2, keepdims=True)).mean() < 25  # low saturation

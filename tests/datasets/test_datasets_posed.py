"""`drops prepare colmap` / `drops prepare nerfstudio`: fabricated reconstructions of a walk-around (the textured
demo's pre-scan written as a COLMAP model with pycolmap, .bin and .txt, and as transforms.json with shared and
per-frame intrinsics; small hand-made models for distortion and per-frame intrinsics). A world point must land on
the same pixel in the source camera (pycolmap's own projection; nerfstudio's OpenGL convention written out here)
and in the written scene camera; video frames are registered into the model's world."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from drops_core.cameras import look_at, project
from drops_core.cli import cli
from drops_core.datasets.colmap import colmap_references, write_colmap_model
from drops_core.datasets.common import link_or_copy
from drops_core.datasets.nerfstudio import read_transforms, write_transforms
from drops_core.datasets.posed import load_reference
from drops_core.errors import InputError
from drops_core.scene.demo import generate_demo
from drops_core.scene.format import load_scene
from drops_core.scene.validate import validate_scene

RNG = np.random.default_rng(0)
WORLD = RNG.uniform(-0.4, 0.4, (50, 3))  # points around the demo creature (origin)


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """The textured demo's pre-scan as a COLMAP model (bin + txt) and transforms.json, its video as frames, GT
    masks in a masks folder."""
    root = tmp_path_factory.mktemp("posed")
    demo = load_scene(generate_demo(root / "demo", res=96, frames=4, background="textured", progress=False))
    pre = demo.split("prescan")
    names = [f"im_{i:03d}.png" for i in range(len(pre))]
    for sub in ("images", "video", "masks"):
        (root / sub).mkdir()
    for n, v in zip(names, pre):
        link_or_copy(v.image, root / "images" / n)
        link_or_copy(v.mask, root / "masks" / n)
    for t in range(demo.num_frames):
        link_or_copy(demo.video_frame(t).image, root / "video" / f"{t:05d}.png")
        link_or_copy(demo.video_frame(t).mask, root / "masks" / f"{t:05d}.png")
    views = list(zip(names, [v.camera for v in pre]))
    write_colmap_model(views, root / "sparse_bin")
    write_colmap_model(views, root / "sparse_txt", binary=False)
    for f in ("rigs.txt", "frames.txt"):  # the classic COLMAP 3.x layout: cameras, images, points3D only
        (root / "sparse_txt" / f).unlink()
    ns = [(f"images/{n}", c) for n, c in views]
    write_transforms(root / "shared.json", ns, shared=True)
    write_transforms(root / "perframe.json", ns, shared=False)
    return demo, root


def _colmap_pixels(sparse, name: str, X: np.ndarray) -> np.ndarray:
    """COLMAP's own projection (pycolmap) of world points into image ``name`` → pixels, COLMAP convention."""
    import pycolmap

    rec = pycolmap.Reconstruction(str(sparse))
    im = rec.find_image_with_name(name)
    cam = rec.cameras[im.camera_id]
    return np.array([cam.img_from_cam(im.cam_from_world() * x) for x in X])


def _gl_pixels(meta: dict, frame: dict, X: np.ndarray) -> np.ndarray:
    """nerfstudio's convention: OpenGL c2w, pixel centres at +0.5 → pixels."""
    key = lambda k: frame.get(k, meta.get(k))  # noqa: E731
    c2w = np.asarray(frame["transform_matrix"], dtype=np.float64)
    pc = (np.linalg.inv(c2w) @ np.c_[X, np.ones(len(X))].T).T[:, :3]  # camera: x right, y up, looking down -z
    x, y = pc[:, 0] / -pc[:, 2], pc[:, 1] / -pc[:, 2]
    return np.stack([key("fl_x") * x + key("cx"), -key("fl_y") * y + key("cy")], 1)


def _error_lines(output: str) -> int:
    return sum(1 for line in output.splitlines() if line.startswith("error:"))


def _video_error(demo, scene):
    return max(
        float(np.linalg.norm(demo.video_frame(t).camera.center - scene.video_frame(t).camera.center))
        for t in range(demo.num_frames)
    )


@pytest.mark.parametrize("layout", ["sparse_bin", "sparse_txt"])
def test_colmap_world_point_same_pixel(capture, layout):
    demo, root = capture
    refs = colmap_references(root / layout, root / "images")
    assert len(refs) == len(demo.split("prescan"))
    for r in refs[::9]:
        uv, _ = project(WORLD, r.camera.K, r.camera.w2c)
        np.testing.assert_allclose(uv, _colmap_pixels(root / layout, r.name, WORLD) - 0.5, atol=1e-9)
        assert r.dist is None


def test_prepare_colmap_cli_registers_the_video(capture, tmp_path):
    demo, root = capture
    out = tmp_path / "colmap_scene"
    res = CliRunner().invoke(
        cli,
        [
            "prepare",
            "colmap",
            str(root / "sparse_bin"),
            str(root / "images"),
            "--video",
            str(root / "video"),
            "--masks",
            str(root / "masks"),
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    assert validate_scene(out) == []
    scene = load_scene(out)
    for v, name in zip(scene.split("prescan")[::9], sorted((root / "images").iterdir())[::9]):
        uv, _ = project(WORLD, v.camera.K, v.camera.w2c)
        np.testing.assert_allclose(uv, _colmap_pixels(root / "sparse_bin", name.name, WORLD) - 0.5, atol=1e-9)
        assert v.mask is not None
    assert scene.num_frames == demo.num_frames and scene.video_frame(0).mask is not None
    assert _video_error(demo, scene) < 0.02  # metres, at 2.1 m from the object
    assert scene.meta["generator"]["tool"] == "drops prepare colmap"


@pytest.mark.parametrize("layout", ["shared.json", "perframe.json"])
def test_nerfstudio_world_point_same_pixel(capture, layout):
    demo, root = capture
    meta = json.loads((root / layout).read_text())
    assert ("fl_x" in meta) == (layout == "shared.json")
    refs = read_transforms(root / layout)
    for r, fr in list(zip(refs, meta["frames"]))[::9]:
        uv, z = project(WORLD, r.camera.K, r.camera.w2c)
        assert (z > 0).all()
        np.testing.assert_allclose(uv, _gl_pixels(meta, fr, WORLD) - 0.5, atol=1e-9)


def test_nerfstudio_per_frame_intrinsics_differ(tmp_path):
    """Two frames with their own fl_x/fl_y/cx/cy/w/h and no shared intrinsics."""
    img = np.zeros((30, 40, 3), np.uint8)
    cv2.imwrite(str(tmp_path / "a.png"), img)
    cv2.imwrite(str(tmp_path / "b.png"), np.zeros((36, 50, 3), np.uint8))
    frames = []
    for name, (f, cx, cy, w, h), eye in (
        ("a", (30.0, 21.0, 14.5, 40, 30), (1.5, 0.2, 0.3)),
        ("b", (45.0, 24.0, 19.0, 50, 36), (-0.3, 1.4, 0.6)),
    ):
        c2w_cv = np.linalg.inv(look_at(np.array(eye), np.zeros(3), np.array([0.0, 0.0, 1.0])))
        frames.append(
            {
                "file_path": name,
                "transform_matrix": (c2w_cv @ np.diag([1.0, -1, -1, 1])).tolist(),
                "fl_x": f,
                "fl_y": f * 1.1,
                "cx": cx,
                "cy": cy,
                "w": w,
                "h": h,
            }
        )
    meta = {"frames": frames}
    (tmp_path / "transforms.json").write_text(json.dumps(meta))
    refs = read_transforms(tmp_path / "transforms.json")
    X = RNG.uniform(-0.2, 0.2, (20, 3))
    for r, fr in zip(refs, frames):
        assert (r.camera.width, r.camera.height) == (fr["w"], fr["h"])
        uv, _ = project(X, r.camera.K, r.camera.w2c)
        np.testing.assert_allclose(uv, _gl_pixels(meta, fr, X) - 0.5, atol=1e-9)


def test_prepare_nerfstudio_cli(capture, tmp_path):
    demo, root = capture
    out = tmp_path / "ns_scene"
    res = CliRunner().invoke(
        cli,
        [
            "prepare",
            "nerfstudio",
            str(root / "perframe.json"),
            "--video",
            str(root / "video"),
            "--masks",
            str(root / "masks"),
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    scene = load_scene(out)
    for a, b in zip(demo.split("prescan"), scene.split("prescan")):
        np.testing.assert_allclose(a.camera.w2c, b.camera.w2c, atol=1e-12)
        np.testing.assert_allclose(a.camera.K, b.camera.K, atol=1e-12)
    assert _video_error(demo, scene) < 0.02


def _radial_model(tmp_path, model="SIMPLE_RADIAL", params=(60.0, 40.0, 30.0, -0.4)):
    """A one-image COLMAP model whose image has a white disc at the (distorted) pixel of a world point."""
    import pycolmap

    X = np.array([0.4, -0.3, 0.0])
    w2c = look_at(np.array([0.0, 0.0, 1.2]), np.zeros(3), np.array([0.0, 1.0, 0.0]))
    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera(model=model, width=80, height=60, params=list(params), camera_id=1)
    rec.add_camera_with_trivial_rig(cam)
    rec.add_image_with_trivial_frame(
        pycolmap.Image(name="a.png", camera_id=1, image_id=1),
        pycolmap.Rigid3d(pycolmap.Rotation3d(w2c[:3, :3]), w2c[:3, 3]),
    )
    (tmp_path / "sparse").mkdir()
    rec.write_text(str(tmp_path / "sparse"))
    uv = np.asarray(cam.img_from_cam(w2c[:3, :3] @ X + w2c[:3, 3])) - 0.5  # array coordinates
    big = np.zeros((600, 800), np.uint8)  # 10× supersampled disc
    cv2.circle(big, (int(round((uv[0] + 0.5) * 10)), int(round((uv[1] + 0.5) * 10))), 15, 255, -1)
    small = cv2.resize(big, (80, 60), interpolation=cv2.INTER_AREA)
    (tmp_path / "images").mkdir()
    cv2.imwrite(str(tmp_path / "images" / "a.png"), np.repeat(small[:, :, None], 3, 2))
    return X, uv


def test_simple_radial_is_undistorted_onto_the_pinhole(tmp_path):
    X, uv_distorted = _radial_model(tmp_path)
    (ref,) = colmap_references(tmp_path / "sparse", tmp_path / "images")
    assert ref.dist is not None
    uv, _ = project(X[None], ref.camera.K, ref.camera.w2c)
    assert np.linalg.norm(uv[0] - uv_distorted) > 1.0  # the distortion moves it by more than a pixel
    im = load_reference(ref)[:, :, 0].astype(np.float64)
    ys, xs = np.mgrid[: im.shape[0], : im.shape[1]]
    centroid = np.array([(xs * im).sum(), (ys * im).sum()]) / im.sum()
    assert np.linalg.norm(centroid - uv[0]) < 0.3


def test_fisheye_model_is_refused_cleanly(tmp_path):
    _radial_model(tmp_path, "OPENCV_FISHEYE", (60.0, 60.0, 40.0, 30.0, 0.1, 0.0, 0.0, 0.0))
    out = tmp_path / "scene"
    res = CliRunner().invoke(
        cli,
        [
            "prepare",
            "colmap",
            str(tmp_path / "sparse"),
            str(tmp_path / "images"),
            "--video",
            str(tmp_path / "images"),
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 2
    assert "OPENCV_FISHEYE" in res.output and "image_undistorter" in res.output
    assert _error_lines(res.output) == 1 and "Traceback" not in res.output
    assert not out.exists() and not any(p.name.startswith(".scene") for p in tmp_path.iterdir())
    with pytest.raises(InputError, match="not a COLMAP sparse model"):
        colmap_references(tmp_path / "images", tmp_path / "images")


def test_unregistered_video_fails_and_leaves_nothing(capture, tmp_path):
    """A video of something else (a blank wall) cannot register: one line, exit 2, no scene folder."""
    demo, root = capture
    (tmp_path / "noise").mkdir()
    for t in range(2):
        cv2.imwrite(str(tmp_path / "noise" / f"{t:05d}.png"), np.full((96, 96, 3), 90 + 40 * t, np.uint8))
    out = tmp_path / "scene"
    res = CliRunner().invoke(
        cli, ["prepare", "nerfstudio", str(root / "shared.json"), "--video", str(tmp_path / "noise"), "--out", str(out)]
    )
    assert res.exit_code == 2, res.output
    assert "did not register" in res.output and _error_lines(res.output) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["noise"]


def test_video_intrinsics_must_be_known(capture, tmp_path):
    demo, root = capture
    (tmp_path / "v").mkdir()
    cv2.imwrite(str(tmp_path / "v" / "0.png"), np.zeros((50, 70, 3), np.uint8))
    with pytest.raises(InputError, match="--focal"):
        from drops_core.datasets.nerfstudio import prepare_nerfstudio

        prepare_nerfstudio(root / "shared.json", tmp_path / "v", tmp_path / "s")
    assert not (tmp_path / "s").exists()

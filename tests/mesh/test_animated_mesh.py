"""The animated mesh (drops_core.mesh): axes, extraction, skinning, the GLB and USD files read back by pygltflib,
trimesh and pxr, size bounds and bad inputs (never a broken file)."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
import torch

from drops_core.dynamic import DynamicModel
from drops_core.mesh import axes
from drops_core.mesh.extract import ExtractConfig, MeshError, clean, extract_mesh, marching_cubes
from drops_core.mesh.skinning import holdout_error, skin_mesh
from drops_core.pipeline.config import stage_config
from tests.helpers.gltf_read import glb_frames
from tests.helpers.toy_dynamic import toy_model

SMALL = dict(mesh_resolution=40, mesh_views=12, mesh_view_size=64, mesh_faces=3000)
TINY = dict(mesh_resolution=16, mesh_views=6, mesh_view_size=32, mesh_faces=500)  # where the mesh's quality is moot


def _rigid(model: DynamicModel, x: np.ndarray) -> np.ndarray:
    """[T, V, 3]: the toy's rigid motion (rotation about z by 0.15 t, then + 0.05 t x) applied to ``x``."""
    out = []
    for t in range(model.num_frames):
        a = 0.15 * t
        R = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
        out.append(x @ R.T + [0.05 * t, 0, 0])
    return np.stack(out)


@pytest.fixture(scope="module")
def toy_mesh():
    cfg = ExtractConfig(max_faces=3000, resolution=40, views=12, view_size=64, fg_threshold=0.5, backend="auto")
    return extract_mesh(toy_model().canonical, cfg)


@pytest.mark.parametrize("up", list(axes.AXES))
def test_axes_proper_rotation_sending_up_to_y(up):
    R = axes.to_y_up(up)
    i, sign = axes.AXES[up]
    e = np.zeros(3)
    e[i] = sign
    np.testing.assert_array_equal(R @ e, [0, 1, 0])
    assert np.linalg.det(R) == pytest.approx(1.0) and np.allclose(R @ R.T, np.eye(3))
    if up == "+z":  # the README's statement
        np.testing.assert_array_equal(axes.convert(np.array([[1.0, 2.0, 3.0]]), R), [[1, 3, -2]])


def test_extracted_toy_sphere(toy_mesh):
    import trimesh

    r = np.linalg.norm(toy_mesh.vertices, axis=1)  # the toy's Gaussians: centres on a 0.3 m sphere, σ = 5 cm
    assert 0.28 < np.median(r) < 0.4 and r.max() - r.min() < 0.12
    m = trimesh.Trimesh(toy_mesh.vertices, toy_mesh.faces, process=False)
    assert len(m.faces) <= 3000 and len(m.split(only_watertight=False)) == 1
    assert m.volume > 0  # outward faces
    assert len(m.nondegenerate_faces()) == len(m.faces)
    assert toy_mesh.colors.shape == (len(toy_mesh.vertices), 3) and toy_mesh.colors.min() >= 0


def test_no_foreground_and_empty_extraction_raise():
    m = toy_model()
    m.canonical.fg = torch.zeros(len(m.canonical))
    cfg = ExtractConfig(max_faces=100, resolution=16, views=4, view_size=32, fg_threshold=0.5, backend="auto")
    with pytest.raises(MeshError, match="no foreground"):
        extract_mesh(m.canonical, cfg)
    with pytest.raises(MeshError, match="empty extraction"):
        marching_cubes(np.ones((8, 8, 8)), np.zeros(3), 0.1)


def test_clean_drops_degenerate_faces_and_small_components():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [2, 0, 0], [5, 5, 5], [6, 5, 5], [5, 6, 5]], float)
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2], [0, 1, 4], [0, 0, 1], [5, 6, 7]])  # zero-area, repeated
    v2, f2 = clean(v, f, max_faces=100)
    assert len(f2) == 4 and len(v2) == 4  # the tetrahedron: degenerate faces and the far triangle gone
    with pytest.raises(MeshError, match="empty extraction"):
        clean(v[:3], np.array([[0, 0, 1]]), max_faces=100)


@pytest.mark.parametrize("method", ["lbs", "bones"])
def test_skinning_follows_rigid_motion(toy_mesh, method):
    m = toy_model()
    frames = skin_mesh(m, toy_mesh.vertices, method, 8, 0.5, 0.01, 16)
    np.testing.assert_allclose(frames, _rigid(m, toy_mesh.vertices), atol=1e-5)
    assert holdout_error(m, method, 8, 0.5, 0.01, 16) < 1e-5


def test_animated_files_read_back(tmp_path, toy_mesh, caplog):
    from pxr import Usd, UsdGeom

    from drops_core.mesh.animated import export_animated

    m, scene = toy_model(), _Scene()
    cfg = stage_config("export", **SMALL)
    written, anim = export_animated(m, scene, tmp_path, cfg, logging.getLogger("t"))
    assert [p.name for p in written] == ["animated.glb", "animated.usdc"]
    expect = axes.convert(anim.frames, axes.to_y_up("+z"))  # [T, V, 3] drops' motion in the file's axes
    times, pos, faces, colors, g = glb_frames(tmp_path / "animated.glb")
    np.testing.assert_allclose(times, np.arange(4) / scene.fps, atol=1e-6)
    np.testing.assert_allclose(pos, expect, atol=1e-6)
    np.testing.assert_allclose(expect[:, :, [0, 2]], _rigid(m, anim.mesh.vertices)[:, :, [0, 1]] * [1, -1], atol=1e-5)
    assert len(faces) <= 3000 and g.meshes[0].extras["targetNames"][0] == "frame_0001"
    assert g.animations[0].channels[0].target.path == "weights" and g.asset.version == "2.0"
    import trimesh

    assert len(trimesh.load(tmp_path / "animated.glb", force="mesh").faces) == len(faces)
    st = Usd.Stage.Open(str(tmp_path / "animated.usdc"))
    assert UsdGeom.GetStageUpAxis(st) == "Y" and UsdGeom.GetStageMetersPerUnit(st) == 1.0
    assert st.GetTimeCodesPerSecond() == scene.fps and (st.GetStartTimeCode(), st.GetEndTimeCode()) == (0, 3)
    pts = UsdGeom.Mesh(st.GetPrimAtPath("/object/mesh")).GetPointsAttr()
    assert pts.GetTimeSamples() == [0, 1, 2, 3]
    np.testing.assert_allclose(np.asarray(pts.Get(2)), expect[2], atol=1e-6)
    gp = UsdGeom.Points(st.GetPrimAtPath("/object/gaussians"))
    centres = axes.convert(m.means[3].numpy(), axes.to_y_up("+z"))
    np.testing.assert_allclose(np.asarray(gp.GetPointsAttr().Get(3)), centres, atol=1e-6)
    assert len(gp.GetWidthsAttr().Get()) == len(centres) == len(gp.GetDisplayColorAttr().Get())


class _Scene:
    """The little of a Scene the animated export reads."""

    name, fps, meta = "toy", 10.0, {}

    def split(self, name):
        return []

    views = []


def test_size_bound_params_off_and_no_foreground(tmp_path, caplog):
    from drops_core.mesh.animated import export_animated

    log = logging.getLogger("drops.test")
    with caplog.at_level(logging.INFO, logger="drops.test"):
        w, _ = export_animated(
            toy_model(), _Scene(), tmp_path, stage_config("export", animated_max_mb=0.001, **TINY), log
        )
    assert w == [] and "no animated.glb (0.0" in caplog.text and "MB > animated_max_mb 0.001; raise it" in caplog.text
    w, _ = export_animated(toy_model(), _Scene(), tmp_path, stage_config("export", gltf=False, **TINY), log)
    assert [p.name for p in w] == ["animated.usdc"]
    m = toy_model()
    m.canonical.fg = torch.zeros(len(m.canonical))
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="drops.test"):
        w, anim = export_animated(m, _Scene(), tmp_path / "none", stage_config("export", **TINY), log)
    assert w == [] and anim is None and not (tmp_path / "none").exists()
    assert "no animated.glb / animated.usdc (no foreground Gaussians" in caplog.text


def test_raster_covers_the_projected_triangle():
    from drops_core.cameras import Camera
    from drops_core.mesh.raster import render_mesh

    cam = Camera(10.0, 10.0, 9.5, 9.5, np.eye(4), 20, 20)  # looking down +z: the square spans pixels 4.5 .. 14.5
    v = np.array([[-0.5, -0.5, 1.0], [0.5, -0.5, 1.0], [0.5, 0.5, 1.0], [-0.5, 0.5, 1.0]])
    rgb, cover = render_mesh(v, np.array([[0, 1, 2], [0, 2, 3]]), np.full((4, 3), 0.5), cam, (1, 1, 1))
    assert cover.sum() == pytest.approx(100, abs=1e-3) and cover[5:15, 5:15].min() == 1
    assert cover[10, 10] == 1 and cover[0, 0] == 0 and rgb[10, 10].max() < 0.6 and rgb[0, 0].min() == 1


def test_fill_cavities_removes_inner_shells():
    from drops_core.mesh.extract import fill_cavities

    x = np.linspace(-1, 1, 24)
    r = np.linalg.norm(np.stack(np.meshgrid(x, x, x, indexing="ij"), -1), axis=-1)
    tsdf = np.clip((r - 0.7) / 0.2, -1, 1)  # a ball of radius 0.7 …
    tsdf[r < 0.3] = 1.0  # … with a free pocket inside (seen through a sparse front surface)
    filled = fill_cavities(tsdf)
    assert (filled[r < 0.3] == -1).all() and np.array_equal(filled[r >= 0.3], tsdf[r >= 0.3])
    v, f = marching_cubes(filled, np.zeros(3), 2 / 24)
    import trimesh

    assert len(trimesh.Trimesh(v, f).split(only_watertight=False)) == 1  # the outer sphere only

"""Issue 28, the in-the-wild path: a scene whose scene.json names a pre-scan mesh (``mesh_prescan``, as
``drops prepare mesh-prescan`` writes it) exports that mesh — placed by its mesh → world similarity, moved by the
fitted motion — as animated.glb and animated.usdc, end to end through ``drops run`` (stub fit → the real evaluate
and export stages) on a tiny scene; a recorded mesh that is gone falls back to extraction with a warning, or fails in
one line with ``export.mesh_source=prescan``."""

from __future__ import annotations

import json
import logging
import math

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from drops_core.cli import cli
from drops_core.mesh import axes
from tests.helpers.gltf_read import glb_frames
from tests.helpers.toy_dynamic import make_toy_project, toy_model

S, SHIFT = 2.0, np.array([0.0, 0.0, 0.01])  # the pre-scan mesh's similarity mesh → world: scale, translation


def _rigid(x: np.ndarray, frames: int) -> np.ndarray:
    """[T, V, 3]: the toy's motion (rotation about z by 0.15 t, then + 0.05 t x) applied to world points ``x``."""
    out = []
    for t in range(frames):
        a = 0.15 * t
        R = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
        out.append(x @ R.T + [0.05 * t, 0, 0])
    return np.stack(out)


@pytest.fixture
def prescan_project(tmp_path, monkeypatch):
    """The toy project, its scene naming a pre-scan mesh: an icosphere of radius 0.15 in its own units (× 2 and
    shifted by its similarity: the toy's 0.3 m sphere), the path relative to the scene folder."""
    pipe, scene = make_toy_project(tmp_path, monkeypatch)
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.15)
    sphere.export(scene / "prescan_mesh.obj")
    T = np.eye(4)
    T[:3, :3] *= S
    T[:3, 3] = SHIFT
    T = T.tolist()
    meta = json.loads((scene / "scene.json").read_text())
    meta["mesh_prescan"] = {"tool": "drops prepare mesh-prescan", "mesh": "prescan_mesh.obj", "mesh_to_world": T}
    (scene / "scene.json").write_text(json.dumps(meta, indent=2))
    return pipe, scene, tmp_path / "outputs" / "toy", sphere


def test_the_scenes_prescan_mesh_is_exported_animated(prescan_project, monkeypatch, tmp_path):
    from pxr import Usd, UsdGeom

    pipe, scene, out, sphere = prescan_project
    monkeypatch.chdir(tmp_path)  # the recorded path is relative to the scene folder, not to where drops runs
    res = CliRunner().invoke(cli, ["run", str(scene), "--pipeline", str(pipe)])
    assert res.exit_code == 0, res.output
    frames = toy_model().num_frames
    world = np.asarray(sphere.vertices) * S + SHIFT  # the mesh placed in the world, frame 0
    expect = axes.convert(_rigid(world, frames), axes.to_y_up("+z"))  # [T, V, 3] in the files' +Y-up axes
    times, pos, faces, colors, g = glb_frames(out / "animated.glb")
    assert pos.shape == expect.shape and len(faces) == len(sphere.faces)  # the pre-scan mesh itself, not extracted
    order = np.lexsort(pos[0].T)
    np.testing.assert_allclose(pos[:, order], expect[:, np.lexsort(expect[0].T)], atol=1e-4)
    np.testing.assert_allclose(times, np.arange(frames) / 10.0, atol=1e-6)
    assert len(colors) == len(world)
    assert len(trimesh.load(out / "animated.glb", force="mesh").faces) == len(faces)
    st = Usd.Stage.Open(str(out / "animated.usdc"))
    assert UsdGeom.GetStageUpAxis(st) == "Y" and UsdGeom.GetStageMetersPerUnit(st) == 1.0
    pts = UsdGeom.Mesh(st.GetPrimAtPath("/object/mesh")).GetPointsAttr()
    assert pts.GetTimeSamples() == list(range(frames))
    np.testing.assert_allclose(np.asarray(pts.Get(frames - 1)), pos[-1], atol=1e-5)
    html = (out / "report.html").read_text()
    assert "alt='animated mesh'" in html and "frames 0, T/2, T−1" in html  # the report's mesh still


def test_a_missing_prescan_mesh_falls_back_or_fails_in_one_line(prescan_project, caplog):
    from drops_core.mesh.animated import animate_mesh
    from drops_core.mesh.extract import MeshError
    from drops_core.pipeline.config import stage_config
    from drops_core.scene import load_scene

    pipe, scene, out, sphere = prescan_project
    small = dict(mesh_resolution=16, mesh_views=6, mesh_view_size=32, mesh_faces=500)
    sc = load_scene(scene)
    assert animate_mesh(toy_model(), sc, stage_config("export", **small)).mesh.source == "prescan"
    extracted = animate_mesh(toy_model(), sc, stage_config("export", mesh_source="extract", **small))
    assert extracted.mesh.source == "extracted"
    (scene / "prescan_mesh.obj").unlink()
    with caplog.at_level(logging.WARNING, logger="drops"):
        anim = animate_mesh(toy_model(), sc, stage_config("export", **small))
    assert anim.mesh.source == "extracted" and "pre-scan mesh prescan_mesh.obj is not there" in caplog.text
    with pytest.raises(MeshError, match="pre-scan mesh prescan_mesh.obj is not there"):
        animate_mesh(toy_model(), sc, stage_config("export", mesh_source="prescan", **small))

"""`drops prepare meshseq`: fabricated 3-frame mesh sequences (PLY vertex colours, textured OBJ, GLB) rendered with
the paper's protocol at 24×24 with 4 pre-scan views."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner
from PIL import Image

from drops_core.cameras import project
from drops_core.datasets.meshseq import prepare_meshseq
from drops_core.errors import InputError
from drops_core.scene import load_scene
from drops_core.scene.validate import validate_scene


def _frames(n=3):
    base = trimesh.creation.icosphere(subdivisions=1, radius=0.3)
    out = []
    for t in range(n):
        v = base.vertices * [1.0 + 0.2 * t, 1.0, 1.0] + [0.1 * t, 0.0, 0.5]
        out.append(trimesh.Trimesh(v, base.faces, process=False))
    return out


def _write_ply(folder, colour=(220, 30, 30)):
    folder.mkdir(parents=True)
    meshes = _frames()
    for t, m in enumerate(meshes):
        m.visual = trimesh.visual.ColorVisuals(m, vertex_colors=np.tile([*colour, 255], (len(m.vertices), 1)))
        m.export(folder / f"frame_{t}.ply")
    return meshes


def _scene_checks(out, meshes, frames=3, prescan=4):
    assert validate_scene(out) == []
    sc = load_scene(out)
    assert sc.num_frames == frames and sc.background == (1.0, 1.0, 1.0)
    assert len(sc.split("prescan")) == prescan and len(sc.split("video")) == frames
    assert len(sc.split("test")) == 4 * frames
    xyz, vis, ids = sc.load_gt_tracks()
    for t in range(frames):  # GT tracks are the vertices
        assert np.allclose(xyz[t], np.asarray(meshes[t].vertices)[ids])
    assert vis.mean() > 0.2
    for t in range(frames):  # visible tracks land on the object, at the rendered depth
        v = sc.video_frame(t)
        uv, z = project(xyz[t][vis[t]], v.camera.K, v.camera.w2c)
        rc = np.round(uv[:, ::-1]).astype(int)
        m, d = v.load_mask(), v.load_depth()
        assert m[rc[:, 0], rc[:, 1]].all()
        assert (np.abs(d[rc[:, 0], rc[:, 1]] - z) < np.maximum(0.01, 2 * z / v.camera.fx)).all()  # 2 px footprints
        assert m.sum() > 20 and not m[0].any() and not m[-1].any()  # framed with a margin
    return sc


def test_meshseq_ply_vertex_colours(tmp_path):
    meshes = _write_ply(tmp_path / "seq")
    out = prepare_meshseq(tmp_path / "seq", tmp_path / "scene", res=24, prescan_views=4)
    sc = _scene_checks(out, meshes)
    img, m = sc.video_frame(0).load_image(), sc.video_frame(0).load_mask()
    assert img[m][:, 0].mean() > 2 * img[m][:, 1].mean()  # red object
    assert (img[~m] == 255).all()  # white background
    centre = np.asarray(sc.meta["generator"]["centre"])
    dirs = [v.camera.center - centre for v in sc.split("test") if v.frame == 0]
    assert dirs[0][0] > 0.9 * np.linalg.norm(dirs[0])  # view 0: front (+x)
    assert dirs[1][1] > 0.9 * np.linalg.norm(dirs[1])  # view 1: left (+y)
    assert dirs[2][0] < -0.9 * np.linalg.norm(dirs[2])  # view 2: back
    assert dirs[3][1] < -0.9 * np.linalg.norm(dirs[3])  # view 3: right
    # video camera moves, test cameras are static
    c = [sc.video_frame(t).camera.center for t in range(3)]
    assert np.linalg.norm(c[2] - c[0]) > 0.1
    assert np.allclose(sc.split("test")[0].camera.w2c, [v for v in sc.split("test") if v.frame == 2][0].camera.w2c)


def test_meshseq_textured_obj_and_glb_y_up(tmp_path):
    tex = np.zeros((16, 16, 3), np.uint8)
    tex[:] = (30, 200, 40)  # green texture
    meshes = _frames()
    for ext in ("obj", "glb"):
        folder = tmp_path / ext
        folder.mkdir()
        for t, m in enumerate(meshes):
            mm = m.copy()
            uv = (mm.vertices[:, :2] - mm.vertices[:, :2].min(0)) / np.ptp(mm.vertices[:, :2], 0)
            mm.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(tex))
            mm.export(folder / f"f{t:03d}.{ext}")
        out = prepare_meshseq(folder, tmp_path / f"scene_{ext}", res=24, prescan_views=4, up="y")
        loaded = [
            trimesh.load(str(f), force="mesh", process=False) for f in sorted(folder.iterdir()) if f.suffix == f".{ext}"
        ]
        sc = _scene_checks(out, loaded)
        img, m = sc.video_frame(0).load_image(), sc.video_frame(0).load_mask()
        assert img[m][:, 1].mean() > 2 * img[m][:, 0].mean()  # green object
        R = sc.video_frame(0).camera.w2c[:3, :3]
        assert -R[1] @ np.array([0.0, 1.0, 0.0]) > 0.9  # image up = world +y


def test_meshseq_topology_error_names_file(tmp_path):
    _write_ply(tmp_path / "seq")
    trimesh.creation.icosphere(subdivisions=2).export(tmp_path / "seq" / "frame_2.ply")
    with pytest.raises(InputError, match="frame_2.ply: topology differs from frame_0.ply"):
        prepare_meshseq(tmp_path / "seq", tmp_path / "scene", res=24, prescan_views=4)
    assert not (tmp_path / "scene").exists()


def test_meshseq_cli(tmp_path):
    from drops_core.cli import cli

    _write_ply(tmp_path / "seq")
    res = CliRunner().invoke(
        cli,
        [
            "prepare",
            "meshseq",
            str(tmp_path / "seq"),
            "--out",
            str(tmp_path / "s"),
            "--res",
            "16",
            "--prescan-views",
            "3",
            "--frames",
            "0:2",
            "--max-tracks",
            "10",
        ],
    )
    assert res.exit_code == 0, res.output
    sc = load_scene(tmp_path / "s")
    assert sc.num_frames == 2 and len(sc.split("prescan")) == 3 and len(sc.load_gt_tracks()[2]) == 10

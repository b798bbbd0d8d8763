"""End to end on a small demo: a perturbed GT frame-0 mesh is aligned to the video and written as a pre-scan scene;
the low-inlier failure path writes no scene; the renderer reproduces the demo's own images."""

import json

import numpy as np
import pytest

from drops_core.errors import InputError
from drops_core.inthewild.align import AlignConfig, AlignmentError
from drops_core.inthewild.demo_mesh import demo_frame0_parts, export_parts, random_similarity, transformed_parts
from drops_core.inthewild.prescan import REPORT_NAME, prepare_mesh_prescan
from drops_core.inthewild.render_mesh import MeshRenderer, decompose_similarity, load_mesh_parts, parts_bounds
from drops_core.scene import load_scene
from drops_core.scene.demo import generate_demo
from drops_core.scene.validate import validate_scene


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    root = tmp_path_factory.mktemp("itw") / "demo"
    generate_demo(root, res=96, frames=4, prescan_views=8)
    return root


@pytest.fixture(scope="module")
def gt_parts():
    return demo_frame0_parts(0)


def test_exported_gt_mesh_renders_like_the_demo(demo, gt_parts, tmp_path):
    path = export_parts(gt_parts, tmp_path / "gt.glb")
    v = load_scene(demo).video_frame(0)
    with MeshRenderer(load_mesh_parts(path)) as r:
        rgb, depth, mask = r.render(v.camera)
    gm = v.load_mask()
    assert (mask == gm).mean() > 0.999
    both = mask & gm
    assert np.abs(depth[both] - v.load_depth()[both]).max() < 1e-3
    assert np.abs(rgb.astype(int) - v.load_image())[both].mean() < 2.0


def test_perturbed_mesh_alignment_end_to_end(demo, gt_parts, tmp_path):
    extent = float(np.ptp(np.concatenate([m.vertices for m in gt_parts]), axis=0).max())
    P = random_similarity(np.random.default_rng(7), extent)
    mesh = export_parts(transformed_parts(gt_parts, P), tmp_path / "perturbed.glb")
    out, al = prepare_mesh_prescan(mesh, demo, tmp_path / "aligned", views=60)

    S_true = np.linalg.inv(P)
    Re, _, se = decompose_similarity(al.mesh_to_world)
    Rt, _, st = decompose_similarity(S_true)
    assert np.degrees(np.arccos(np.clip((np.trace(Re @ Rt.T) - 1) / 2, -1, 1))) <= 2.0
    c_gt, _ = parts_bounds(gt_parts)
    c = P[:3, :3] @ c_gt + P[:3, 3]
    assert np.linalg.norm(al.mesh_to_world[:3, :3] @ c + al.mesh_to_world[:3, 3] - c_gt) <= 0.02 * extent
    assert abs(se / st - 1) <= 0.02

    assert validate_scene(out) == []
    sc, src = load_scene(out), load_scene(demo)
    pre = sc.split("prescan")
    assert len(pre) == 60 and all(v.frame == 0 and v.mask is not None and v.depth is not None for v in pre)
    assert len(sc.split("video")) == len(src.split("video")) and len(sc.split("test")) == len(src.split("test"))
    np.testing.assert_array_equal(sc.video_frame(0).load_image(), src.video_frame(0).load_image())
    assert sc.gt_tracks_path is not None
    rep = json.loads((out / REPORT_NAME).read_text())
    assert rep["ok"] and rep["inliers"] >= 30 and rep["reprojection_rms_px"] <= 1.5
    assert {"rounds", "chosen_view", "similarity", "scale"} <= set(rep)
    assert len(src.split("prescan")) == 8  # the input scene is untouched


def test_low_inliers_fail_clearly_and_write_no_scene(demo, gt_parts, tmp_path):
    mesh = export_parts(gt_parts, tmp_path / "gt.glb")
    out = tmp_path / "never"
    cfg = AlignConfig(candidates=24, rounds=1, min_inliers=100000)
    with pytest.raises(AlignmentError, match=r"PnP inliers < min_inliers 100000"):
        prepare_mesh_prescan(mesh, demo, out, views=60, cfg=cfg)
    assert not out.exists()
    report = json.loads((tmp_path / "never.failed_alignment_report.json").read_text())
    assert report["ok"] is False and "min_inliers" in report["failure"]


def test_featureless_mesh_fails_instead_of_a_silent_bad_pose(demo, gt_parts, tmp_path):
    import trimesh

    grey = [trimesh.Trimesh(m.vertices, m.faces, process=False) for m in gt_parts]  # no texture: uniform grey
    mesh = export_parts(grey, tmp_path / "grey.ply")
    with pytest.raises(AlignmentError):
        prepare_mesh_prescan(mesh, demo, tmp_path / "grey_scene", views=60, cfg=AlignConfig(candidates=24, rounds=1))
    assert not (tmp_path / "grey_scene").exists()


def test_input_errors(demo, gt_parts, tmp_path):
    mesh = export_parts(gt_parts, tmp_path / "gt.glb")
    with pytest.raises(InputError, match="at least 60"):
        prepare_mesh_prescan(mesh, demo, tmp_path / "x", views=10)
    with pytest.raises(InputError, match="never modifies"):
        prepare_mesh_prescan(mesh, demo, demo)
    with pytest.raises(InputError, match="not found"):
        load_mesh_parts(tmp_path / "missing.glb")

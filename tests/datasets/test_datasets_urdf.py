"""`drops prepare urdf`: a fabricated two-link URDF (box base, box arm on a revolute joint with an offset inertial
frame) moved by a sinusoid and by keyframes, rendered at 24×24."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from drops_core.cameras import project
from drops_core.datasets.urdf import joint_value, prepare_urdf
from drops_core.errors import InputError
from drops_core.scene import load_scene
from drops_core.scene.validate import validate_scene

URDF = """<?xml version="1.0"?>
<robot name="arm">
  <material name="red"><color rgba="0.9 0.1 0.1 1"/></material>
  <link name="base">
    <inertial><origin xyz="0 0 0.02"/><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>
    <visual><origin xyz="0 0 0.05"/><geometry><box size="0.3 0.3 0.1"/></geometry><material name="red"/></visual>
  </link>
  <link name="arm">
    <inertial><origin xyz="0.1 0 0.05"/><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>
    <visual><origin xyz="0 0 0.2" rpy="0 0 0.3"/><geometry><box size="0.08 0.08 0.4"/></geometry><material name="red"/></visual>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="arm"/><origin xyz="0 0 0.1"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
</robot>
"""


def _write(tmp_path, motion):
    (tmp_path / "arm.urdf").write_text(URDF)
    (tmp_path / "motion.json").write_text(json.dumps(motion))
    return tmp_path / "arm.urdf", tmp_path / "motion.json"


def test_urdf_round_trip(tmp_path):
    urdf, motion = _write(
        tmp_path, {"fps": 10, "frames": 3, "joints": {"shoulder": {"amplitude": 50, "period": 1.0, "phase": 90}}}
    )
    out = prepare_urdf(urdf, motion, tmp_path / "scene", res=24, prescan_views=4, num_tracks=300)
    assert validate_scene(out) == []
    sc = load_scene(out)
    assert sc.num_frames == 3 and sc.fps == 10.0
    assert len(sc.split("prescan")) == 4 and len(sc.split("test")) == 12
    xyz, vis, ids = sc.load_gt_tracks()
    assert xyz.shape == (3, 300, 3) and vis.mean() > 0.2
    # the arm moves (its samples), the base does not
    moved = np.linalg.norm(xyz[1] - xyz[0], axis=1)
    assert (moved < 1e-9).sum() > 20 and (moved > 0.05).sum() > 20
    # link frames right: visible samples land on the mask at the rendered depth, in every video frame
    for t in range(3):
        v = sc.video_frame(t)
        uv, z = project(xyz[t][vis[t]], v.camera.K, v.camera.w2c)
        rc = np.round(uv[:, ::-1]).astype(int)
        assert (np.abs(v.load_depth()[rc[:, 0], rc[:, 1]] - z) < np.maximum(0.01, 2 * z / v.camera.fx)).all()
    # and every sample (visible or not) lies in the rendered silhouette (± 1 px) in all 4 test views
    for v in [w for w in sc.split("test") if w.frame == 2]:
        uv, _ = project(xyz[2], v.camera.K, v.camera.w2c)
        rc = np.clip(np.round(uv[:, ::-1]).astype(int), 0, 23)
        near = cv2.dilate(v.load_mask().astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        assert near[rc[:, 0], rc[:, 1]].all()
    img, m = sc.video_frame(0).load_image(), sc.video_frame(0).load_mask()
    assert img[m][:, 0].mean() > 2 * img[m][:, 1].mean()  # the URDF material colour


def test_motion_spec_and_errors(tmp_path):
    assert joint_value({"amplitude": 30, "period": 2.0, "phase": 90}, 0.0, True) == pytest.approx(np.deg2rad(30))
    assert joint_value({"keyframes": [[0, 0], [1, 0.2]]}, 0.5, False) == pytest.approx(0.1)
    assert joint_value({"keyframes": [[0, 0], [1, 10]]}, 5.0, True) == pytest.approx(np.deg2rad(10))
    urdf, motion = _write(tmp_path, {"joints": {"elbow": {"amplitude": 10, "period": 1}}})
    with pytest.raises(InputError, match="elbow not in arm.urdf.*shoulder"):
        prepare_urdf(urdf, motion, tmp_path / "s", res=16, prescan_views=2, frames=2)
    (tmp_path / "bad.yaml").write_text("joints: {shoulder: {period: 1}}\n")
    with pytest.raises(InputError, match="bad.yaml: joint 'shoulder' needs amplitude"):
        prepare_urdf(urdf, tmp_path / "bad.yaml", tmp_path / "s", res=16, prescan_views=2)


def test_urdf_cli_keyframes_yaml(tmp_path):
    from drops_core.cli import cli

    (tmp_path / "arm.urdf").write_text(URDF)
    (tmp_path / "m.yaml").write_text("frames: 2\njoints:\n  shoulder: {keyframes: [[0, 0], [0.1, 45]]}\n")
    res = CliRunner().invoke(
        cli,
        [
            "prepare",
            "urdf",
            str(tmp_path / "arm.urdf"),
            "--motion",
            str(tmp_path / "m.yaml"),
            "--out",
            str(tmp_path / "s"),
            "--res",
            "16",
            "--prescan-views",
            "2",
            "--num-tracks",
            "50",
        ],
    )
    assert res.exit_code == 0, res.output
    sc = load_scene(tmp_path / "s")
    assert sc.num_frames == 2 and sc.load_gt_tracks()[0].shape == (2, 50, 3)

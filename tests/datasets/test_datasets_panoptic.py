"""`drops prepare panoptic`: a fabricated Dynamic3DGaussians sequence (3 cameras, 3 frames, 24×16 JPEGs) and a
TAP-Vid-3D npz round-trip into scene format v1."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from drops_core.cameras import look_at, project
from drops_core.datasets.panoptic import prepare_panoptic
from drops_core.datasets.tapvid3d import camera_to_world, world_to_camera
from drops_core.errors import InputError
from drops_core.scene import load_scene
from drops_core.scene.validate import validate_scene

W, H, T = 24, 16, 3
CAMS = ["3", "7", "11"]
POINT = np.array([0.05, -0.02, 0.1])  # a world point painted white in every image


def _k():
    return [[20.0, 0.0, 11.5], [0.0, 21.0, 7.5], [0.0, 0.0, 1.0]]


def _w2c(c, t):
    ang = 0.8 * c + 0.01 * t  # the cameras wobble a little over time (per-frame extrinsics are used)
    return look_at([2.0 * np.cos(ang), 2.0 * np.sin(ang), 0.4], [0, 0, 0])


def fabricate(root, seg_scale=1):
    """Write the Dynamic3DGaussians layout; returns {(t, c): pixel (u, v) of POINT}."""
    md = {"w": W, "h": H, "k": [], "w2c": [], "fn": [], "cam_id": []}
    where = {}
    for t in range(T):
        md["k"].append([_k() for _ in CAMS])
        md["w2c"].append([_w2c(c, t).tolist() for c in range(len(CAMS))])
        md["fn"].append([f"{cid}/{t:06d}.jpg" for cid in CAMS])
        md["cam_id"].append(list(CAMS))
        for c, cid in enumerate(CAMS):
            uv, _ = project(POINT[None], np.asarray(_k()), _w2c(c, t))
            u, v = np.round(uv[0]).astype(int)
            where[(t, c)] = (u, v)
            img = np.full((H, W, 3), 30, np.uint8)
            img[v - 1 : v + 2, u - 1 : u + 2] = 255
            (root / "ims" / cid).mkdir(parents=True, exist_ok=True)
            (root / "seg" / cid).mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(root / "ims" / cid / f"{t:06d}.jpg"), img)
            seg = np.zeros((H, W), np.uint8)
            seg[v - 2 : v + 3, u - 2 : u + 3] = seg_scale
            cv2.imwrite(str(root / "seg" / cid / f"{t:06d}.png"), seg)
    (root / "train_meta.json").write_text(json.dumps(md))
    return where


def test_panoptic_round_trip(tmp_path):
    src = tmp_path / "seq"
    where = fabricate(src)
    rng = np.random.default_rng(0)
    world = rng.normal(0, 0.2, (T, 5, 3))  # [T, N, 3]
    video_w2c = np.stack([_w2c(1, t) for t in range(1, 3)])  # camera "7", frames 1..2
    cam_xyz = world_to_camera(world[1:3], video_w2c)
    vis = rng.random((2, 5)) > 0.3
    npz = tmp_path / "tv.npz"
    np.savez(
        npz,
        queries_xyt=np.zeros((5, 3)),
        tracks_XYZ=cam_xyz,
        visibility=vis,
        fx_fy_cx_cy=np.array([20.0, 21.0, 11.5, 7.5]),
    )

    out = prepare_panoptic(src, tmp_path / "scene", video_cam="7", frames="1:3", tapvid3d=npz)
    assert validate_scene(out) == []
    sc = load_scene(out)
    assert sc.num_frames == 2 and sc.background is None
    assert len(sc.split("prescan")) == 3 and len(sc.split("video")) == 2 and len(sc.split("test")) == 4
    # every row: POINT projects where the source camera put it, and the image/mask there are the painted ones
    for v in sc.views:
        src_t = v.frame + 1
        c = 1 if v.split == "video" else (v.view if v.split == "prescan" else [0, 2][v.view])
        uv, _ = project(POINT[None], v.camera.K, v.camera.w2c)
        assert np.allclose(uv[0], project(POINT[None], np.asarray(_k()), _w2c(c, src_t))[0][0])
        u, vv = where[(src_t, c)]
        assert v.load_image()[vv, u].mean() > 200 and v.load_mask()[vv, u]
        assert v.load_mask().sum() == 25
    # TAP-Vid-3D: world positions recovered, and back into the video camera
    xyz, got_vis, ids = sc.load_gt_tracks()
    assert np.allclose(xyz, world[1:3]) and np.array_equal(got_vis, vis)
    assert np.allclose(world_to_camera(xyz, video_w2c), cam_xyz)
    assert np.allclose(camera_to_world(cam_xyz, video_w2c), world[1:3])


def test_panoptic_cli_and_errors(tmp_path):
    from drops_core.cli import cli

    src = tmp_path / "seq"
    fabricate(src, seg_scale=255)  # 0/255 masks read the same
    res = CliRunner().invoke(cli, ["prepare", "panoptic", str(src), "--video-cam", "3", "--out", str(tmp_path / "s")])
    assert res.exit_code == 0, res.output
    sc = load_scene(tmp_path / "s")
    assert sc.num_frames == 3 and all(v.load_mask().sum() == 25 for v in sc.views)
    res = CliRunner().invoke(cli, ["prepare", "panoptic", str(src), "--video-cam", "99", "--out", str(tmp_path / "x")])
    assert res.exit_code == 2 and "99" in res.output and "3, 7, 11" in res.output
    with pytest.raises(InputError, match="tracks_XYZ has 7 frames"):
        bad = tmp_path / "bad.npz"
        np.savez(bad, queries_xyt=np.zeros((1, 3)), tracks_XYZ=np.zeros((7, 1, 3)), visibility=np.ones((7, 1)))
        prepare_panoptic(src, tmp_path / "y", video_cam="3", tapvid3d=bad)
    assert not (tmp_path / "y").exists()

"""The virtual_stereo / prescan_3dgs artifact formats (drops_core.formats.views, .bbox, .holdout) and the two
stages' provider registries."""

from __future__ import annotations

import json

import numpy as np
import pytest

from drops_core.cameras import Camera, look_at
from drops_core.errors import DropsError, InputError
from drops_core.formats.bbox import read_bbox, write_bbox
from drops_core.formats.holdout import read_holdout, write_holdout
from drops_core.formats.views import load_virtual_views, read_views, write_view_images, write_views
from drops_core.geometry import BBox


def _cams(n=2, size=6):
    return [Camera(5.0 + j, 5.5, 2.5, 2.5, look_at(np.array([2.0, j, 0.5]), np.zeros(3)), size, size) for j in range(n)]


def test_views_round_trip(tmp_path):
    cams = _cams()
    rng = np.random.default_rng(0)
    colors = rng.random((2, 6, 6, 3)).astype(np.float32)
    masks = rng.random((2, 6, 6)) > 0.5
    depths = np.where(masks, rng.random((2, 6, 6)) + 1, 0).astype(np.float32)
    feats = rng.random((2, 6, 6, 4)).astype(np.float32)
    write_views(tmp_path / "views.parquet", cams, 0.125)
    write_view_images(tmp_path, colors, masks, depths, feats)
    got_cams, baseline, got_colors, got_masks, got_depths, got_feats = load_virtual_views(tmp_path)
    assert baseline == 0.125 and [c.width for c in got_cams] == [6, 6]
    for a, b in zip(cams, got_cams):
        np.testing.assert_array_equal(a.w2c, b.w2c)
        assert (a.fx, a.fy, a.cx, a.cy) == (b.fx, b.fy, b.cx, b.cy)
    np.testing.assert_array_equal(got_colors, colors)
    np.testing.assert_array_equal(got_masks, masks)
    np.testing.assert_array_equal(got_depths, depths)
    np.testing.assert_array_equal(got_feats, feats)
    assert read_views(tmp_path / "views.parquet")[1] == 0.125


def test_views_without_features(tmp_path):
    cams = _cams(1)
    write_views(tmp_path / "views.parquet", cams, 0.1)
    write_view_images(
        tmp_path, np.zeros((1, 6, 6, 3), np.float32), np.ones((1, 6, 6), bool), np.ones((1, 6, 6), np.float32)
    )
    assert not list(tmp_path.glob("features_*.exr"))
    assert load_virtual_views(tmp_path)[5] is None


def test_bbox_round_trip_and_strict_reader(tmp_path):
    box = BBox((-0.5, -0.25, 0.0), (0.5, 0.75, 1.0 / 3))
    write_bbox(tmp_path / "bbox.json", box, box.expanded(0.05))
    doc = json.loads((tmp_path / "bbox.json").read_text())
    assert doc["diagonal"] == box.diagonal and doc["centre"] == list(box.centre)
    boxes = read_bbox(tmp_path)
    assert boxes.box == BBox(tuple(box.lo), tuple(box.hi)) and boxes.box.diagonal == box.diagonal
    grown = box.expanded(0.05)
    assert boxes.camera_box == BBox(tuple(grown.lo), tuple(grown.hi)) and boxes.camera_box.diagonal > box.diagonal
    (tmp_path / "bbox.json").write_text(json.dumps({"diagonal": 1.0}))
    with pytest.raises(InputError, match="not a virtual_stereo bbox.json"):
        read_bbox(tmp_path)
    with pytest.raises(InputError, match="re-run virtual_stereo"):
        read_bbox(tmp_path / "absent")


def test_holdout_round_trip_and_strict_reader(tmp_path):
    write_holdout(tmp_path / "holdout.json", 10, [0, 10], [("prescan", 0, 0), ("prescan", 0, 10)])
    assert (tmp_path / "holdout.json").read_text() == (
        '{"every": 10, "indices": [0, 10], "keys": [["prescan", 0, 0], ["prescan", 0, 10]]}\n'
    )
    assert read_holdout(tmp_path, 12) == [0, 10]
    with pytest.raises(InputError, match="outside the 5 pre-scan views"):
        read_holdout(tmp_path, 5)
    for other in ([0, 10], {"heldout": [0, 10]}, {"every": 10, "indices": ["0"], "keys": []}):
        (tmp_path / "holdout.json").write_text(json.dumps(other))
        with pytest.raises(InputError, match="not a prescan_3dgs holdout.json"):
            read_holdout(tmp_path, 12)
    with pytest.raises(InputError, match="re-run prescan_3dgs"):
        read_holdout(tmp_path / "absent", 12)


def test_provider_registries():
    from stages import prescan_3dgs, virtual_stereo

    assert prescan_3dgs.PROVIDERS.names() == ["3dgs", "ply"]
    assert virtual_stereo.PROVIDERS.names() == ["render", "sgbm", "foundationstereo"]
    with pytest.raises(DropsError, match=r"unknown prescan_3dgs provider 'colmap' \(known: 3dgs, ply\)"):
        prescan_3dgs.PROVIDERS.get("colmap")
    with pytest.raises(DropsError, match=r"provider 'raft' \(known: render, sgbm, foundationstereo\)"):
        virtual_stereo.PROVIDERS.get("raft")

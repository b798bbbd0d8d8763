"""The preprocessing artifacts' formats (drops_core.formats) round-trip, the stages' provider registries refuse
unknown names with the known ones, and their Params hold every default."""

import logging

import numpy as np
import pytest

from drops_core.errors import DropsError
from drops_core.formats.cameras import camera_row, read_cameras, write_cameras
from drops_core.formats.depth import read_depth, write_depth
from drops_core.formats.masks import MASK_SCHEMA, read_masks, write_masks
from drops_core.formats.queries import QUERY_SCHEMA, read_queries
from drops_core.formats.tracks import TRACK_SCHEMA, Tracks2D, read_tracks, write_tracks
from drops_core.io import read_table
from drops_core.pipeline.config import load_pipeline, stage_config
from drops_core.pipeline.context import StageContext
from drops_core.pipeline.params import to_dict
from drops_core.scene import load_scene
from stages import cameras, depth, masks, tracks


def test_tracks_and_queries_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 64, (4, 5, 2)).astype(np.float32)
    vis = rng.random((4, 5)) > 0.3
    conf = rng.random((4, 5)).astype(np.float32)
    qf = np.array([0, 0, 2, 3, 2], np.int32)
    queries = xy[qf, np.arange(5)]
    write_tracks(tmp_path, Tracks2D(xy, vis, conf, queries, np.arange(5), qf))
    assert read_table(tmp_path / "tracks.parquet").schema.equals(TRACK_SCHEMA)
    assert read_table(tmp_path / "queries.parquet").schema.equals(QUERY_SCHEMA)
    ids, q, frames = read_queries(tmp_path)
    assert ids.tolist() == [0, 1, 2, 3, 4] and np.array_equal(q, queries) and frames.tolist() == qf.tolist()
    rows = read_table(tmp_path / "tracks.parquet").to_pydict()
    assert rows["query_frame"][:5] == qf.tolist() and rows["query_frame"][-5:] == qf.tolist()  # per row
    tr = read_tracks(tmp_path, 4)
    assert np.array_equal(tr.xy, xy) and np.array_equal(tr.visible, vis) and np.array_equal(tr.confidence, conf)
    assert tr.query_frame.dtype == np.int32 and tr.query_frame.tolist() == qf.tolist()
    short = read_tracks(tmp_path, 2)  # rows of later frames are ignored
    assert short.xy.shape == (2, 5, 2) and np.array_equal(short.xy, xy[:2])
    first = tr.subset(tr.query_frame == 0)
    assert first.ids.tolist() == [0, 1] and np.array_equal(first.xy, xy[:, :2])


def test_tracks_written_before_query_frames_read_as_frame_0(tmp_path):
    """Artifacts from before the ``query_frame`` column: every query is frame 0's."""
    import pyarrow as pa

    from drops_core.io import write_table

    write_table(
        tmp_path / "queries.parquet",
        {"query": np.arange(2, dtype=np.int32), "x": np.float32([1, 2]), "y": np.float32([3, 4])},
        pa.schema([("query", pa.int32()), ("x", pa.float32()), ("y", pa.float32())]),
    )
    old = [(n, t) for n, t in zip(TRACK_SCHEMA.names, TRACK_SCHEMA.types) if n != "query_frame"]
    cols = {"query": np.int32([0, 1]), "frame": np.int32([0, 0]), "x": np.float32([1, 2]), "y": np.float32([3, 4])}
    cols.update(visible=np.array([True, True]), confidence=np.float32([1, 1]))
    write_table(tmp_path / "tracks.parquet", cols, pa.schema(old))
    tr = read_tracks(tmp_path, 1)
    assert tr.query_frame.tolist() == [0, 0] and np.array_equal(tr.xy[0], tr.queries)


def test_depth_round_trip_and_no_depth(tmp_path):
    d = np.zeros((6, 8), np.float32)
    d[2:4, 2:6] = 1.5
    valid = write_depth(tmp_path / "a", iter([(0, d), (1, 2 * d)]))
    assert valid == [float((d > 0).mean())] * 2
    got = read_depth(tmp_path / "a")
    assert sorted(got) == [0, 1] and np.array_equal(got[1], 2 * d)
    assert write_depth(tmp_path / "b", [(0, None), (1, None)]) == [0.0, 0.0]
    assert read_depth(tmp_path / "b") == {}
    assert read_table(tmp_path / "b" / "depth.parquet").column("file").to_pylist() == [None, None]
    assert read_depth(tmp_path / "absent") == {}


def test_masks_round_trip_clips(tmp_path):
    m = np.linspace(-0.5, 1.5, 12, dtype=np.float32).reshape(3, 4)
    write_masks(tmp_path, [("prescan", 0, 1, m, 1.0), ("video", 3, 0, 1 - m, 0.25)])
    assert read_table(tmp_path / "masks.parquet").schema.equals(MASK_SCHEMA)
    assert (tmp_path / "masks" / "video_0003_00.exr").is_file()
    got = read_masks(tmp_path)
    assert sorted(got) == [("prescan", 0, 1), ("video", 3, 0)]
    assert np.array_equal(got[("prescan", 0, 1)], np.clip(m, 0, 1))
    assert list(read_masks(tmp_path, split="video")) == [("video", 3, 0)]


def test_cameras_round_trip(tiny_scene, tmp_path):
    scene = load_scene(tiny_scene)
    views = scene.split("prescan")[:3]
    moved = [v.camera.w2c @ np.diag([1.0, 1.0, 1.0, 1.0]) for v in views]
    moved[1] = moved[1].copy()
    moved[1][:3, 3] += 0.25
    write_cameras(tmp_path, [camera_row(v, w, scene.root) for v, w in zip(views, moved)])
    got = read_cameras(tmp_path)
    assert list(got) == [(v.split, v.frame, v.view) for v in views]
    cam = got[(views[1].split, views[1].frame, views[1].view)]
    assert np.allclose(cam.w2c, moved[1]) and cam.fx == views[1].camera.fx and cam.width == views[1].camera.width
    row = read_table(tmp_path / "cameras.parquet").to_pylist()[0]
    assert not row["image"].startswith("/")  # paths relative to the scene folder


@pytest.mark.parametrize(
    "stage, known",
    [
        (cameras, {"scene", "auto", "colmap"}),
        (masks, {"scene", "flow", "sam2", "auto"}),
        (depth, {"scene", "stereo", "foundationstereo", "none", "auto"}),
        (tracks, {"opencv", "cotracker", "alltracker", "oracle"}),
    ],
)
def test_provider_registries(stage, known):
    assert set(stage.PROVIDERS.names()) == known
    with pytest.raises(DropsError, match=r"unknown \w+ provider 'nope' \(known: .*" + sorted(known)[0]):
        stage.PROVIDERS.get("nope")


def test_unknown_provider_fails_the_stage(tiny_scene, tmp_path):
    cfg = stage_config("depth", provider="lidar")
    ctx = StageContext(
        "depth",
        load_scene(tiny_scene),
        to_dict(cfg),
        tmp_path,
        tmp_path / "outputs",
        "cpu",
        {},
        log=logging.getLogger("drops"),
        show_progress=False,
        config=cfg,
    )
    with pytest.raises(DropsError, match="unknown depth provider 'lidar' .*stereo"):
        depth.run(ctx)


def test_params_defaults_and_groups():
    cfg = stage_config("tracks")
    assert cfg.provider == "opencv" and cfg.depth_tracker.agree_fp == 6.0 and cfg.flow_iterations == 2
    over = load_pipeline(overrides=["tracks.depth_tracker.window=3", "masks.refine=false"]).stages
    assert over["tracks"].params["depth_tracker"]["window"] == 3 and over["masks"].params["refine"] is False
    with pytest.raises(DropsError, match="unknown param 'windw'.*window"):
        load_pipeline(overrides=["tracks.depth_tracker.windw=3"])
    assert stage_config("masks").splits == ["prescan", "video"]

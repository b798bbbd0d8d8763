"""The preprocessing stages through the Runner on a tiny demo scene: artifact layout, schemas and providers."""

import numpy as np
import pyarrow as pa
import pytest

from drops_core.errors import MissingCheckpointError
from drops_core.formats.cameras import read_cameras
from drops_core.formats.depth import read_depth
from drops_core.formats.masks import read_masks
from drops_core.formats.tracks import read_tracks
from drops_core.io import read_table
from drops_core.pipeline.config import load_pipeline
from drops_core.pipeline.runner import Runner
from drops_core.pipeline.store import ArtifactStore
from drops_core.scene.format import load_scene


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from drops_core.scene.demo import generate_demo

    root = tmp_path_factory.mktemp("scene") / "tiny"
    generate_demo(root, res=64, frames=6, prescan_views=12)
    return load_scene(root, validate=False)


def _runner(tiny, tmp_path, sets=()):
    cfg = load_pipeline(overrides=list(sets))
    return Runner(cfg, tiny, ArtifactStore(tmp_path / "store"), show_progress=False)


def test_default_preprocessing_stages(tiny, tmp_path, monkeypatch):
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "out"))
    r = _runner(tiny, tmp_path, ["masks.provider=flow", "tracks.num_queries=64"])
    r.run(until="tracks")
    r.run(until="depth")
    r.run(until="cameras")
    st = {s.stage: s for s in r.status()}
    assert st["tracks"].info["provider"] == "opencv" and st["tracks"].info["oracle"] is False
    assert st["tracks"].info["mode"] == "depth"  # the depth stage's scene depth drives the 3D-aware tracker
    assert st["masks"].info["video_provider"].startswith("flow")
    assert st["depth"].info["provider"] == "scene" and st["cameras"].info["similarity"] == "fixed"
    tab = read_table(r.artifact("tracks") / "tracks.parquet")
    assert tab.schema.field("query").type == pa.int32() and tab.schema.field("frame").type == pa.int32()
    assert tab.schema.field("x").type == pa.float32() and tab.schema.field("visible").type == pa.bool_()
    assert tab.schema.field("confidence").type == pa.float32()
    tr = read_tracks(r.artifact("tracks"), tiny.num_frames)
    assert tr.xy.shape == (6, len(tr.ids), 2) and 0 < (tr.query_frame == 0).sum() <= 64
    assert np.allclose(tr.xy[tr.query_frame, np.arange(len(tr.ids))], tr.queries)
    m = read_masks(r.artifact("masks"), split="video")
    assert len(m) == 6 and all(v.shape == (64, 64) for v in m.values())
    gt0 = tiny.video_frame(5).load_mask()
    inter = ((m[("video", 5, 0)] > 0.5) & gt0).sum()
    assert inter / ((m[("video", 5, 0)] > 0.5) | gt0).sum() > 0.7
    assert len(read_depth(r.artifact("depth"))) == 6
    cams = read_cameras(r.artifact("cameras"))
    assert ("video", 0, 0) in cams and ("prescan", 0, 0) in cams


def test_oracle_and_none_providers_are_recorded(tiny, tmp_path, monkeypatch):
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "out"))
    r = _runner(tiny, tmp_path, ["tracks.provider=oracle", "depth.provider=none"])
    r.run(until="tracks")
    r.run(until="depth")
    st = {s.stage: s for s in r.status()}
    assert st["tracks"].info["oracle"] is True and st["tracks"].info["provider"] == "oracle"
    assert st["depth"].info["provider"] == "none" and st["depth"].info["depth_losses"] == "disabled"
    assert read_depth(r.artifact("depth")) == {}


def test_opencv_tracks_without_depth_fall_back_to_2d(tiny, tmp_path, monkeypatch):
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "out"))
    r = _runner(tiny, tmp_path, ["masks.provider=scene", "depth.provider=none", "tracks.num_queries=32"])
    r.run(until="tracks")
    st = {s.stage: s for s in r.status()}
    assert st["tracks"].info["mode"] == "2d"
    tr = read_tracks(r.artifact("tracks"), tiny.num_frames)
    assert tr.xy.shape == (6, len(tr.ids), 2) and np.allclose(tr.xy[0], tr.queries)


def test_adapter_stage_without_checkpoint(tiny, tmp_path, monkeypatch):
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "out"))
    r = _runner(tiny, tmp_path, ["tracks.provider=cotracker", f"tracks.checkpoint={tmp_path}/cotracker.pth"])
    with pytest.raises(MissingCheckpointError, match="cotracker.pth"):
        r.run(until="tracks")


def test_depth_tracker_options_reach_the_tracker(tiny, tmp_path, monkeypatch):
    """``tracks.depth_tracker`` params are the depth-aware tracker's options: a zero depth tolerance fails every
    depth test, so no point is visible after frame 0."""
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "out"))
    r = _runner(tiny, tmp_path, ["masks.provider=scene", "tracks.num_queries=32", "tracks.depth_tracker.depth_tol=0.0"])
    r.run(until="tracks")
    tr = read_tracks(r.artifact("tracks"), tiny.num_frames)
    assert tr.visible[0].all() and not tr.visible[1:].any()


def test_queries_through_the_clip_reach_the_artifact(tiny, tmp_path, monkeypatch):
    """``tracks.query_every``: later query frames' queries sit at their own frame, in both files; the oracle's
    tracks from any query frame are the GT projections (at every frame, before the query frame too)."""
    from drops_core.preprocess.metrics import project_gt_tracks

    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "out"))
    for provider in ("opencv", "oracle"):
        sets = ["masks.provider=scene", "tracks.num_queries=64", "tracks.query_every=2", f"tracks.provider={provider}"]
        r = _runner(tiny, tmp_path / provider, sets)
        r.run(until="tracks")
        tr = read_tracks(r.artifact("tracks"), tiny.num_frames)
        assert set(tr.query_frame.tolist()) > {0} and set(tr.query_frame.tolist()) <= {0, 2, 4}
        assert np.allclose(tr.xy[tr.query_frame, np.arange(len(tr.ids))], tr.queries)
        rows = read_table(r.artifact("tracks") / "tracks.parquet").to_pydict()
        assert rows["query_frame"][: len(tr.ids)] == tr.query_frame.tolist()
    xyz, vis, _ = tiny.load_gt_tracks()
    uv = project_gt_tracks(xyz, [tiny.video_frame(t).camera for t in range(tiny.num_frames)]).astype(np.float32)
    for k in np.nonzero(tr.query_frame > 0)[0]:  # each later oracle query is a GT point, tracked both ways
        g = np.nonzero((uv[tr.query_frame[k]] == tr.queries[k]).all(-1))[0]
        assert len(g) == 1 and np.array_equal(tr.xy[:, k], uv[:, g[0]])
        assert np.array_equal(tr.visible[:, k], vis[:, g[0]]) and not vis[: tr.query_frame[k], g[0]].all()

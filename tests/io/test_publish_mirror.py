"""A published folder (export's ``frames/``) is the writer's whole set: after publishing, the destination folder holds
this run's files and no others — an earlier run's extra ``frame_<t>.ply`` (a longer clip) or the whole sequence (this
run left the PLYs out: ``export.per_frame_ply`` off or over ``per_frame_ply_max_mb``) is removed, through no link,
with one log line — for the pipeline's publish step (``drops run``) and for the staged folder of ``drops export``."""

from __future__ import annotations

import logging
import os

from drops_core.io.publish import mark_withdrawn, prune_tree, publish_mirror, staged, withdrawn
from tests.conftest import make_tiny_scene
from tests.helpers.hostile import drops, make_project


def _frames(folder, n, text="old"):
    folder.mkdir(parents=True, exist_ok=True)
    for t in range(n):
        (folder / f"frame_{t:04d}.ply").write_text(text)


def test_prune_tree_removes_only_regular_files_not_kept_and_follows_no_link(tmp_path):
    base = tmp_path / "out"
    victim = tmp_path / "victim"
    _frames(victim, 2, "precious")
    _frames(base / "frames", 3)
    os.symlink(victim, base / "frames" / "linked_dir")
    os.symlink(victim / "frame_0000.ply", base / "frames" / "linked.ply")
    (base / "frames" / ".frame_0009.ply.123-456.part").write_text("a write in progress")
    gone = prune_tree(base / "frames", {"frame_0001.ply"}, base)
    assert sorted(p.name for p in gone) == ["frame_0000.ply", "frame_0002.ply"]
    left = sorted(p.name for p in (base / "frames").iterdir())
    assert left == [".frame_0009.ply.123-456.part", "frame_0001.ply", "linked.ply", "linked_dir"]
    assert sorted(p.read_text() for p in victim.iterdir()) == ["precious", "precious"]
    assert prune_tree(base / "absent", set(), base) == []
    assert prune_tree(base / "frames" / "linked_dir", set(), base) == []  # a link is not walked into


def test_publish_mirror_leaves_this_runs_files_only(tmp_path, caplog):
    base = tmp_path / "out"
    _frames(base / "frames", 5)
    _frames(tmp_path / "art" / "frames", 3, "new")
    with caplog.at_level(logging.INFO, logger="drops"):
        written = publish_mirror(tmp_path / "art" / "frames", base / "frames", base)
    assert len(written) == 3
    assert sorted(p.name for p in (base / "frames").iterdir()) == [f"frame_{t:04d}.ply" for t in range(3)]
    assert {p.read_text() for p in (base / "frames").iterdir()} == {"new"}
    assert f"removed 2 files from {base / 'frames'} that an earlier run wrote and this one did not" in caplog.text


def test_drops_export_staging_mirrors_its_folders_and_withdraws_a_folder_left_out(tmp_path, caplog):
    base = tmp_path / "outputs"
    out = base / "toy"
    _frames(out / "frames", 4)
    (out / "notes.txt").write_text("the user's")
    with staged(out, base) as tmp:
        _frames(tmp / "frames", 2, "new")
    assert sorted(p.name for p in (out / "frames").iterdir()) == ["frame_0000.ply", "frame_0001.ply"]
    with caplog.at_level(logging.INFO, logger="drops"), staged(out, base) as tmp:
        mark_withdrawn(tmp, "frames", "export.per_frame_ply=auto (per_frame_ply_max_mb 1)")
    assert list((out / "frames").iterdir()) == [] and (out / "notes.txt").read_text() == "the user's"
    line = next(ln for ln in caplog.text.splitlines() if "this run left it out" in ln)
    assert f"removed 2 files from {out / 'frames'} of an earlier run" in line and "(export.per_frame_ply=auto" in line
    assert sorted(p.name for p in out.iterdir()) == ["frames", "notes.txt"]  # no marker, no staging folder


def test_export_marks_frames_withdrawn_when_it_writes_no_ply(tmp_path):
    from drops_core.export import _model_files
    from drops_core.pipeline.config import stage_config
    from drops_core.scene import load_scene
    from tests.helpers.toy_dynamic import make_toy_scene, toy_model

    model = toy_model()
    scene = load_scene(make_toy_scene(tmp_path / "toy", model))
    for wanted, out in ((True, tmp_path / "on"), (False, tmp_path / "off")):
        out.mkdir()
        cfg = stage_config("export", per_frame_ply=wanted, tapvid3d=False)
        _model_files(model, scene, out, cfg)
        assert ("frames" in withdrawn(out)) is (not wanted)
        assert (out / "frames").is_dir() is wanted
    assert len(list((tmp_path / "on" / "frames").iterdir())) == model.num_frames
    assert "export.per_frame_ply=False" in withdrawn(tmp_path / "off")["frames"]


STAGE = """
def run(ctx):
    from drops_core.io.publish import mark_withdrawn

    n = ctx.params["n"]
    if n == 0:
        mark_withdrawn(ctx.out, "frames", "export.per_frame_ply is false")
    else:
        (ctx.out / "frames").mkdir()
        for t in range(n):
            (ctx.out / "frames" / f"frame_{t:04d}.ply").write_text(str(n))
    (ctx.out / "o.txt").write_text("fresh")
"""
PIPELINE = """
profiles: {cpu: {device: cpu}}
stages:
  s: {module: mirrorstages.s, needs: [], params: {n: 4}, outs: [o.txt], publish: [o.txt, frames]}
"""


def test_drops_run_publishes_a_folder_as_its_artifact_has_it(tmp_path, monkeypatch, caplog):
    pipeline = make_project(tmp_path / "proj", "mirrorstages", {"s": STAGE}, PIPELINE, monkeypatch)
    monkeypatch.setenv("DROPS_ARTIFACTS", str(tmp_path / "store"))
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "outputs"))
    scene = make_tiny_scene(tmp_path / "scenes" / "tiny")
    frames = tmp_path / "outputs" / "tiny" / "frames"
    names = lambda: sorted(p.name for p in frames.iterdir())  # noqa: E731
    assert drops("run", scene, "--pipeline", pipeline).exit_code == 0
    assert names() == [f"frame_{t:04d}.ply" for t in range(4)]
    assert drops("run", scene, "--pipeline", pipeline, "--set", "s.n=2").exit_code == 0  # a shorter clip
    assert names() == ["frame_0000.ply", "frame_0001.ply"] and (frames / "frame_0001.ply").read_text() == "2"
    with caplog.at_level(logging.INFO, logger="drops"):
        assert drops("run", scene, "--pipeline", pipeline, "--set", "s.n=0").exit_code == 0  # no PLYs this time
    assert names() == [] and "this run left it out (export.per_frame_ply is false)" in caplog.text
    assert drops("run", scene, "--pipeline", pipeline).exit_code == 0  # the first key, cached: published again
    assert names() == [f"frame_{t:04d}.ply" for t in range(4)]

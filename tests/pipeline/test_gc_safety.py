"""`drops gc` deletes only what the store wrote (issue 30, case 1): a folder that is not a store is refused whole, links
are never followed, folders the store did not make are kept, and a store made before the marker is adopted."""

from __future__ import annotations

import json
import os
from types import SimpleNamespace

import pytest

from drops_core.pipeline import ArtifactStore, Runner, load_pipeline
from drops_core.pipeline.store import MARKER
from tests.conftest import make_tiny_scene
from tests.helpers.hostile import assert_one_line_error, drops, make_project, tree

STAGE = """
def run(ctx):
    (ctx.out / "o.txt").write_text(str(ctx.params["n"]))
"""
PIPELINE = """
profiles: {cpu: {device: cpu}}
stages:
  s: {module: gcstages.s, needs: [], params: {n: 1}, outs: [o.txt]}
"""


@pytest.fixture
def store(tmp_path, monkeypatch):
    """A store with two artifacts of stage s (n=1 unused, n=2 the last run's) and the scene folder."""
    pipeline = make_project(tmp_path / "proj", "gcstages", {"s": STAGE}, PIPELINE, monkeypatch)
    scene = make_tiny_scene(tmp_path / "scenes" / "tiny")
    root = tmp_path / "store"
    monkeypatch.setenv("DROPS_ARTIFACTS", str(root))
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "outputs"))
    keys = []
    for n in (1, 2):
        r = Runner(load_pipeline(pipeline, overrides=[f"s.n={n}"]), scene, store=ArtifactStore(root))
        r.run()
        keys.append(r.key("s"))
    return SimpleNamespace(root=root, keys=keys, scene=scene)


def test_gc_refuses_a_folder_that_is_not_a_store(tmp_path, monkeypatch):
    x = tmp_path / "X"
    (x / "a" / "b" / "c").mkdir(parents=True)
    (x / "a" / "b" / "c" / "keep.txt").write_text("mine")
    monkeypatch.setenv("DROPS_ARTIFACTS", str(x))
    before = tree(x)
    assert_one_line_error(drops("gc"), str(x), "is not a drops artifact store", "DROPS_ARTIFACTS")
    assert tree(x) == before
    assert not (x / MARKER).exists()


def test_gc_refuses_a_scene_folder_given_as_the_store(tmp_path, monkeypatch):
    scene = make_tiny_scene(tmp_path / "scene")
    before = tree(scene)
    monkeypatch.setenv("DROPS_ARTIFACTS", str(scene))
    assert_one_line_error(drops("gc"), "is not a drops artifact store")
    assert_one_line_error(drops("gc", "--dry-run"), "is not a drops artifact store")
    assert tree(scene) == before


def test_gc_never_follows_a_link(store, tmp_path):
    root = store.root
    victim = tmp_path / "victim"
    fake_key = "0123456789abcdef0123"  # a key-like folder with a manifest naming it, behind links
    (victim / fake_key).mkdir(parents=True)
    (victim / fake_key / "manifest.json").write_text(json.dumps({"key": fake_key, "files": {}}))
    (victim / ".tmp-0123456789abcdef0123-1-2").mkdir()
    (victim / "precious.txt").write_text("do not delete")
    before = tree(victim)
    os.symlink(victim, root / "tiny" / "foo")  # a link where a stage folder would be
    os.symlink(victim, root / "linked_scene")  # ... where a scene folder would be
    os.symlink(victim / fake_key, root / "tiny" / "s" / fake_key)  # ... where an artifact would be
    os.symlink(victim, root / "tiny" / "s" / ".tmp-0123456789abcdef0123-9-9")  # ... a temp folder
    res = drops("gc")
    assert res.exit_code == 0, res.output
    assert tree(victim) == before
    assert all(p.is_symlink() for p in (root / "tiny" / "foo", root / "linked_scene"))


def test_gc_removes_only_what_the_store_wrote(store):
    stage = store.root / "tiny" / "s"
    unused, used = store.keys
    (stage / "notes").mkdir()  # a user's folder inside the store
    (stage / "notes" / "n.txt").write_text("mine")
    (stage / "abcdefabcdefabcdefab").mkdir()  # key-like name without a manifest: not the store's
    (stage / ".tmp-abcdefabcdefabcdefab-12-34").mkdir()  # an interrupted run's temp folder: the store's
    stranger = store.root / "photos" / "s" / "abcdefabcdefabcdefab"  # a folder of the store's shape, not a scene's
    stranger.mkdir(parents=True)
    (stranger / "manifest.json").write_text(json.dumps({"key": stranger.name}))
    res = drops("gc", "--dry-run")
    assert res.exit_code == 0, res.output
    listed = {ln.split("/")[-1] for ln in res.output.splitlines() if ln.startswith("would remove ")}
    assert listed == {unused, ".tmp-abcdefabcdefabcdefab-12-34"}
    assert drops("gc").exit_code == 0
    assert sorted(p.name for p in stage.iterdir() if p.is_dir()) == sorted(["abcdefabcdefabcdefab", used, "notes"])
    assert (stage / "notes" / "n.txt").read_text() == "mine"
    assert stranger.is_dir() and not (store.root / "photos" / ".lock").exists()


def test_a_store_made_before_the_marker_is_adopted(store):
    (store.root / MARKER).unlink()  # as a store written by older drops
    unused, used = store.keys
    res = drops("gc")
    assert res.exit_code == 0, res.output
    assert (store.root / MARKER).is_file()  # adopted: recognised by its artifact folders
    assert not (store.root / "tiny" / "s" / unused).exists() and (store.root / "tiny" / "s" / used).is_dir()


def test_every_run_marks_its_store(store):
    assert json.loads((store.root / MARKER).read_text())["drops_store"] == 1

"""A cached artifact is always what its key says (issue 30, case 2, and the per-scene digest cache of case 10): a
scene file replaced while a stage runs is refused at commit, every file a param names is in the key by content, and
the versions of the libraries that compute artifacts are in the environment part of the key."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from drops_core.pipeline import ArtifactStore, Runner, hashing, load_pipeline
from drops_core.pipeline.environment import COMPUTING_LIBRARIES, library_version, numeric_environment
from tests.conftest import make_tiny_scene
from tests.helpers.hostile import assert_one_line_error, drops, make_project

# The stage reads the scene's cameras.parquet, then (the hook: SWAP names a file) that file is replaced behind its
# back and restored before the stage returns, as a concurrent `prepare` or an editor would: the content at commit
# time is the original again, but what the stage read was not.
STAGE = """
import os, shutil
from pathlib import Path
def run(ctx):
    cams = ctx.scene.root / "cameras.parquet"
    swap = os.environ.get("SWAP")
    if swap:
        keep = cams.with_name("orig.bak")
        shutil.copy2(cams, keep)
        shutil.copy2(swap, cams) if os.environ.get("SWAP_MODE") == "copy" else os.replace(swap, cams)
    n = len(cams.read_bytes())
    if swap:
        os.replace(keep, cams)  # restored before the commit
    extra = ctx.params.get("path")
    text = Path(extra).read_text() if extra else ""
    (ctx.out / "o.txt").write_text(f"{n} {text}")
"""
PIPELINE = """
profiles: {cpu: {device: cpu}}
stages:
  s: {module: keystages.s, needs: [], params: {path: null}, outs: [o.txt]}
"""


@pytest.fixture
def project(tmp_path, monkeypatch):
    pipeline = make_project(tmp_path / "proj", "keystages", {"s": STAGE}, PIPELINE, monkeypatch)
    monkeypatch.setenv("DROPS_ARTIFACTS", str(tmp_path / "store"))
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "outputs"))
    monkeypatch.delenv("SWAP", raising=False)
    return pipeline, make_tiny_scene(tmp_path / "scenes" / "tiny")


def _runner(pipeline, scene, *overrides):
    return Runner(load_pipeline(pipeline, overrides=list(overrides)), scene, store=ArtifactStore())


@pytest.mark.parametrize("mode", ["rename", "copy"])  # replaced (a new inode) / overwritten in place
def test_a_scene_file_replaced_while_a_stage_runs_is_not_cached(project, tmp_path, monkeypatch, mode):
    pipeline, scene = project
    other = make_tiny_scene(tmp_path / "other", frames=7)  # another scene's cameras table: other content
    monkeypatch.setenv("SWAP", str(other / "cameras.parquet"))
    monkeypatch.setenv("SWAP_MODE", mode)
    before = (scene / "cameras.parquet").read_bytes()
    res = drops("run", scene, "--pipeline", pipeline)
    assert_one_line_error(res, str((scene / "cameras.parquet").resolve()), "changed while stage 's' ran", "re-run")
    assert (scene / "cameras.parquet").read_bytes() == before
    assert _runner(pipeline, scene).status()[0].state == "missing"  # nothing was cached
    monkeypatch.delenv("SWAP")
    assert drops("run", scene, "--pipeline", pipeline).exit_code == 0  # the next run is correct
    r = _runner(pipeline, scene)
    assert r.status()[0].state == "cached"
    assert (r.artifact("s") / "o.txt").read_text().split()[0] == str(len(before))


def test_a_file_named_by_a_param_is_in_the_key_by_content(project, tmp_path):
    pipeline, scene = project
    ply = tmp_path / "point_cloud.ply"
    ply.write_text("6043 gaussians")
    r = _runner(pipeline, scene, f"s.path={ply}")
    r.run()
    assert _runner(pipeline, scene, f"s.path={ply}").status()[0].state == "cached"
    ply.write_text("342 gaussians")  # same path, other content
    st = _runner(pipeline, scene, f"s.path={ply}").status()[0]
    assert st.state == "stale" and any("param path changed" in why for why in st.reasons), st.reasons
    r = _runner(pipeline, scene, f"s.path={ply}")
    r.run()
    assert (r.artifact("s") / "o.txt").read_text().endswith("342 gaussians")


def test_the_project_params_that_name_files_are_in_the_key(tmp_path):
    scene = make_tiny_scene(tmp_path / "tiny")
    ply, ckpt = tmp_path / "pc.ply", tmp_path / "ckpt"
    ply.write_text("a")
    ckpt.mkdir()
    (ckpt / "model_best_bp2.pth").write_text("w1")
    sets = [
        "prescan_3dgs.provider=ply",
        f"prescan_3dgs.path={ply}",
        "tracks.provider=cotracker",
        f"tracks.checkpoint={ckpt}",
    ]

    def keys():
        r = Runner(load_pipeline(overrides=sets), scene, store=ArtifactStore(tmp_path / "store"))
        return r.key("prescan_3dgs"), r.key("tracks"), r.key("cameras")

    k0 = keys()
    ply.write_text("b")
    k1 = keys()
    (ckpt / "model_best_bp2.pth").write_text("w2")  # a file inside a checkpoint folder
    k2 = keys()
    assert k1[0] != k0[0] and k1[1:] == k0[1:]
    assert k2[1] != k1[1] and k2[2] == k1[2]


def test_the_libraries_that_compute_artifacts_are_in_the_environment():
    env = numeric_environment("cpu")
    for name in ("opencv", "pyarrow", "openimageio", "pycolmap"):
        assert env[name] == library_version(COMPUTING_LIBRARIES[name]) != "absent"
    import cv2
    import pyarrow

    assert env["pyarrow"] == pyarrow.__version__ and env["opencv"].startswith(cv2.__version__.split(".")[0])


def test_another_library_version_makes_the_stage_stale(project, monkeypatch):
    pipeline, scene = project
    _runner(pipeline, scene).run()
    real = numeric_environment
    monkeypatch.setattr("drops_core.pipeline.runner.numeric_environment", lambda d: {**real(d), "pyarrow": "0.0.1"})
    st = _runner(pipeline, scene).status()[0]
    assert st.state == "stale" and any(why.startswith("environment pyarrow") for why in st.reasons), st.reasons


def test_two_scenes_keep_their_own_file_digest_cache(tmp_path, monkeypatch):
    monkeypatch.setattr(hashing, "RACY_WINDOW_NS", -(10**18))  # trust every recorded stamp
    a = make_tiny_scene(tmp_path / "a", name="a")
    b = make_tiny_scene(tmp_path / "b", name="b")
    store = ArtifactStore(tmp_path / "store")
    cfg = load_pipeline()
    Runner(cfg, a, store=store)
    Runner(cfg, b, store=store)  # two scenes at once: neither cache overwrites the other
    for name, root in (("a", a), ("b", b)):
        entries = json.loads((store.root / name / ".filehash.json").read_text())
        assert entries and all(Path(k).is_relative_to(root.resolve()) for k in entries)
    hashed = []
    real = hashing.sha256_file
    monkeypatch.setattr(hashing, "sha256_file", lambda p: hashed.append(p) or real(p))
    Runner(cfg, a, store=store)
    assert hashed == []  # nothing re-hashed
    assert not (store.root / ".filehash.json").exists()


def test_a_file_written_while_it_is_hashed_is_refused(tmp_path, monkeypatch):
    f = tmp_path / "big.bin"
    f.write_bytes(b"x" * 100)
    real = hashing.sha256_file

    def hash_then_touch(p):
        d = real(p)
        os.utime(p, ns=(1, 1))  # written meanwhile: its stamps moved
        return d

    monkeypatch.setattr(hashing, "sha256_file", hash_then_touch)
    with pytest.raises(hashing.InputChangedError, match="changed while drops hashed it"):
        hashing.FileDigestCache(None).digest(f)

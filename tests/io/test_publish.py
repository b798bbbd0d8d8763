"""The one safe publisher (issue 30, case 3): files written outside the store never go through a link, are replaced
atomically, and suite names cannot leave the outputs folder."""

from __future__ import annotations

import os

import pytest
import yaml

from drops_core.errors import DiskWriteError
from drops_core.io.publish import LinkRefused, ensure_dir, publish_file, publish_text, publishing
from tests.conftest import make_tiny_scene
from tests.helpers.hostile import assert_one_line_error, drops, make_project

STAGE = """
def run(ctx):
    (ctx.out / "o.txt").write_text("fresh")
    (ctx.out / "sub").mkdir()
    (ctx.out / "sub" / "p.txt").write_text("fresh")
"""
PIPELINE = """
profiles: {cpu: {device: cpu}}
stages:
  s: {module: pubstages.s, needs: [], params: {}, outs: [o.txt], publish: [o.txt, sub]}
"""


@pytest.fixture
def project(tmp_path, monkeypatch):
    pipeline = make_project(tmp_path / "proj", "pubstages", {"s": STAGE}, PIPELINE, monkeypatch)
    monkeypatch.setenv("DROPS_ARTIFACTS", str(tmp_path / "store"))
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "outputs"))
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "v.txt").write_text("precious")
    return pipeline, make_tiny_scene(tmp_path / "scenes" / "tiny"), tmp_path / "outputs" / "tiny", victim


@pytest.mark.parametrize("where", ["o.txt", "run.log", "sub", "sub/p.txt"])
def test_publishing_refuses_a_link_and_never_writes_through_it(project, where):
    pipeline, scene, out, victim = project
    (out / "sub").mkdir(parents=True)
    target = out / where
    if target.is_dir():
        target.rmdir()
    os.symlink(victim if where == "sub" else victim / "v.txt", target)
    res = drops("run", scene, "--pipeline", pipeline)
    assert_one_line_error(res, str(target), "symbolic link", "remove it")
    assert (victim / "v.txt").read_text() == "precious" and sorted(p.name for p in victim.iterdir()) == ["v.txt"]
    target.unlink()
    res = drops("run", scene, "--pipeline", pipeline)  # the next run is correct
    assert res.exit_code == 0, res.output
    assert (out / "o.txt").read_text() == "fresh" and (out / "sub" / "p.txt").read_text() == "fresh"
    assert not (out / "o.txt").is_symlink()


def test_the_scene_outputs_folder_as_a_link_is_refused(project):
    pipeline, scene, out, victim = project
    out.parent.mkdir(parents=True)
    os.symlink(victim, out)
    assert_one_line_error(drops("run", scene, "--pipeline", pipeline), str(out), "symbolic link")
    assert sorted(p.name for p in victim.iterdir()) == ["v.txt"]


def test_a_failed_write_keeps_the_previous_file_and_leaves_no_temp(tmp_path):
    base = tmp_path / "out"
    publish_text(base / "r.html", "old", base)
    with pytest.raises(RuntimeError), publishing(base / "r.html", base) as tmp:
        tmp.write_text("half")
        raise RuntimeError("writer died")
    assert (base / "r.html").read_text() == "old"
    assert sorted(p.name for p in base.iterdir()) == ["r.html"]


def test_a_file_bigger_than_the_free_space_is_refused_before_writing(tmp_path, monkeypatch):
    base = tmp_path / "out"
    src = tmp_path / "big.bin"
    src.write_bytes(b"x" * 4096)

    class Full:
        f_bavail, f_frsize = 1, 1024

    monkeypatch.setattr(os, "fstatvfs", lambda fd: Full())
    with pytest.raises(DiskWriteError, match=r"cannot write .*big\.bin: it needs .* free"):
        publish_file(src, base / "big.bin", base)
    assert not (base / "big.bin").exists()


def test_paths_outside_the_base_are_refused(tmp_path):
    with pytest.raises(ValueError):
        publish_text(tmp_path / "elsewhere.txt", "x", tmp_path / "out")
    with pytest.raises(LinkRefused):
        (tmp_path / "out").mkdir()
        os.symlink(tmp_path, tmp_path / "out" / "d")
        ensure_dir(tmp_path / "out" / "d" / "e", tmp_path / "out")


@pytest.mark.parametrize("name", ["../../ESCAPED", "/tmp/drops-abs-ESCAPED-suite", "a/b"])
@pytest.mark.parametrize("command", ["bench", "batch"])
def test_suite_names_that_escape_the_outputs_folder_are_refused(tmp_path, monkeypatch, name, command):
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "box" / "outputs"))
    monkeypatch.setenv("DROPS_ARTIFACTS", str(tmp_path / "box" / "store"))
    suite = tmp_path / "suite.yaml"
    suite.write_text(yaml.safe_dump({"name": name, "scenes": [str(tmp_path / "nope")], "until": "cameras"}))
    args = [command, suite] + (["--executor", "inline"] if command == "batch" else [])
    assert_one_line_error(drops(*args), str(suite), "name", "not allowed")
    assert not (tmp_path / "ESCAPED").exists() and not os.path.exists("/tmp/drops-abs-ESCAPED-suite")
    assert not (tmp_path / "box").exists()

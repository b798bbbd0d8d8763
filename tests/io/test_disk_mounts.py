"""Real full disks (tmpfs) and real read-only folders (a read-only bind mount) under the store and the outputs
(issue 30, cases 4 and 7): one line naming the file (and the free space, or that it is read-only), exit 2, no
traceback, nothing partial left, and the next run correct once there is room again."""

from __future__ import annotations

import gc

import pytest
import torch

from drops_core.errors import DiskWriteError
from drops_core.io.checked import checked_torch_save
from drops_core.io.publish import publish_file, publish_text, staged
from tests.conftest import make_tiny_scene
from tests.helpers.hostile import assert_one_line_error, drops, make_project, readonly, tmpfs, tree

STAGES = {
    # torch.save straight into the artifact, as the motion fit's checkpoints do: a RuntimeError on a full disk
    "big": """
import torch
def run(ctx):
    torch.save(torch.zeros(ctx.params["floats"]), ctx.out / "model.pt")
""",
    "pub": """
def run(ctx):
    (ctx.out / "report.html").write_text("r" * ctx.params["size"])
""",
}
PIPELINE = """
profiles: {cpu: {device: cpu}}
stages:
  big: {module: diskstages.big, needs: [], params: {floats: 16}, outs: [model.pt]}
  pub: {module: diskstages.pub, needs: [], params: {size: 10}, outs: [report.html], publish: [report.html]}
"""


@pytest.fixture
def project(tmp_path, monkeypatch):
    pipeline = make_project(tmp_path / "proj", "diskstages", STAGES, PIPELINE, monkeypatch)
    monkeypatch.setenv("DROPS_ARTIFACTS", str(tmp_path / "store"))
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "outputs"))
    return pipeline, make_tiny_scene(tmp_path / "scenes" / "tiny")


def test_torch_save_on_a_full_store_is_one_line(project, tmp_path):
    pipeline, scene = project
    with tmpfs(tmp_path / "store", "256k"):
        res = drops("run", scene, "--pipeline", pipeline, "--set", "big.floats=200000")  # 800 kB
        assert_one_line_error(res, "model.pt", "free on its file system", "nothing was cached")
        assert not list((tmp_path / "store" / "tiny" / "big").glob(".tmp-*"))
        del res  # in-process only: the failed run's traceback holds torch's open (deleted) file until collected
        gc.collect()
        res = drops("run", scene, "--pipeline", pipeline)  # small enough: the next run is correct
        assert res.exit_code == 0, res.output


def test_checked_torch_save_names_the_file(tmp_path):
    with tmpfs(tmp_path / "d", "64k"):
        with pytest.raises(DiskWriteError, match=r"cannot write .*motion_model\.pt: .*free"):
            checked_torch_save(torch.zeros(100000), tmp_path / "d" / "motion_model.pt")
        assert list((tmp_path / "d").iterdir()) == []


def test_a_ply_on_a_full_disk_names_the_ply_not_the_folder(tmp_path):
    from drops_core.gaussians import GaussianSet

    n = 20000
    g = GaussianSet(
        torch.zeros(n, 3), torch.ones(n, 4), torch.ones(n, 3), torch.ones(n), torch.ones(n, 3), torch.ones(n)
    )
    with tmpfs(tmp_path / "d", "64k"):
        with pytest.raises(DiskWriteError, match=r"cannot write .*prescan_3dgs\.ply: .*free"):
            g.save_ply(tmp_path / "d" / "prescan_3dgs.ply")
        assert list((tmp_path / "d").iterdir()) == []


def test_a_full_outputs_folder_is_one_line_and_keeps_the_old_file(project, tmp_path):
    pipeline, scene = project
    out = tmp_path / "outputs"
    with tmpfs(out, "128k"):
        assert drops("run", scene, "--pipeline", pipeline).exit_code == 0
        old = (out / "tiny" / "report.html").read_text()
        res = drops("run", scene, "--pipeline", pipeline, "--set", "pub.size=300000")
        assert_one_line_error(res, str(out / "tiny" / "report.html"), "free")
        assert (out / "tiny" / "report.html").read_text() == old  # not truncated
        assert sorted(p.name for p in (out / "tiny").iterdir()) == [".scene.json", "report.html", "run.log"]
    res = drops("run", scene, "--pipeline", pipeline, "--set", "pub.size=300000")  # room again: correct
    assert res.exit_code == 0, res.output
    assert len((out / "tiny" / "report.html").read_text()) == 300000


def test_a_staged_export_on_a_full_disk_names_the_final_file(tmp_path):
    out = tmp_path / "out"
    with tmpfs(out, "64k"):
        publish_text(out / "report.html", "old report", out)
        with pytest.raises(DiskWriteError) as e, staged(out, out) as stage:
            (stage / "report.html").write_text("x" * 200000)
        assert str(out / "report.html") in str(e.value) and ".staging-" not in str(e.value)
        assert (out / "report.html").read_text() == "old report"
        assert sorted(p.name for p in out.iterdir()) == ["report.html"]


@pytest.mark.parametrize("command", [["run"], ["gc"], ["stage", "pub"]])
def test_a_read_only_store_is_one_line(project, tmp_path, command):
    pipeline, scene = project
    assert drops("run", scene, "--pipeline", pipeline).exit_code == 0
    store = tmp_path / "store"
    before = tree(store)
    with readonly(store):
        args = command + ([scene, "--pipeline", pipeline] if command[0] != "gc" else [])
        assert_one_line_error(drops(*args), str(store), "read-only file system", "DROPS_ARTIFACTS")
        assert tree(store) == before
    assert drops("run", scene, "--pipeline", pipeline).exit_code == 0  # writable again: fine


@pytest.mark.parametrize("command", [["run"], ["stage", "pub"]])
def test_read_only_outputs_are_one_line(project, tmp_path, command):
    pipeline, scene = project
    assert drops("run", scene, "--pipeline", pipeline).exit_code == 0
    out = tmp_path / "outputs"
    before = tree(out)
    with readonly(out):
        res = drops(*command, scene, "--pipeline", pipeline)
        assert_one_line_error(res, str(out / "tiny"), "read-only file system", "DROPS_OUTPUTS")
    assert tree(out) == before


def test_a_disk_that_fills_during_a_publish_keeps_the_old_file(tmp_path, monkeypatch):
    src = tmp_path / "big.bin"
    src.write_bytes(b"n" * 300000)
    out = tmp_path / "out"
    with tmpfs(out, "128k"):
        publish_text(out / "big.bin", "old", out)

        class Roomy:  # the space check passes (another writer fills the disk after it), the copy then fails
            f_bavail, f_frsize = 10**9, 4096

        monkeypatch.setattr("drops_core.io.publish.os.fstatvfs", lambda fd: Roomy())
        with pytest.raises(DiskWriteError, match=r"cannot write .*/out/big\.bin: No space left on device .*free"):
            publish_file(src, out / "big.bin", out)
        assert (out / "big.bin").read_text() == "old"
        assert sorted(p.name for p in out.iterdir()) == ["big.bin"]

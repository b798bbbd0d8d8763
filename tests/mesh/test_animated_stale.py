"""Issue 28: an animated.glb / animated.usdc that this export leaves out (its param off, over animated_max_mb, nothing
to mesh) does not stay in outputs/<scene>/ from an earlier export looking current: it is recorded as withdrawn
(drops_core.io.publish.mark_withdrawn) and publishing removes the old copy (through no link), logging why — both
for the pipeline's publish step (drops run) and for the staged folder of ``drops export``."""

from __future__ import annotations

import logging
import os

import pytest

from drops_core.io.publish import LinkRefused, mark_withdrawn, staged, withdraw, withdraw_stale, withdrawn
from drops_core.pipeline.config import stage_config
from tests.conftest import make_tiny_scene
from tests.helpers.hostile import drops, make_project
from tests.helpers.toy_dynamic import toy_model

TINY = dict(mesh_resolution=16, mesh_views=6, mesh_view_size=32, mesh_faces=500)


class _Scene:
    name, fps, meta, views = "toy", 10.0, {}, []

    def split(self, name):
        return []


def _export(out, caplog, **params):
    from drops_core.mesh.animated import export_animated

    with caplog.at_level(logging.INFO, logger="drops"):
        return export_animated(toy_model(), _Scene(), out, stage_config("export", **TINY, **params), None)


@pytest.mark.parametrize(
    "params, gone, why",
    [
        (dict(animated_max_mb=0.001), ["animated.glb", "animated.usdc"], "MB > export.animated_max_mb 0.001"),
        (dict(gltf=False), ["animated.glb"], "export.gltf is false"),
        (dict(usd=False), ["animated.usdc"], "export.usd is false"),
        (dict(gltf=False, usd=False), ["animated.glb", "animated.usdc"], "is false"),
    ],
)
def test_drops_export_staging_removes_the_stale_files_it_left_out(tmp_path, caplog, params, gone, why):
    base = tmp_path / "outputs"
    out = base / "toy"
    out.mkdir(parents=True)
    for name in ("animated.glb", "animated.usdc", "other.txt"):
        (out / name).write_bytes(b"from an earlier export")
    with caplog.at_level(logging.INFO, logger="drops"), staged(out, base) as tmp:
        written, _ = _export(tmp, caplog, **params)
        assert set(withdrawn(tmp)) == set(gone)
    kept = {"animated.glb", "animated.usdc", "other.txt"} - set(gone)
    assert sorted(p.name for p in out.iterdir()) == sorted(kept)  # no marker file published either
    for name in kept - {"other.txt"}:
        assert (out / name).read_bytes() != b"from an earlier export"  # written fresh
    assert (out / "other.txt").read_bytes() == b"from an earlier export"
    for name in gone:
        line = next(ln for ln in caplog.text.splitlines() if f"removed {out / name} from an earlier run" in ln)
        assert why in line


def test_nothing_to_mesh_withdraws_both(tmp_path, caplog):
    import torch

    from drops_core.mesh.animated import export_animated

    m = toy_model()
    m.canonical.fg = torch.zeros(len(m.canonical))
    written, anim = export_animated(m, _Scene(), tmp_path, stage_config("export", **TINY), None)
    assert written == [] and anim is None
    marks = withdrawn(tmp_path)
    assert sorted(marks) == ["animated.glb", "animated.usdc"] and "no foreground Gaussians" in marks["animated.glb"]


def test_withdraw_follows_no_link_and_removes_only_regular_files(tmp_path):
    base = tmp_path / "out"
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "animated.glb").write_text("precious")
    (base / "s").mkdir(parents=True)
    os.symlink(victim, base / "s" / "via")
    with pytest.raises(LinkRefused, match="symbolic link"):
        withdraw(base / "s" / "via" / "animated.glb", base)
    os.symlink(victim / "animated.glb", base / "s" / "animated.glb")
    with pytest.raises(LinkRefused, match="symbolic link"):
        withdraw(base / "s" / "animated.glb", base)
    assert (victim / "animated.glb").read_text() == "precious" and (base / "s" / "animated.glb").is_symlink()
    assert withdraw(base / "s" / "absent.glb", base) is False
    (base / "s" / "f.glb").write_text("old")
    assert withdraw(base / "s" / "f.glb", base) is True and not (base / "s" / "f.glb").exists()
    src = tmp_path / "art"
    src.mkdir()
    mark_withdrawn(src, "../../escape", "x")
    with pytest.raises(ValueError):
        withdraw_stale(src, base / "s", base)
    assert withdraw_stale(src, base / "s", base, only=["animated.glb"]) == []  # not a published name: ignored


STAGE = """
def run(ctx):
    from drops_core.io.publish import mark_withdrawn

    if ctx.params["big"]:
        mark_withdrawn(ctx.out, "animated.glb", "9 MB > export.animated_max_mb 1")
    else:
        (ctx.out / "animated.glb").write_text("mesh")
    (ctx.out / "o.txt").write_text("fresh")
"""
PIPELINE = """
profiles: {cpu: {device: cpu}}
stages:
  s: {module: stalestages.s, needs: [], params: {big: false}, outs: [o.txt], publish: [o.txt, animated.glb]}
"""


def test_drops_run_removes_a_published_file_its_artifact_left_out(tmp_path, monkeypatch, caplog):
    pipeline = make_project(tmp_path / "proj", "stalestages", {"s": STAGE}, PIPELINE, monkeypatch)
    monkeypatch.setenv("DROPS_ARTIFACTS", str(tmp_path / "store"))
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "outputs"))
    scene = make_tiny_scene(tmp_path / "scenes" / "tiny")
    out = tmp_path / "outputs" / "tiny"
    assert drops("run", scene, "--pipeline", pipeline).exit_code == 0
    assert (out / "animated.glb").read_text() == "mesh"
    with caplog.at_level(logging.INFO, logger="drops"):
        res = drops("run", scene, "--pipeline", pipeline, "--set", "s.big=true")
    assert res.exit_code == 0, res.output
    assert not (out / "animated.glb").exists() and (out / "o.txt").read_text() == "fresh"
    assert f"removed {out / 'animated.glb'} from an earlier run: this run left it out (9 MB" in caplog.text
    assert not (out / ".withdrawn.json").exists()
    assert drops("run", scene, "--pipeline", pipeline).exit_code == 0  # the earlier key, cached: published again
    assert (out / "animated.glb").read_text() == "mesh"
    (out / "animated.glb").write_text("stale")
    assert drops("run", scene, "--pipeline", pipeline, "--set", "s.big=true").exit_code == 0  # cached, still removed
    assert not (out / "animated.glb").exists()

"""Hostile input: scene names that would escape or collide in the store, render camera tables with unsafe split names
or non-finite cameras, and scenes whose counts, sizes or frame coverage are out of bounds. Every case exits 2 with a
clear message, no traceback, and writes nothing outside the store or ``--out``."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import pytest
from click.testing import CliRunner

from drops_core.cli import cli
from drops_core.io import read_table, write_table
from drops_core.scene.validate import validate_scene
from tests.conftest import make_tiny_scene

PIPELINE = """profiles: {cpu: {device: cpu}}
stages:
  s: {module: hostilestages.s, needs: [], params: {}, outs: [o.txt], publish: [o.txt]}
"""


@pytest.fixture
def project(tmp_path, monkeypatch):
    proj = tmp_path / "proj"
    (proj / "hostilestages").mkdir(parents=True)
    (proj / "hostilestages" / "__init__.py").write_text("")
    (proj / "hostilestages" / "s.py").write_text("def run(ctx):\n    (ctx.out / 'o.txt').write_text('x')\n")
    (proj / "pipeline.yaml").write_text(PIPELINE)
    monkeypatch.syspath_prepend(str(proj))
    monkeypatch.setenv("DROPS_ARTIFACTS", str(tmp_path / "box" / "store"))
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "box" / "outputs"))
    return proj / "pipeline.yaml"


def _cli(*args):
    return CliRunner().invoke(cli, list(args))


def _files_outside(tmp_path: Path, *allowed: Path) -> list[str]:
    """Files under tmp_path that are in none of the ``allowed`` folders (the pipeline project aside)."""
    allowed = [a.resolve() for a in allowed] + [(tmp_path / "proj").resolve()]
    return sorted(
        str(p) for p in tmp_path.rglob("*") if p.is_file() and not any(p.resolve().is_relative_to(a) for a in allowed)
    )


def _set_name(scene: Path, name):
    meta = json.loads((scene / "scene.json").read_text())
    meta["name"] = name
    (scene / "scene.json").write_text(json.dumps(meta))  # ensure_ascii: a lone surrogate is written as \udc80


@pytest.mark.parametrize(
    "name", ["../ESCAPED", "/tmp/drops-abs-ESCAPED", "", "a/b", "\udc80", ".hidden", "-x", "x" * 129]
)
@pytest.mark.parametrize("command", ["run", "status"])
def test_unsafe_scene_names_are_refused(tmp_path, project, name, command):
    scene = make_tiny_scene(tmp_path / "scenes" / "s")
    _set_name(scene, name)
    res = _cli(command, str(scene), "--pipeline", str(project))
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output and "'name' is " in res.output and "letters, digits" in res.output
    problems = [ln for ln in res.output.splitlines() if ln.startswith("  - ")]
    assert len(problems) == 1, res.output
    assert _files_outside(tmp_path, tmp_path / "scenes") == []  # nothing written anywhere
    assert not Path("/tmp/drops-abs-ESCAPED").exists()


def test_validate_names_the_unsafe_name(tmp_path):
    scene = make_tiny_scene(tmp_path / "s")
    _set_name(scene, "../ESCAPED")
    res = _cli("validate", str(scene))
    assert res.exit_code == 2 and "'name' is '../ESCAPED'" in res.output


def test_two_scene_folders_with_one_name_do_not_share_the_store(tmp_path, project):
    a = make_tiny_scene(tmp_path / "scenes" / "a", name="same")
    b = make_tiny_scene(tmp_path / "scenes" / "b", name="same")
    assert _cli("run", str(a), "--pipeline", str(project)).exit_code == 0
    res = _cli("run", str(b), "--pipeline", str(project))
    assert res.exit_code == 2, res.output
    err = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and "scene name 'same' is already used" in err[0] and str(a.resolve()) in err[0]
    assert _cli("run", str(a), "--pipeline", str(project)).exit_code == 0  # the first scene is unaffected


def test_a_moved_scene_takes_its_name_over(tmp_path, project):
    a = make_tiny_scene(tmp_path / "scenes" / "a", name="moving")
    assert _cli("run", str(a), "--pipeline", str(project)).exit_code == 0
    moved = a.rename(tmp_path / "scenes" / "moved")
    res = _cli("run", str(moved), "--pipeline", str(project))
    assert res.exit_code == 0, res.output


# -- validate: coverage and bounds ------------------------------------------------------------------------------
def _edit_meta(scene, **kv):
    meta = json.loads((scene / "scene.json").read_text())
    meta.update(kv)
    (scene / "scene.json").write_text(json.dumps(meta))


def _run_refused(scene, project, fragment):
    res = _cli("run", str(scene), "--pipeline", str(project))
    assert res.exit_code == 2 and "Traceback" not in res.output and fragment in res.output, res.output
    return res


def test_video_rows_must_cover_every_frame(tmp_path, project):
    scene = make_tiny_scene(tmp_path / "scenes" / "s", frames=2)
    _edit_meta(scene, num_frames=5)
    problems = validate_scene(scene)
    assert len(problems) == 1 and "no video row for frame(s) 2, 3, 4 of num_frames=5" in problems[0], problems
    _run_refused(scene, project, "no video row for frame(s) 2, 3, 4")
    assert _files_outside(tmp_path, tmp_path / "scenes") == []


def test_num_frames_is_bounded(tmp_path, project):
    scene = make_tiny_scene(tmp_path / "scenes" / "s")
    _edit_meta(scene, num_frames=10**12)
    _run_refused(scene, project, "'num_frames' is 1000000000000, expected an integer in 1..100000")


def _png_header_only(path: Path, w: int, h: int):
    """A PNG whose header claims w×h pixels (signature, IHDR, an empty IDAT, IEND): decoding it would allocate w·h·3."""

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"")) + chunk(b"IEND", b"")
    )


def _set_row(scene, i, **kv):
    rows = read_table(scene / "cameras.parquet").to_pylist()
    rows[i].update(kv)
    from drops_core.scene.format import CAMERA_SCHEMA

    write_table(scene / "cameras.parquet", {f.name: [r[f.name] for r in rows] for f in CAMERA_SCHEMA}, CAMERA_SCHEMA)


def test_huge_image_headers_are_refused_before_decoding(tmp_path, project, monkeypatch):
    import cv2

    scene = make_tiny_scene(tmp_path / "scenes" / "s")
    _png_header_only(scene / "video" / "0000_00.png", 60000, 60000)
    monkeypatch.setattr(cv2, "imread", lambda *a, **k: pytest.fail("an image was decoded"))
    problems = validate_scene(scene)
    # (OpenImageIO refuses the header outright: 60000×60000 pixels cannot come from a 65-byte file)
    assert len(problems) == 1 and "video/0000_00.png': cannot be decoded" in problems[0], problems
    assert "corrupt PNG" in problems[0] and "malicious header" in problems[0], problems
    _set_row(scene, 2, width=60000, height=60000)  # a row that agrees with the header is out of bounds instead
    problems = validate_scene(scene)
    assert any("width 60000 must be > 0 (and at most 16384)" in p for p in problems), problems
    _run_refused(scene, project, "at most 16384")


# -- drops render ------------------------------------------------------------------------------------------------
@pytest.fixture
def fitted(tmp_path, monkeypatch):
    from drops_core.pipeline import Runner, load_pipeline
    from tests.helpers.toy_dynamic import make_toy_project

    pipe, scene = make_toy_project(tmp_path / "toyroot", monkeypatch)
    Runner(load_pipeline(pipe), scene, show_progress=False).run(until="dmp_fit")
    return pipe, scene


def _camera_table(scene, path, **override):
    rows = [r for r in read_table(scene / "cameras.parquet").to_pylist() if r["split"] == "video"][:2]
    cols = {
        k: [r[k] for r in rows] for k in ("split", "view", "frame", "fx", "fy", "cx", "cy", "w2c", "width", "height")
    }
    for k, v in override.items():
        cols[k][0] = v
    write_table(path, cols)
    return path


@pytest.mark.parametrize(
    "override, fragment",
    [
        ({"split": "../X"}, "split '../X' is not allowed"),
        ({"split": "/tmp/drops-render-ESCAPED"}, "is not allowed"),
        ({"fx": float("nan")}, "non-finite camera values"),
        ({"cx": float("inf")}, "non-finite camera values"),
        ({"w2c": [float("nan")] * 16}, "non-finite camera values"),
        ({"fx": -3.0}, "must be > 0"),
        ({"width": 10**6}, "must be in 1..16384"),
    ],
)
def test_render_refuses_unsafe_rows(tmp_path, fitted, override, fragment):
    pipe, scene = fitted
    cams = _camera_table(scene, tmp_path / "cams.parquet", **override)
    before = _files_outside(tmp_path, tmp_path / "toyroot", tmp_path / "cams.parquet")
    res = _cli("render", str(scene), "--cameras", str(cams), "--out", str(tmp_path / "out"), "--pipeline", str(pipe))
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0] and "Traceback" not in res.output, res.output
    assert _files_outside(tmp_path, tmp_path / "toyroot", tmp_path / "cams.parquet") == before == []
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
    assert not Path("/tmp/drops-render-ESCAPED_000_0000.png").exists()

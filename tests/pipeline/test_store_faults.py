"""Faults: a short write (disk full) is an error naming the file and the free space, nothing is committed and the next
run rebuilds; a checkpoint with a planted pickle is refused and nothing in it runs; identical content gives identical
bytes (no timestamps in EXRs: preparing the demo twice gives byte-identical scenes)."""

from __future__ import annotations

import errno
import hashlib
import os
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from drops_core.cli import cli
from drops_core.errors import DiskWriteError, MissingCheckpointError
from drops_core.io import exr, images, read_exr, tables
from drops_core.pipeline import ArtifactStore, Runner, load_pipeline

STAGE = """
import numpy as np
from drops_core.io import write_exr, write_png, write_table
def run(ctx):
    kind = ctx.params["kind"]
    if kind == "exr":
        write_exr(ctx.out / "d.exr", np.ones((8, 8), np.float32))
    elif kind == "png":
        write_png(ctx.out / "d.png", np.ones((8, 8, 3), np.float32))
    elif kind == "parquet":
        write_table(ctx.out / "d.parquet", {"x": [1, 2, 3]})
    else:
        (ctx.out / "d.txt").write_text("x")
"""


@pytest.fixture
def writer(tmp_path, monkeypatch, tiny_scene):
    proj = tmp_path / "proj"
    (proj / "faultstages").mkdir(parents=True)
    (proj / "faultstages" / "__init__.py").write_text("")
    (proj / "faultstages" / "w.py").write_text(STAGE)
    (proj / "pipeline.yaml").write_text(
        "profiles: {cpu: {device: cpu}}\nstages:\n"
        "  w: {module: faultstages.w, needs: [], params: {kind: exr}, outs: []}\n"
    )
    monkeypatch.syspath_prepend(str(proj))
    for m in [k for k in sys.modules if k.startswith("faultstages")]:
        del sys.modules[m]
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "outputs"))
    monkeypatch.setenv("DROPS_ARTIFACTS", str(tmp_path / "store"))

    def make(kind):
        cfg = load_pipeline(proj / "pipeline.yaml", overrides=[f"w.kind={kind}"])
        return Runner(cfg, tiny_scene, store=ArtifactStore(tmp_path / "store"), show_progress=False)

    make.pipeline, make.scene, make.store = proj / "pipeline.yaml", tiny_scene, tmp_path / "store"
    return make


class _ShortOutput:
    """An OpenImageIO ImageOutput whose close() leaves half the file, as a full disk does, and reports failure."""

    def __init__(self, real, path):
        self.real, self.path = real, path

    def open(self, *a):
        return self.real.open(*a)

    def write_image(self, *a):
        return self.real.write_image(*a)

    def close(self):
        self.real.close()
        size = os.path.getsize(self.path)
        with open(self.path, "r+b") as f:
            f.truncate(size // 2)
        return False


def _patch_exr_short_write(monkeypatch):
    real = exr._oiio()

    class Oiio:
        ImageSpec = real.ImageSpec
        geterror = staticmethod(lambda: "No space left on device")

        class ImageOutput:
            @staticmethod
            def create(path):
                return _ShortOutput(real.ImageOutput.create(path), path)

    monkeypatch.setattr(exr, "_oiio", lambda: Oiio)


def _patch_png_short_write(monkeypatch):
    real = images.cv2.imwrite

    def short(path, arr):
        real(path, arr)
        with open(path, "r+b") as f:
            f.truncate(10)
        return False

    monkeypatch.setattr(images.cv2, "imwrite", short)


def _patch_parquet_enospc(monkeypatch):
    def full(table, path, **kw):
        Path(path).write_bytes(b"PAR1")  # a partial file is left behind...
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(tables.pq, "write_table", full)


def _patch_text_enospc(monkeypatch):
    real = Path.write_text

    def full(self, *a, **kw):
        if self.name == "d.txt":
            raise OSError(errno.ENOSPC, "No space left on device", str(self))
        return real(self, *a, **kw)

    monkeypatch.setattr(Path, "write_text", full)


PATCHES = {
    "exr": (_patch_exr_short_write, "d.exr"),
    "png": (_patch_png_short_write, "d.png"),
    "parquet": (_patch_parquet_enospc, "d.parquet"),
    "text": (_patch_text_enospc, "d.txt"),
}


@pytest.mark.parametrize("kind", list(PATCHES))
def test_a_short_write_is_a_clear_error_and_nothing_is_committed(writer, monkeypatch, kind):
    patch, fname = PATCHES[kind]
    with monkeypatch.context() as m:
        patch(m)
        with pytest.raises(DiskWriteError) as e:
            writer(kind).run()
    msg = str(e.value)
    assert fname in msg and " free on its file system" in msg, msg
    r = writer(kind)
    assert not r.store.is_complete("tiny", "w", r.key("w"))
    stage_dir = r.store.stage_dir("tiny", "w")
    assert not [p for p in stage_dir.iterdir() if p.name.startswith(".tmp-")]  # the partial folder is gone
    assert not r.run()["w"]["cached"]  # the next run (disk freed) rebuilds...
    assert r.store.verify("tiny", "w", r.key("w")) == []  # ...a complete artifact


def test_a_short_exr_write_through_the_cli_is_one_line_exit_2(writer, monkeypatch):
    _patch_exr_short_write(monkeypatch)
    res = CliRunner().invoke(cli, ["run", str(writer.scene), "--pipeline", str(writer.pipeline)])
    assert res.exit_code == 2, res.output
    err = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and "d.exr" in err[0] and "free" in err[0] and "Traceback" not in res.output


def test_write_exr_leaves_no_partial_file(tmp_path, monkeypatch):
    _patch_exr_short_write(monkeypatch)
    with pytest.raises(DiskWriteError, match="x.exr"):
        exr.write_exr(tmp_path / "x.exr", np.zeros((4, 4), np.float32))
    assert not (tmp_path / "x.exr").exists()


def test_exr_files_carry_no_timestamp(tmp_path):
    import OpenImageIO as oiio

    a = exr.write_exr(tmp_path / "a.exr", np.arange(16, dtype=np.float32).reshape(4, 4))
    inp = oiio.ImageInput.open(str(a))
    names = [x.name for x in inp.spec().extra_attribs]
    inp.close()
    assert "DateTime" not in names
    np.testing.assert_array_equal(read_exr(a), np.arange(16, dtype=np.float32).reshape(4, 4))


def _tree_digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_preparing_the_demo_twice_gives_byte_identical_files(tmp_path):
    outs = []
    for run in ("1", "2"):
        out = tmp_path / run / "demo"
        res = CliRunner().invoke(cli, ["prepare", "demo", "--out", str(out), "--res", "24", "--frames", "2"])
        assert res.exit_code == 0, res.output
        outs.append(_tree_digest(out))
    assert any(f.endswith(".exr") for f in outs[0])
    assert outs[0] == outs[1]


# -- planted pickles -------------------------------------------------------------------------------------------
class _Planted:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _plant(path: Path, marker: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"trainer": _Planted(marker), "history": []}, path)


def test_a_planted_pickle_in_the_fit_checkpoint_is_refused(tmp_path):
    from drops_core.motion import fit as fit_mod

    marker = tmp_path / "PWNED"
    _plant(tmp_path / "scratch" / fit_mod.CHECKPOINT, marker)

    class Trainer:  # fit() only reaches the model's device before it loads the checkpoint
        class model:
            canon_means = torch.zeros(1)

    with pytest.raises(MissingCheckpointError, match="refusing to load motion-fit checkpoint"):
        fit_mod.fit(Trainer(), [], 1, render_fn=None, checkpoint_dir=tmp_path / "scratch", checkpoint_every=1)
    assert not marker.exists()


def test_a_planted_pickle_in_a_user_checkpoint_is_refused(tmp_path):
    from drops_core.preprocess import adapters

    marker = tmp_path / "PWNED"
    _plant(tmp_path / "model.pth", marker)
    with pytest.raises(MissingCheckpointError, match="refusing to load checkpoint"):
        adapters._torch_load(tmp_path / "model.pth")
    assert not marker.exists()
    torch.save({"w": torch.ones(2)}, tmp_path / "ok.pth")  # a plain state_dict still loads
    assert torch.equal(adapters._torch_load(tmp_path / "ok.pth")["w"], torch.ones(2))


def test_no_torch_load_without_weights_only_in_the_code():
    root = Path(__file__).resolve().parents[2]
    offenders = []
    for f in list((root / "drops_core").rglob("*.py")) + list((root / "stages").rglob("*.py")):
        src = f.read_text()
        if "weights_only=False" in src or ("torch.load(" in src and "weights_only=True" not in src):
            offenders.append(str(f.relative_to(root)))
    assert offenders == []

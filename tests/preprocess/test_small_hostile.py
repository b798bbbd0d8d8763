"""Smaller cases of issue 30 (case 10): pycolmap leaves no log files in the system temp folder, and `drops view`
says that a page served beyond this machine has no password."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from drops_core.viewer import server

ROOT = Path(__file__).resolve().parents[2]
SFM = textwrap.dedent("""
    import sys
    import numpy as np
    if sys.argv[2] == "raw":  # pycolmap imported directly: glog's default log files
        import pycolmap
        import drops_core.preprocess.colmap_logs as c
        c._quiet = True
    from drops_core.preprocess.sfm import extract_and_match
    rng = np.random.default_rng(0)
    images = {f"v{i}": rng.integers(0, 255, (64, 64, 3), dtype=np.uint8) for i in range(2)}
    extract_and_match(images, (60.0, 60.0, 31.5, 31.5), sys.argv[1], upsample=1, num_threads=1, max_features=200)
""")


def _temp_files_after_sfm(tmp_path: Path, mode: str) -> list[str]:
    temp = tmp_path / f"systemp-{mode}"
    temp.mkdir()
    env = dict(os.environ, TMPDIR=str(temp), PYTHONPATH=str(ROOT))
    work = tmp_path / f"work-{mode}"
    res = subprocess.run([sys.executable, "-c", SFM, str(work), mode], env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    return sorted(p.name for p in temp.iterdir())


def test_pycolmap_leaves_no_log_files_in_the_temp_folder(tmp_path):
    assert _temp_files_after_sfm(tmp_path, "drops") == []
    assert any(".log.INFO." in n for n in _temp_files_after_sfm(tmp_path, "raw"))  # what it did before


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.20", "::", "myhost.example"])
def test_serving_beyond_this_machine_warns_that_there_is_no_password(host):
    w = server.exposure_warning(host)
    assert w is not None and host in w and "no password" in w


@pytest.mark.parametrize("host", ["127.0.0.1", "localhost", "::1", "127.0.0.2"])
def test_serving_locally_does_not_warn(host):
    assert server.exposure_warning(host) is None


def test_view_prints_the_warning(monkeypatch):
    class FakeViewer:
        url = "http://0.0.0.0:8080/"

        def __init__(self, *a, **k):
            pass

        def stop(self):
            pass

    def interrupt(_):
        raise KeyboardInterrupt

    monkeypatch.setattr(server, "Viewer", FakeViewer)
    monkeypatch.setattr(server.time, "sleep", interrupt)
    lines = []

    class Data:
        name, num_gaussians, num_frames = "demo", 10, 2

    server.serve(Data(), "0.0.0.0", 8080, echo=lines.append)
    assert any("no password" in ln for ln in lines), lines

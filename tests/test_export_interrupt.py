"""`drops export` and interrupts (issue 30, cases 5 and 6): export takes the scene lock; Ctrl-C at any moment ends the
process (no process left in its group, the lock free) and the next export is complete; a process stuck after an
interrupt is ended by the watchdog."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from hostile import assert_one_line_error, drops

from drops_core.cli import cli
from drops_core.pipeline import ArtifactStore
from drops_core.pipeline.lock import SceneLock, StoreBusyError

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def fitted(tmp_path, monkeypatch):
    """The toy project run up to evaluate (a fitted model and its metrics, nothing exported yet)."""
    from toy_dynamic import make_toy_project

    pipe, scene = make_toy_project(tmp_path, monkeypatch)
    res = CliRunner().invoke(cli, ["run", str(scene), "--pipeline", str(pipe), "--until", "evaluate"])
    assert res.exit_code == 0, res.output
    return pipe, scene, tmp_path / "outputs" / "toy"


def _env(pipe: Path) -> dict:
    import torch

    env = dict(os.environ, OMP_NUM_THREADS=str(torch.get_num_threads()))  # keys hold the thread count: match ours
    env["PYTHONPATH"] = os.pathsep.join([str(pipe.parent), str(ROOT), str(ROOT / "tests"), env.get("PYTHONPATH", "")])
    return env


def _lock_is_free(store: Path, scene: str = "toy") -> bool:
    try:
        SceneLock(store / scene).acquire(wait=False).release()
        return True
    except StoreBusyError:
        return False


def test_export_takes_the_scene_lock(fitted):
    pipe, scene, out = fitted
    with ArtifactStore().lock("toy").acquire():  # a run holds the scene
        res = drops("export", scene, "--pipeline", pipe)
        assert_one_line_error(res, "another run holds", "--wait")
        assert not (out / "report.html").exists() and not list(out.glob(".staging-*"))
    res = drops("export", scene, "--pipeline", pipe)
    assert res.exit_code == 0, res.output
    assert (out / "report.html").is_file() and not list(out.glob(".staging-*"))


def _group_gone(pgid: int, timeout_s: float = 30.0) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False


def _interrupt_exports(fitted, tries: int, seed: int):
    """Start `drops export` ``tries`` times and send its process group Ctrl-C's SIGINT (as a terminal does) after a
    random delay; every time the process ends, leaves no process in its group and frees the lock."""
    pipe, scene, out = fitted
    rng = random.Random(seed)
    store = Path(os.environ["DROPS_ARTIFACTS"])
    cmd = [
        sys.executable,
        "-c",
        "from drops_core.cli import main; main()",
        "export",
        str(scene),
        "--pipeline",
        str(pipe),
    ]
    for i in range(tries):
        p = subprocess.Popen(
            cmd, env=_env(pipe), start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE
        )
        time.sleep(rng.uniform(0.5, 9.0))  # from start-up to the end of the export (about 6-8 s here)
        with_signal = p.poll() is None
        if with_signal:
            os.killpg(p.pid, signal.SIGINT)
        try:
            _, err = p.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.communicate()
            pytest.fail(f"try {i}: `drops export` still running 60 s after Ctrl-C (it hung)")
        assert _group_gone(p.pid), f"try {i}: a process of the export's group is still alive"
        assert _lock_is_free(store), f"try {i}: the scene lock is still held"
        assert b"Traceback" not in err, err.decode()
        ok = (0, 130, 2, -signal.SIGINT) if with_signal else (0,)  # -SIGINT: interrupted while Python started
        assert p.returncode in ok, (p.returncode, err.decode())
    res = subprocess.run(cmd, env=_env(pipe), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr  # the next export is complete
    assert (out / "report.html").read_text().rstrip().endswith("</html>")
    assert not list(out.glob(".staging-*")) and not list(out.glob(".*.part"))


def test_ctrl_c_during_export_never_hangs_or_keeps_the_lock(fitted):
    _interrupt_exports(fitted, tries=1, seed=0)


@pytest.mark.slow
def test_ctrl_c_during_export_stress(fitted):
    _interrupt_exports(fitted, tries=30, seed=1)


STUCK = textwrap.dedent("""
    import sys, threading, time
    from drops_core.pipeline import watchdog
    from drops_core.pipeline.lock import SceneLock
    watchdog.install(grace_s=1.0)
    lock = SceneLock(sys.argv[1]).acquire()
    held = threading.Lock()
    held.acquire()  # as the lock a stuck library thread waits for, never released
    print("ready", flush=True)
    try:
        time.sleep(600)
    finally:  # the unwinding blocks for ever, as `drops export` did inside viser's stop()
        while True:
            held.acquire(timeout=3600)
""")


def test_the_watchdog_ends_a_process_stuck_after_ctrl_c(tmp_path):
    p = subprocess.Popen(
        [sys.executable, "-c", STUCK, str(tmp_path / "scene")],
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert p.stdout.readline().strip() == "ready"
    assert not _lock_is_free(tmp_path, "scene")
    p.send_signal(signal.SIGINT)
    try:
        _, err = p.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        p.kill()
        pytest.fail("the stuck process was not ended after Ctrl-C")
    assert p.returncode == 130 and "exiting now" in err, (p.returncode, err)
    assert _lock_is_free(tmp_path, "scene")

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

from drops_core.cli import cli
from drops_core.pipeline import ArtifactStore
from drops_core.pipeline.lock import SceneLock, StoreBusyError
from tests.conftest import make_tiny_scene
from tests.helpers.hostile import assert_one_line_error, drops

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def fitted(tmp_path, monkeypatch):
    """The toy project run up to evaluate (a fitted model and its metrics, nothing exported yet)."""
    from tests.helpers.toy_dynamic import make_toy_project

    pipe, scene = make_toy_project(tmp_path, monkeypatch)
    res = CliRunner().invoke(cli, ["run", str(scene), "--pipeline", str(pipe), "--until", "evaluate"])
    assert res.exit_code == 0, res.output
    return pipe, scene, tmp_path / "outputs" / "toy"


def _env(pipe: Path) -> dict:
    import torch

    env = dict(os.environ, OMP_NUM_THREADS=str(torch.get_num_threads()))  # keys hold the thread count: match ours
    env["PYTHONPATH"] = os.pathsep.join([str(pipe.parent), str(ROOT), env.get("PYTHONPATH", "")])
    return env


def _lock_is_free(store: Path, scene: str = "toy") -> bool:
    try:
        SceneLock(store / scene).acquire(wait=False).release()
        return True
    except StoreBusyError:
        return False


def test_export_takes_the_scene_lock(tmp_path, monkeypatch):
    monkeypatch.setenv("DROPS_ARTIFACTS", str(tmp_path / "store"))
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "outputs"))
    scene = make_tiny_scene(tmp_path / "tiny")
    with ArtifactStore().lock("tiny").acquire():  # a run holds the scene
        assert_one_line_error(drops("export", scene), "another run holds", "--wait")
        assert not (tmp_path / "outputs").exists()  # nothing written while refused
    # free again: export goes on (and says that this tiny scene has no fitted model yet)
    assert_one_line_error(drops("export", scene), "no fitted model", "drops run")
    assert _lock_is_free(tmp_path / "store", "tiny")


def _group_gone(pgid: int, timeout_s: float = 30.0) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False


# Ctrl-C's default action in the child even when this test runs with SIGINT ignored (a background job inherits that)
EXPORT = (
    "import signal; signal.signal(signal.SIGINT, signal.default_int_handler); from drops_core.cli import main; main()"
)
HANG_S = 300  # far above an export's length on a loaded machine: only a hang gets there


def _interrupt_at(p, out: Path, rng: random.Random, early: bool) -> bool:
    """Send the export's process group SIGINT (as a terminal's Ctrl-C does): ``early`` after a random delay from the
    start (imports, loading), else a random moment after the export began writing (its staging folder appeared:
    the renders, ffmpeg, viser's recording). Returns whether the signal was sent (False: it had finished)."""
    if early:
        time.sleep(rng.uniform(0.0, 3.0))
    else:
        while p.poll() is None and not list(out.glob(".staging-*")):
            time.sleep(0.02)
        time.sleep(rng.uniform(0.0, 2.5))
    if p.poll() is not None:
        return False
    os.killpg(p.pid, signal.SIGINT)
    return True


def _interrupt_exports(fitted, tries: int, seed: int):
    """Start `drops export` ``tries`` times and interrupt it at a random moment; every time the process ends, leaves
    no process in its group and frees the lock; then a last export is complete."""
    pipe, scene, out = fitted
    rng = random.Random(seed)
    store = Path(os.environ["DROPS_ARTIFACTS"])
    cmd = [sys.executable, "-c", EXPORT, "export", str(scene), "--pipeline", str(pipe)]
    for i in range(tries):
        p = subprocess.Popen(
            cmd, env=_env(pipe), start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE
        )
        with_signal = _interrupt_at(p, out, rng, early=i % 3 == 2)
        try:
            _, err = p.communicate(timeout=HANG_S)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.communicate()
            pytest.fail(f"try {i}: `drops export` still running {HANG_S} s after Ctrl-C (it hung)")
        assert _group_gone(p.pid), f"try {i}: a process of the export's group is still alive"
        assert _lock_is_free(store), f"try {i}: the scene lock is still held"
        if b"Traceback" in err:  # only Python's own report of a Ctrl-C while it imported, before drops ran
            assert err.rstrip().endswith(b"KeyboardInterrupt") and b"in main" not in err, err.decode()
        ok = (0, 130, -signal.SIGINT) if with_signal else (0,)  # -SIGINT: interrupted while Python started
        assert p.returncode in ok, (p.returncode, err.decode())
    res = subprocess.run(cmd, env=_env(pipe), capture_output=True, text=True, timeout=HANG_S)
    assert res.returncode == 0, res.stderr  # the next export is complete
    assert (out / "report.html").read_text().rstrip().endswith("</html>")
    assert not list(out.glob(".staging-*")) and not list(out.glob(".*.part"))


@pytest.mark.slow
def test_ctrl_c_during_export_never_hangs_or_keeps_the_lock(fitted):
    _interrupt_exports(fitted, tries=3, seed=0)


@pytest.mark.slow
def test_ctrl_c_during_export_stress(fitted):
    _interrupt_exports(fitted, tries=30, seed=1)


STUCK = textwrap.dedent("""
    import signal, sys, threading, time
    signal.signal(signal.SIGINT, signal.default_int_handler)
    from drops_core.pipeline import watchdog
    from drops_core.pipeline.lock import SceneLock
    watchdog.install(grace_s=1.0)
    lock = SceneLock(sys.argv[1]).acquire()
    held = threading.Lock()
    held.acquire()  # as the lock a stuck library thread waits for, never released
    try:
        print("ready", flush=True)  # inside the try: a Ctrl-C right after it still meets the stuck unwinding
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

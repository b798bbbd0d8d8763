"""The artifact store under concurrency: two processes committing one stage, two `drops run` on one scene, `gc`
during a run, and `gc` keeping what the last run of every profile used (cache hits included).

The default suite runs 200 commits per process (the store before the lock failed 4 and 147 of them, different and
same key; ``bench/store_stress.py`` compares checkouts); ``-m slow`` runs 2,000."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from drops_core.pipeline import ArtifactStore, Runner, load_pipeline

ROOT = Path(__file__).resolve().parents[2]

COMMITTER = textwrap.dedent("""
    import sys, time, traceback
    from pathlib import Path
    from drops_core.pipeline import ArtifactStore
    store, who, n, same = ArtifactStore(sys.argv[1]), sys.argv[2], int(sys.argv[3]), sys.argv[4] == "same"
    barrier = Path(sys.argv[5])
    (barrier / who).touch()  # start together: both processes are imported and ready before the first commit
    while len(list(barrier.iterdir())) < 2:
        time.sleep(0.001)
    failures = 0
    for i in range(n):
        key = "k" if same else f"{who}-{i % 7}"
        try:
            tmp = store.begin("sc", "st", key)
            (tmp / "out.txt").write_text(f"{who} {i}")
            store.commit(tmp, "sc", "st", key, {"profile": who, "i": i})
        except Exception:
            failures += 1
            traceback.print_exc()
    print("FAILURES", failures)
""")


def _env(*extra_paths):
    import torch

    env = dict(os.environ, OMP_NUM_THREADS=str(torch.get_num_threads()))  # keys hold the thread count: match ours
    env["PYTHONPATH"] = os.pathsep.join([str(p) for p in extra_paths] + [str(ROOT), env.get("PYTHONPATH", "")])
    return env


def _two_committers(store_root: Path, n: int, same: bool):
    barrier = store_root.parent / "barrier"
    barrier.mkdir()
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", COMMITTER, str(store_root), who, str(n), "same" if same else "diff", str(barrier)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=_env(),
        )
        for who in ("p1", "p2")
    ]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err
        assert "FAILURES 0" in out, err[-3000:]


def _leftovers(stage_dir: Path):
    return sorted(p.name for p in stage_dir.iterdir() if p.name.startswith((".tmp-", ".old-")) or ".part" in p.name)


@pytest.mark.parametrize("same", [False, True], ids=["different-keys", "same-key"])
def test_two_processes_commit_one_stage(tmp_path, same, n=200):
    _two_committers(tmp_path / "store", n, same)
    store = ArtifactStore(tmp_path / "store")
    sd = store.stage_dir("sc", "st")
    assert _leftovers(sd) == []
    refs = store.refs("sc", "st")
    assert set(refs) == {"p1", "p2"}  # no profile's entry lost
    for key in set(refs.values()):
        assert store.verify("sc", "st", key) == []
    keys = {p.name for p in sd.iterdir() if p.is_dir()}
    assert keys == ({"k"} if same else {f"{w}-{i}" for w in ("p1", "p2") for i in range(7)})
    assert all(store.is_complete("sc", "st", k) for k in keys)


@pytest.mark.slow
@pytest.mark.parametrize("same", [False, True], ids=["different-keys", "same-key"])
def test_two_processes_commit_one_stage_long(tmp_path, same):
    test_two_processes_commit_one_stage(tmp_path, same, n=2000)


# -- whole runs --------------------------------------------------------------------------------------------------
STAGE_A = """
def run(ctx):
    (ctx.out / "a.txt").write_text(str(ctx.params["n"]))
"""
STAGE_B = """
import os, time
from pathlib import Path
def run(ctx):
    gate = os.environ.get("TOY_GATE")
    if gate:  # a long stage: tell the test it started, then wait until the test opens the gate
        Path(gate + ".started").write_text(str(os.getpid()))
        t0 = time.time()
        while not Path(gate).exists() and time.time() - t0 < 120:
            time.sleep(0.05)
    (ctx.scratch / "progress.txt").write_text("half")
    (ctx.out / "b.txt").write_text((ctx.input("a") / "a.txt").read_text() + "b")
"""


@pytest.fixture
def toy(tmp_path, monkeypatch, tiny_scene):
    proj = tmp_path / "toyproj"
    pkg = proj / "lockstages"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text(STAGE_A)
    (pkg / "b.py").write_text(STAGE_B)
    (proj / "pipeline.yaml").write_text(
        textwrap.dedent("""
        profiles:
          cpu: {device: cpu, params: {}}
        stages:
          a: {module: lockstages.a, needs: [], params: {n: 1}, outs: [a.txt]}
          b: {module: lockstages.b, needs: [a], params: {}, outs: [b.txt]}
    """)
    )
    monkeypatch.syspath_prepend(str(proj))
    for m in [k for k in sys.modules if k.startswith("lockstages")]:
        del sys.modules[m]
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "outputs"))
    monkeypatch.setenv("DROPS_ARTIFACTS", str(tmp_path / "store"))
    monkeypatch.delenv("TOY_GATE", raising=False)

    def make(overrides=(), **kw):
        cfg = load_pipeline(proj / "pipeline.yaml", profile="cpu", overrides=list(overrides))
        return Runner(cfg, tiny_scene, store=ArtifactStore(tmp_path / "store"), show_progress=False, **kw)

    make.proj, make.scene, make.tmp = proj, tiny_scene, tmp_path
    return make


def _drops(toy, *args, gate=None):
    env = _env(toy.proj)
    if gate is not None:
        env["TOY_GATE"] = str(gate)
    return subprocess.Popen(
        [sys.executable, "-c", "from drops_core.cli import main; main()", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def _start_gated_run(toy):
    gate = toy.tmp / "gate"
    p = _drops(toy, "run", str(toy.scene), "--pipeline", str(toy.proj / "pipeline.yaml"), gate=gate)
    t0 = time.time()
    while not Path(str(gate) + ".started").exists():
        assert p.poll() is None, p.communicate()
        assert time.time() - t0 < 120, "the gated run did not start"
        time.sleep(0.05)
    return p, gate


def test_second_run_on_a_held_scene_is_refused_or_waits(toy):
    first, gate = _start_gated_run(toy)
    try:
        refused = _drops(toy, "run", str(toy.scene), "--pipeline", str(toy.proj / "pipeline.yaml"))
        out, err = refused.communicate(timeout=120)
        assert refused.returncode == 2, err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in err, err
        assert f"another run holds {toy.tmp / 'store' / 'tiny'} since " in lines[0]
        assert f"(pid {first.pid})" in lines[0] and "--wait" in lines[0]
        waiting = _drops(toy, "run", str(toy.scene), "--pipeline", str(toy.proj / "pipeline.yaml"), "--wait")
        time.sleep(1.0)
        assert waiting.poll() is None  # queued behind the first run
    finally:
        gate.write_text("open")
    out1, err1 = first.communicate(timeout=120)
    assert first.returncode == 0, err1
    out2, err2 = waiting.communicate(timeout=120)
    assert waiting.returncode == 0, err2
    assert "0 stage(s) ran, 2 cached" in out2  # it ran after the first, which had built everything


def test_gc_during_a_run_keeps_what_the_run_uses(toy):
    toy(overrides=["a.n=7"]).run()  # an old artifact gc may remove once the scene is free
    first, gate = _start_gated_run(toy)
    try:
        store = ArtifactStore(toy.tmp / "store")
        report = store.gc()
        assert report.removed == []  # the held scene is skipped whole (its .tmp/.scratch are in use)
        assert len(report.skipped) == 1 and f"(pid {first.pid})" in report.skipped[0]
    finally:
        gate.write_text("open")
    out, err = first.communicate(timeout=120)
    assert first.returncode == 0, err
    assert {s.stage: (s.state, s.reasons) for s in toy(rehash_scene=True).status(verify=True)} == {
        "a": ("cached", []),
        "b": ("cached", []),
    }
    removed = ArtifactStore(toy.tmp / "store").gc().removed
    assert sorted(p.parent.name for p in removed) == ["a", "b"]  # now free: only the a.n=7 artifacts go
    assert {s.state for s in toy().status(verify=True)} == {"cached"}


def test_gc_keeps_what_the_last_run_of_each_profile_used(toy):
    toy().run()
    default_keys = {n: toy().key(n) for n in ("a", "b")}
    toy(overrides=["a.n=5"]).run()
    assert all(v["cached"] for v in toy().run().values())  # back to the defaults: all cache hits
    store = ArtifactStore(toy.tmp / "store")
    planned = store.gc(dry_run=True).removed
    assert sorted(p.parent.name for p in planned) == ["a", "b"]  # the a.n=5 artifacts
    assert all(p.exists() for p in planned)  # a dry run removes nothing
    assert store.gc().removed == planned  # and lists exactly what goes
    assert not any(p.exists() for p in planned)
    for n, k in default_keys.items():
        assert store.is_complete("tiny", n, k)
    assert {s.state for s in toy().status()} == {"cached"}


def test_refs_record_cache_hits(toy):
    toy().run()
    k = toy().key("a")
    toy(overrides=["a.n=5"]).run()
    store = ArtifactStore(toy.tmp / "store")
    assert store.refs("tiny", "a")["cpu"] != k
    toy().run()
    assert store.refs("tiny", "a")["cpu"] == k


def test_gc_cli_dry_run_lists_what_would_go(toy, monkeypatch):
    from click.testing import CliRunner

    from drops_core.cli import cli

    toy(overrides=["a.n=5"]).run()
    toy().run()
    res = CliRunner().invoke(cli, ["gc", "--dry-run"])
    assert res.exit_code == 0, res.output
    lines = res.output.strip().splitlines()
    assert lines[-1] == "2 folder(s) to remove" and all(x.startswith("would remove ") for x in lines[:-1])
    assert all(Path(x[len("would remove ") :]).is_dir() for x in lines[:-1])
    res = CliRunner().invoke(cli, ["gc"])
    assert res.output.strip().splitlines()[-1] == "2 folder(s) removed"


def test_lock_is_released_when_the_holder_dies(toy):
    code = textwrap.dedent(f"""
        import os, signal
        from drops_core.pipeline import ArtifactStore
        ArtifactStore({str(toy.tmp / "store")!r}).lock("tiny").acquire()
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    p = subprocess.Popen([sys.executable, "-c", code], env=_env(), stderr=subprocess.PIPE, text=True)
    _, err = p.communicate(timeout=120)
    assert p.returncode == -9, err
    assert json.loads((toy.tmp / "store" / "tiny" / ".lock").read_text())["pid"] == p.pid  # its record stays...
    assert _ran_all(toy().run())  # ...but the kernel released the lock with the process


def _ran_all(summary):
    return all(not v["cached"] for v in summary.values())

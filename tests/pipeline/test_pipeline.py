"""The DAG runner and artifact store: caching, invalidation, interruption, verification, CLI errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest
from click.testing import CliRunner

from drops_core.errors import DropsError, MissingArtifactError
from drops_core.pipeline import ArtifactStore, Runner, load_pipeline

STAGE_A = """
import json
from toystages.helper import double
def run(ctx):
    n = double(ctx.params["n"]) // 2
    (ctx.out / "a.json").write_text(json.dumps({"n": n, "views": len(ctx.scene.views)}))
    ctx.record(provider="toy")
"""
STAGE_B = """
import json, os, signal
def run(ctx):
    a = json.loads((ctx.input("a") / "a.json").read_text())
    if ctx.params.get("die") == "raise":
        (ctx.out / "partial.txt").write_text("half-written")
        raise RuntimeError("boom")
    if ctx.params.get("die") == "kill":
        (ctx.out / "partial.txt").write_text("half-written")
        os.kill(os.getpid(), signal.SIGKILL)
    (ctx.out / "b.json").write_text(json.dumps({"sum": a["n"] + ctx.params["m"]}))
"""
STAGE_C = """
def run(ctx):
    (ctx.out / "c.txt").write_text((ctx.input("b") / "b.json").read_text())
"""


@pytest.fixture
def toy(tmp_path, monkeypatch, tiny_scene):
    pkg = tmp_path / "toyproj" / "toystages"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    for name, src in {"a": STAGE_A, "b": STAGE_B, "c": STAGE_C, "helper": "def double(x):\n    return 2 * x\n"}.items():
        (pkg / f"{name}.py").write_text(textwrap.dedent(src))
    (tmp_path / "toyproj" / "pipeline.yaml").write_text(
        textwrap.dedent("""
        version: 1
        profiles:
          cpu: {device: cpu, params: {}}
          big: {device: cpu, params: {a: {n: 100}}}
        stages:
          a: {module: toystages.a, needs: [], params: {n: 1}, outs: [a.json]}
          b: {module: toystages.b, needs: [a], params: {m: 2, die: null}, outs: [b.json], publish: [b.json]}
          c: {module: toystages.c, needs: [b], params: {}, outs: [c.txt]}
    """)
    )
    monkeypatch.syspath_prepend(str(tmp_path / "toyproj"))
    for m in [k for k in sys.modules if k.startswith("toystages")]:
        del sys.modules[m]
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "outputs"))
    store = ArtifactStore(tmp_path / "store")

    def make(profile="cpu", overrides=()):
        cfg = load_pipeline(tmp_path / "toyproj" / "pipeline.yaml", profile=profile, overrides=list(overrides))
        return Runner(cfg, tiny_scene, store=store, show_progress=False)

    make.root = tmp_path
    make.pkg = pkg
    make.store = store
    make.scene = tiny_scene
    return make


def _ran(summary):
    return sorted(k for k, v in summary.items() if not v["cached"])


def test_first_run_runs_all_then_noop(toy):
    assert _ran(toy().run()) == ["a", "b", "c"]
    assert _ran(toy().run()) == []
    st = {s.stage: s.state for s in toy().status()}
    assert st == {"a": "cached", "b": "cached", "c": "cached"}
    r = toy()
    assert json.loads((r.artifact("b") / "b.json").read_text()) == {"sum": 3}
    assert (toy.root / "outputs" / "tiny" / "b.json").is_file()  # published


def test_param_change_reruns_stage_and_downstream_only(toy):
    toy().run()
    r = toy(overrides=["b.m=5"])
    st = {s.stage: s for s in r.status()}
    assert st["a"].state == "cached"
    assert st["b"].state == "stale" and any("param m: 2 -> 5" in w for w in st["b"].reasons)
    assert st["c"].state == "stale" and any("input 'b' changed" in w for w in st["c"].reasons)
    assert _ran(r.run()) == ["b", "c"]
    assert json.loads((r.artifact("b") / "b.json").read_text()) == {"sum": 6}
    # the old params' artifacts are still cached: switching back is a no-op
    assert _ran(toy().run()) == []


def test_profile_overrides_params(toy):
    toy().run()
    r = toy(profile="big")
    assert r.config.stages["a"].params["n"] == 100
    assert _ran(r.run()) == ["a", "b", "c"]


def test_code_change_invalidates_stage_and_downstream(toy):
    toy().run()
    src = (toy.pkg / "b.py").read_text()
    (toy.pkg / "b.py").write_text(src + "\nVERSION = 2\n")
    st = {s.stage: s for s in toy().status()}
    assert st["a"].state == "cached"
    assert st["b"].state == "stale" and any("code changed" in w and "b.py" in w for w in st["b"].reasons)
    assert _ran(toy().run()) == ["b", "c"]


def test_change_in_an_imported_module_invalidates_the_stage(toy):
    toy().run()
    (toy.pkg / "helper.py").write_text("def double(x):\n    return x + x\n")
    st = {s.stage: s for s in toy().status()}
    assert st["a"].state == "stale" and any("helper.py" in w for w in st["a"].reasons)
    assert st["b"].state == "stale"  # downstream of a
    assert _ran(toy().run()) == ["a", "b", "c"]


def test_scene_change_invalidates_everything(toy):
    toy().run()
    img = toy.scene / "video" / "0000_00.png"
    data = bytearray(img.read_bytes())
    from drops_core.io import read_image, write_png

    arr = read_image(img)
    arr[0, 0] = 255 - arr[0, 0]
    write_png(img, arr)
    st = {s.stage: s for s in toy().status()}
    assert st["a"].state == "stale" and "scene files changed" in st["a"].reasons
    assert _ran(toy().run()) == ["a", "b", "c"]
    assert data  # original bytes were read


def test_failed_stage_leaves_nothing_complete_and_rerun_succeeds(toy):
    with pytest.raises(RuntimeError, match="boom"):
        toy(overrides=["b.die=raise"]).run()
    r = toy(overrides=["b.die=raise"])
    st = {s.stage: s.state for s in r.status()}
    assert st["a"] == "cached" and st["b"] != "cached" and st["c"] != "cached"
    assert not list((toy.store.root / "tiny" / "b").glob(".tmp-*"))  # cleaned up on exception
    assert _ran(toy().run()) == ["b", "c"]


def test_kill_9_mid_stage_leaves_nothing_complete(toy):
    code = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(toy.root / "toyproj")!r})
        from drops_core.pipeline import ArtifactStore, Runner, load_pipeline
        cfg = load_pipeline({str(toy.root / "toyproj" / "pipeline.yaml")!r}, overrides=["b.die=kill"])
        Runner(cfg, {str(toy.scene)!r}, store=ArtifactStore({str(toy.store.root)!r}), show_progress=False).run()
    """)
    import torch

    same_threads = dict(os.environ, OMP_NUM_THREADS=str(torch.get_num_threads()))  # the thread count is in the keys
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=same_threads)
    assert p.returncode == -9, p.stderr
    leftovers = list((toy.store.root / "tiny" / "b").glob(".tmp-*"))
    assert leftovers and (leftovers[0] / "partial.txt").is_file()  # the half-written folder is there...
    r = toy(overrides=["b.die=kill"])
    assert {s.stage: s.state for s in r.status()}["b"] != "cached"  # ...but nothing looks complete
    assert _ran(toy().run()) == ["b", "c"]
    removed = toy.store.gc().removed
    assert any(p.name.startswith(".tmp-") for p in removed)


def test_verify_detects_altered_artifact_and_next_run_rebuilds(toy):
    toy().run()
    r = toy()
    (r.artifact("b") / "b.json").write_text('{"sum": 99}')  # same size? make sure content differs
    st = {s.stage: s for s in r.status(verify=True)}
    assert st["b"].state == "stale" and "altered" in st["b"].reasons[0]
    assert _ran(toy().run()) == ["b"]
    assert json.loads((toy().artifact("b") / "b.json").read_text()) == {"sum": 3}


def test_only_one_stage_requires_upstream(toy):
    with pytest.raises(MissingArtifactError, match="--with-deps"):
        toy().run(only="b")
    toy().run(until="a")
    assert _ran(toy().run(only="b")) == ["b"]


def test_force_reruns_cached_stage(toy):
    toy().run()
    assert _ran(toy().run(force=("a",))) == ["a"]


def test_bad_overrides_are_clear(toy):
    with pytest.raises(DropsError, match="no param 'zz'"):
        toy(overrides=["b.zz=1"])
    with pytest.raises(DropsError, match="unknown stage 'nope'"):
        toy(overrides=["nope.x=1"])
    with pytest.raises(DropsError, match="unknown profile"):
        toy(profile="nope")


def test_manifest_lists_files_with_digests(toy):
    toy().run()
    m = json.loads((toy().artifact("a") / "manifest.json").read_text())
    assert set(m["files"]) == {"a.json"} and len(m["files"]["a.json"]["sha256"]) == 64
    assert m["info"] == {"provider": "toy"} and m["params"] == {"n": 1}


def test_cli_status_json_and_run(toy, monkeypatch):
    from drops_core.cli import cli

    monkeypatch.setenv("DROPS_ARTIFACTS", str(toy.store.root))
    pipe = str(toy.root / "toyproj" / "pipeline.yaml")
    runner = CliRunner()
    res = runner.invoke(cli, ["run", str(toy.scene), "--pipeline", pipe, "--set", "b.m=3"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(cli, ["status", str(toy.scene), "--pipeline", pipe, "--json", "--set", "b.m=3"])
    doc = json.loads(res.output)
    assert [s["state"] for s in doc["stages"]] == ["cached"] * 3
    res = runner.invoke(cli, ["status", str(toy.scene), "--pipeline", pipe])
    assert "stale" in res.output and "param m: 3 -> 2" in res.output
    res = runner.invoke(cli, ["status", "no_such_scene", "--pipeline", pipe])
    assert res.exit_code == 2 and "no scene 'no_such_scene'" in res.output


def test_a_stage_thread_setting_does_not_leak_into_the_next_stage(toy):
    """canonical_refine sets torch to 1 thread for itself; dmp_fit, run next in the same process, does not inherit
    it."""
    import torch

    (toy.pkg / "a.py").write_text(
        textwrap.dedent(STAGE_A).replace(
            "def run(ctx):\n", "def run(ctx):\n    import torch\n    torch.set_num_threads(1)\n"
        )
    )
    (toy.pkg / "b.py").write_text(
        textwrap.dedent(STAGE_B).replace(
            "def run(ctx):\n", "def run(ctx):\n    import torch\n    ctx.record(threads=torch.get_num_threads())\n"
        )
    )
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        r = toy()
        r.run()
        info = r.store.read_manifest(r.artifact("b"))["info"]
        assert info["threads"] == 2 and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_cpu_stages_run_with_deterministic_torch_and_restore_it(toy):
    """On the CPU a stage runs with torch's deterministic algorithms (an indexed gather's backward then accumulates
    in a fixed order, so re-running a stage on the same inputs gives the same artifact); the process's own setting
    is back afterwards."""
    import torch

    (toy.pkg / "b.py").write_text(
        textwrap.dedent(STAGE_B).replace(
            "def run(ctx):\n",
            "def run(ctx):\n    import torch\n"
            "    ctx.record(deterministic=torch.are_deterministic_algorithms_enabled())\n",
        )
    )
    assert not torch.are_deterministic_algorithms_enabled()
    r = toy()
    r.run()
    assert r.store.read_manifest(r.artifact("b"))["info"]["deterministic"] is True
    assert not torch.are_deterministic_algorithms_enabled()


def test_a_cpu_stage_re_run_on_the_same_inputs_gives_the_same_gradients(toy):
    """A stage whose result depends on an indexed gather's backward (repeated indices, 2 threads), re-run through
    the runner, records the same gradient every time (without deterministic algorithms it accumulates in thread
    order and differs from run to run)."""

    (toy.pkg / "b.py").write_text(
        textwrap.dedent(STAGE_B).replace(
            "def run(ctx):\n",
            "def run(ctx):\n    import torch\n"
            "    torch.set_num_threads(2)\n"
            "    g = torch.Generator().manual_seed(0)\n"
            "    idx = torch.randint(0, 5000, (200_000,), generator=g)\n"
            "    w = torch.randn(200_000, 3, generator=g)\n"
            "    x = torch.zeros(5000, 3, requires_grad=True)\n"
            "    (x[idx] * w).sum().backward()\n"
            "    ctx.record(grad=x.grad.double().mul(torch.arange(15000.0).view(5000, 3) + 1).sum().item())\n",
        )
    )
    grads = []
    for _ in range(4):
        r = toy()
        r.run(force=["b"])
        grads.append(r.store.read_manifest(r.artifact("b"))["info"]["grad"])
    assert len(set(grads)) == 1

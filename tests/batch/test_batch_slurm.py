"""`drops batch --executor slurm` against a real single-node Slurm (tools/slurm-local.sh starts one; these tests
are skipped, saying why, where it cannot start: not root, no Slurm packages). Run: ``pytest -m slurm``.

* a 2-scene x 2-variant suite of tiny demo scenes up to ``tracks``: every job COMPLETED in ``sacct``, the jobs
  share the node (1/2 of its CPUs and memory each), the shared stages (masks, depth) ran once per scene in the
  job the variants waited for, the results table; a re-run submits nothing;
* a broken scene: a failure row naming ``cameras.parquet``, with the log that holds the traceback;
* a ``scancel``ed job: a CANCELLED row; a job past its time limit: requeued from its checkpoint, and finished.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import textwrap
import threading
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from drops_core.io import read_table

pytestmark = pytest.mark.slurm
SCRIPT = Path(__file__).resolve().parents[2] / "tools" / "slurm-local.sh"


def _sinfo_ok(env) -> bool:
    try:
        return subprocess.run(["sinfo", "-h"], env=env, capture_output=True, timeout=20).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return False


@pytest.fixture(scope="module")
def slurm():
    """SLURM_CONF of a running local cluster (started here, and stopped at the end, unless it was up)."""
    if os.geteuid() != 0:
        pytest.skip("a local Slurm needs root (tools/slurm-local.sh starts slurmd, which runs jobs as users)")
    conf = subprocess.run([str(SCRIPT), "env"], capture_output=True, text=True).stdout.split("=", 1)[-1].strip()
    env = {**os.environ, "SLURM_CONF": conf}
    was_up = _sinfo_ok(env)
    if not was_up:
        p = subprocess.run([str(SCRIPT), "start"], capture_output=True, text=True, timeout=600)
        if p.returncode != 0:
            why = (p.stderr.strip().splitlines() or ["no output"])[-1]
            pytest.skip(f"tools/slurm-local.sh could not start a local Slurm: {why}")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SLURM_CONF", conf)
        yield conf
    if not was_up:
        subprocess.run([str(SCRIPT), "stop"], capture_output=True, timeout=120)


def sacct(*ids: str, fields="JobID,State") -> dict[str, list[str]]:
    out = subprocess.run(
        ["sacct", "-X", "-P", "-n", "-o", fields, "-j", ",".join(ids)], capture_output=True, text=True, check=True
    ).stdout
    return {ln.split("|")[0]: ln.split("|")[1:] for ln in out.splitlines() if ln.strip()}


def jobs_since(t0: str) -> set[str]:
    out = subprocess.run(
        ["sacct", "-X", "-P", "-n", "-o", "JobID", "-S", t0], capture_output=True, text=True, check=True
    ).stdout
    return {ln.strip() for ln in out.splitlines() if ln.strip()}


@pytest.fixture(scope="module")
def work(slurm, tmp_path_factory):
    from drops_core.scene.demo import generate_demo

    root = tmp_path_factory.mktemp("slurm")
    scenes = [generate_demo(root / "scenes" / f"tiny{i}", res=48, frames=4, seed=i) for i in (1, 2)]
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DROPS_ARTIFACTS", str(root / "store"))
        mp.setenv("DROPS_OUTPUTS", str(root / "outputs"))
        mp.chdir(root)
        yield root, [Path(s) for s in scenes]


def _batch(args) -> tuple[int, str]:
    from drops_core.cli import cli

    res = CliRunner().invoke(cli, ["batch", *args, "--executor", "slurm", "--max-wait", "10"])
    return res.exit_code, res.output


def test_suite_2x2_shared_stages_once_then_rerun_submits_nothing(work):
    root, scenes = work
    suite = root / "suite.yaml"
    suite.write_text(
        json.dumps(
            {
                "name": "tiny2x2",
                "profile": "cpu",
                "until": "tracks",
                "scenes": [str(s) for s in scenes],
                "variants": {"q64": ["tracks.num_queries=64"], "q128": ["tracks.num_queries=128"]},
            }
        )
    )
    out = root / "res"
    code, text = _batch([str(suite), "--parallel", "2", "--out", str(out)])
    assert code == 0, text
    rows = read_table(out / "results.parquet").to_pylist()
    assert [(r["state"], r["job_state"], r["stages_ran"]) for r in rows] == [("ok", "COMPLETED", 1)] * 4
    shared = sorted({r["shared_job"] for r in rows})
    variant_jobs = [r["job_id"] for r in rows]
    assert len(shared) == 2 and all(shared)  # one shared-stages job per scene
    acct = sacct(*shared, *variant_jobs, fields="JobID,State,AllocCPUS,ReqMem")
    assert {j: a[0] for j, a in acct.items()} == {j: "COMPLETED" for j in shared + variant_jobs}
    nodes = subprocess.run(["sinfo", "-h", "-o", "%c|%m"], capture_output=True, text=True).stdout.split()[0]
    cpus, mem = (int(x) for x in nodes.split("|"))
    assert all(a[1] == str(max(1, cpus // 2)) and a[2] == f"{mem // 2}M" for a in acct.values())
    for scene in scenes:  # masks and depth ran once, in the scene's shared job, before its variant jobs
        scene_rows = [r for r in rows if r["scene"] == str(scene)]
        logs = {p: p.read_text() for p in (out / "jobs").glob("*_log.err")}
        base_log = out / "jobs" / f"{scene_rows[0]['shared_job']}_0_log.err"
        for stage in ("masks", "depth"):
            ran = [p for p, t in logs.items() if f"[{stage}] start" in t and str(scene) in t]
            assert ran == [base_log], (stage, ran)
            assert len(list((root / "store" / scene.name / stage).glob("[0-9a-f]*"))) == 1
        for r in scene_rows:
            assert "[tracks] start" in Path(r["log"]).read_text()
    md = (out / "results.md").read_text()
    assert "4 job(s): 4 ok, 0 failed" in md and "| COMPLETED |" in md

    t0 = time.strftime("%Y-%m-%dT%H:%M:%S")
    code, text = _batch([str(suite), "--parallel", "2", "--out", str(out)])
    assert code == 0, text
    rows = read_table(out / "results.parquet").to_pylist()
    assert [r["state"] for r in rows] == ["cached"] * 4 and not any(r["job_id"] for r in rows)
    assert jobs_since(t0) == set()  # nothing submitted


def test_broken_scene_is_a_failure_row_with_its_traceback_log(work):
    root, scenes = work
    broken = root / "scenes" / "broken"
    shutil.copytree(scenes[0], broken, dirs_exist_ok=True)
    (broken / "cameras.parquet").write_bytes(b"PAR1 this is not a parquet file")
    suite = root / "broken.yaml"
    suite.write_text(
        json.dumps(
            {
                "name": "broken",
                "until": "tracks",
                "scenes": [str(broken)],
                "variants": {"q64": ["tracks.num_queries=64"], "q128": ["tracks.num_queries=128"]},
            }
        )
    )
    code, text = _batch([str(suite), "--parallel", "2", "--out", str(root / "res-broken")])
    assert code == 1, text
    rows = read_table(root / "res-broken" / "results.parquet").to_pylist()
    assert all(r["state"] == "failed" and "cameras.parquet" in r["error"] and r["shared_job"] is None for r in rows)
    assert {r["job_state"] for r in rows} == {"COMPLETED"}  # the job ran and reported the scene's error
    log = Path(rows[0]["log"]).read_text()
    assert "Traceback" in log and "cameras.parquet" in log


SLOW = '''
import json, os, time
def run(ctx):
    """Sleeps ``steps`` x ``step_s`` seconds, checkpointing its step in the scratch folder like dmp_fit."""
    ck = ctx.scratch / "step.json"
    start = json.loads(ck.read_text())["step"] if ck.is_file() else 0
    ctx.log.info("slow: resuming at step %d", start)
    for i in range(start, int(ctx.params["steps"])):
        time.sleep(float(ctx.params["step_s"]))
        (ctx.scratch / "step.part").write_text(json.dumps({"step": i + 1}))
        os.replace(ctx.scratch / "step.part", ck)
    (ctx.out / "metrics.json").write_text(json.dumps({"psnr": float(start)}))
'''


def test_cancelled_job_and_timed_out_job_requeued_from_its_checkpoint(work):
    from drops_core.batch import BatchOptions, load_batch_suite, run_batch

    root, scenes = work
    proj = root / "slowproj"
    (proj / "slurmtoy").mkdir(parents=True, exist_ok=True)
    (proj / "slurmtoy" / "__init__.py").write_text("")
    (proj / "slurmtoy" / "slow.py").write_text(textwrap.dedent(SLOW))
    (proj / "pipeline.yaml").write_text(
        textwrap.dedent("""
        version: 1
        profiles: {cpu: {device: cpu, params: {}}}
        stages:
          slow: {module: slurmtoy.slow, needs: [], params: {steps: 40, step_s: 1.0}, outs: [metrics.json]}
    """)
    )
    (proj / "suite.yaml").write_text(
        json.dumps(
            {
                "name": "slow",
                "pipeline": "pipeline.yaml",
                "scenes": [str(scenes[0])],
                "variants": {"to_cancel": ["slow.steps=900"], "requeued": []},
            }
        )
    )
    suite = load_batch_suite(proj / "suite.yaml")
    out = root / "res-slow"
    opts = BatchOptions(executor="slurm", parallel=2, timeout_min=1, max_requeue=3, max_wait_min=12)
    box = {}
    th = threading.Thread(target=lambda: box.setdefault("rows", run_batch(suite, opts, out)))
    th.start()
    cancel_id = None
    for _ in range(120):  # cancel the long job once Slurm runs it
        if (out / "results.parquet").is_file():
            first = read_table(out / "results.parquet").to_pylist()[0]
            if first["job_id"] and sacct(first["job_id"]).get(first["job_id"], [""])[0] == "RUNNING":
                cancel_id = first["job_id"]
                subprocess.run(["scancel", cancel_id], check=True)
                break
        time.sleep(2)
    th.join(timeout=900)
    assert cancel_id and not th.is_alive()
    cancelled, requeued = box["rows"]
    assert cancelled["state"] == "failed" and cancelled["job_state"] == "CANCELLED"
    assert "CANCELLED" in cancelled["error"] and cancelled["job_id"] == cancel_id
    assert sacct(cancel_id)[cancel_id][0].startswith("CANCELLED")  # "CANCELLED by 0"
    assert requeued["state"] == "ok" and requeued["job_state"] == "COMPLETED" and requeued["requeues"] >= 1
    assert requeued["psnr"] > 0  # the last run resumed from the checkpointed step
    log = Path(requeued["log"]).read_text()
    assert "requeued (1 of at most 3)" in log and re.search(r"slow: resuming at step [1-9]", log)
    assert sacct(requeued["job_id"])[requeued["job_id"]][0] == "COMPLETED"

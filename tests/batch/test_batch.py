"""`drops batch`: two tiny scenes through submitit's local executor with a toy one-stage pipeline, one scene
deliberately broken (corrupt cameras.parquet): one result row, one clear failure; a re-submission skips what is
cached."""

from __future__ import annotations

import json
import shutil
import textwrap

import pytest
from click.testing import CliRunner

from drops_core.batch import BatchOptions, load_batch_suite, run_batch
from drops_core.io import read_table
from tests.conftest import make_tiny_scene

STAGE = """
import json
def run(ctx):
    sc = ctx.scene
    (ctx.out / "metrics.json").write_text(json.dumps({"psnr": 20.0 + len(sc.views), "epe": 0.5}))
    ctx.record(provider="toy")
"""


@pytest.fixture
def suite(tmp_path, monkeypatch):
    proj = tmp_path / "proj"
    (proj / "batchtoy").mkdir(parents=True)
    (proj / "batchtoy" / "__init__.py").write_text("")
    (proj / "batchtoy" / "score.py").write_text(textwrap.dedent(STAGE))
    (proj / "pipeline.yaml").write_text(
        textwrap.dedent("""
        version: 1
        profiles: {cpu: {device: cpu, params: {}}}
        stages:
          score: {module: batchtoy.score, needs: [], params: {k: 1}, outs: [metrics.json]}
    """)
    )
    monkeypatch.syspath_prepend(str(proj))
    monkeypatch.setenv("DROPS_ARTIFACTS", str(tmp_path / "store"))
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "outputs"))
    good = make_tiny_scene(tmp_path / "scenes" / "good", name="good")
    broken = tmp_path / "scenes" / "broken"
    shutil.copytree(good, broken)
    (broken / "cameras.parquet").write_bytes(b"PAR1 this is not a parquet file")
    (proj / "suite.yaml").write_text(
        json.dumps(
            {
                "name": "toybatch",
                "pipeline": "pipeline.yaml",
                "scenes": [str(good), str(broken)],
                "variants": {"default": []},
            }
        )
    )
    return proj / "suite.yaml"


def test_batch_local_executor_one_row_one_failure(suite, tmp_path):
    from drops_core.cli import cli

    out = tmp_path / "results"
    res = CliRunner().invoke(cli, ["batch", str(suite), "--executor", "local", "--out", str(out), "--parallel", "2"])
    assert res.exit_code == 1, res.output  # a failed job → exit 1, after all jobs ran
    rows = read_table(out / "results.parquet").to_pylist()
    assert [r["state"] for r in rows] == ["ok", "failed"]
    ok, bad = rows
    assert ok["scene"].endswith("good") and ok["error"] is None and ok["psnr"] == 20.0 + 8 and ok["epe"] == 0.5
    assert ok["job_id"] and ok["stages_ran"] == 1  # ran as a submitit job
    assert bad["scene"].endswith("broken") and "broken" in bad["error"]
    assert "cameras.parquet: cannot be read" in bad["error"]  # the validation error itself
    md = (out / "results.md").read_text()
    assert "## Failures" in md and "cameras.parquet: cannot be read" in md and "1 ok, 1 failed" in md
    assert "cameras.parquet" in (out / "failures.log").read_text()

    # resumable: the good scene is cached and not resubmitted; the broken one is tried (and reported) again
    # (the same command: a job's thread count follows --parallel, and the thread count is part of every cache key)
    res = CliRunner().invoke(cli, ["batch", str(suite), "--executor", "local", "--out", str(out), "--parallel", "2"])
    rows = read_table(out / "results.parquet").to_pylist()
    assert [r["state"] for r in rows] == ["cached", "failed"]
    assert rows[0]["job_id"] is None and rows[0]["psnr"] == 28.0 and rows[1]["job_id"]


def test_batch_inline_and_until_default(suite, tmp_path):
    s = load_batch_suite(suite)
    assert s.until == "score"  # no evaluate stage: the pipeline's last stage
    rows = run_batch(s, BatchOptions(executor="inline"), tmp_path / "r")
    assert [r["state"] for r in rows] == ["ok", "failed"]
    rows = run_batch(s, BatchOptions(executor="inline"), tmp_path / "r")
    assert [r["state"] for r in rows] == ["cached", "failed"]


SLOW = """
import json, os, time
def run(ctx):
    ck = ctx.scratch / "step.json"
    start = json.loads(ck.read_text())["step"] if ck.is_file() else 0
    for i in range(start, int(ctx.params["steps"])):
        time.sleep(1.0)
        (ctx.scratch / "step.part").write_text(json.dumps({"step": i + 1}))
        os.replace(ctx.scratch / "step.part", ck)
    (ctx.out / "metrics.json").write_text(json.dumps({"psnr": float(start)}))
"""


def _use_slow_stage(suite, steps: int) -> None:
    """Point the suite's toy project at the one-stage pipeline of the checkpointing SLOW stage."""
    proj = suite.parent
    (proj / "batchtoy" / "slow.py").write_text(textwrap.dedent(SLOW))
    (proj / "pipeline.yaml").write_text(
        textwrap.dedent(f"""
        version: 1
        profiles: {{cpu: {{device: cpu, params: {{}}}}}}
        stages:
          slow: {{module: batchtoy.slow, needs: [], params: {{steps: {steps}}}, outs: [metrics.json]}}
    """)
    )


@pytest.mark.slow
def test_local_job_past_its_time_limit_is_requeued_and_resumes(suite, tmp_path):
    """A 24 s stage with checkpoints under a 30 s limit (signal 7 s before it): requeued, resumed, finished."""
    _use_slow_stage(suite, steps=24)
    s = load_batch_suite(suite)
    s.scenes = s.scenes[:1]
    rows = run_batch(s, BatchOptions(executor="local", timeout_min=0.5, max_requeue=3), tmp_path / "r")
    (row,) = rows
    assert row["state"] == "ok" and row["job_state"] == "COMPLETED" and row["requeues"] >= 1
    assert row["psnr"] > 0  # the last run resumed from a checkpointed step
    assert "requeued (1 of at most 3)" in open(row["log"]).read()


@pytest.mark.slow
def test_max_wait_cancels_and_says_so(suite, tmp_path):
    """--max-wait: the job still running is cancelled, its row is unfinished, the command says so (exit 1)."""
    from drops_core.cli import cli

    _use_slow_stage(suite, steps=600)
    out = tmp_path / "r"
    res = CliRunner().invoke(cli, ["batch", str(suite), "--executor", "local", "--max-wait", "0.1", "--out", str(out)])
    assert res.exit_code == 1
    assert "--max-wait 0.1 min ran out with 2 job(s) unfinished" in res.output and "cancelled" in res.output
    rows = read_table(out / "results.parquet").to_pylist()
    assert [r["state"] for r in rows] == ["unfinished", "unfinished"]
    assert rows[0]["job_state"] == "RUNNING" and rows[1]["job_state"] == "NOT_SUBMITTED"  # --parallel 1

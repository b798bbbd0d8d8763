"""`drops batch` parts without a scheduler: Slurm state parsing and the wait loop against scripted sacct/squeue
answers (results rewritten after each finished job, vanished / cancelled / never-runnable jobs reported, the
shared-stages dependency, --max-wait), shared-stage planning, options → submitit / sbatch parameters, threads."""

from __future__ import annotations

import json
import subprocess
import textwrap

import pytest

from drops_core.batch import BatchJob, BatchOptions, job_specs, load_batch_suite, run_job
from drops_core.batch.executors import (
    check_options,
    local_parameters,
    node_resources,
    parse_slurm_args,
    signal_delay_s,
    slurm_parameters,
)
from drops_core.batch.monitor import Monitor
from drops_core.batch.plan import SHARED, Task, plan_tasks, shared_targets
from drops_core.batch.results import write_batch_results
from drops_core.batch.states import SlurmStates, parse_sacct, parse_scontrol, parse_squeue
from drops_core.batch.threads import apply_threads, job_threads, local_threads, setup_lines
from drops_core.errors import InputError
from drops_core.io import read_table
from tests.conftest import make_tiny_scene


@pytest.fixture(autouse=True)
def _keep_env_and_cwd(monkeypatch):
    """run_job updates os.environ and the working folder, as it does in a job's process: undo that here."""
    import os

    saved, cwd = dict(os.environ), os.getcwd()
    yield
    os.environ.clear()
    os.environ.update(saved)
    os.chdir(cwd)


# -- Slurm states --------------------------------------------------------------------------------------------------
def test_parse_sacct_states_and_array_ranges():
    text = "12_0|COMPLETED\n12_1|CANCELLED by 0\n12_[2-3%2]|PENDING\n12_0.batch|COMPLETED\n13|OUT_OF_MEMORY\n"
    st = parse_sacct(text)
    assert {k: v.state for k, v in st.items()} == {
        "12_0": "COMPLETED",
        "12_1": "CANCELLED",
        "12_2": "PENDING",
        "12_3": "PENDING",
        "13": "OUT_OF_MEMORY",
    }
    assert st["12_1"].terminal and st["13"].terminal and not st["12_2"].terminal


def test_parse_squeue_and_scontrol_reasons():
    q = parse_squeue("14|PENDING|DependencyNeverSatisfied\n15|RUNNING|None\n")
    assert q["14"].reason == "DependencyNeverSatisfied" and q["15"].reason is None and q["15"].state == "RUNNING"
    s = parse_scontrol("JobId=16 JobName=drops JobState=TIMEOUT Reason=TimeLimit Dependency=(null)")
    assert (s.state, s.reason) == ("TIMEOUT", "TimeLimit")
    assert parse_scontrol("slurm_load_jobs error: Invalid job id specified") is None


class FakeSlurm:
    """Scripted answers of sacct / squeue / scontrol (``states``: id → "STATE" or "STATE|squeue reason");
    records every command (scancel included). ``sacct=False``: a cluster without accounting."""

    def __init__(self, sacct=True):
        self.states, self.calls, self.sacct = {}, [], sacct

    def __call__(self, cmd):
        self.calls.append(cmd)
        split = {j: (s.split("|") + ["None"])[:2] for j, s in self.states.items()}
        out, rc = "", 0
        if cmd[0] == "sacct":
            rc = 0 if self.sacct else 1
            out = "".join(f"{j}|{st}\n" for j, (st, _) in split.items()) if self.sacct else ""
        elif cmd[0] == "squeue":
            out = "".join(f"{j}|{st}|{why}\n" for j, (st, why) in split.items())
        elif cmd[0] == "scontrol":
            out = f"JobId={cmd[-1]} JobState={split[cmd[-1]][0]}" if cmd[-1] in split else ""
            rc = 0 if out else 1
        return subprocess.CompletedProcess(cmd, rc, stdout=out, stderr="" if rc == 0 else f"{cmd[0]}: error")


def test_states_fall_back_to_squeue_and_scontrol_without_accounting():
    fake = FakeSlurm(sacct=False)
    fake.states = {"20_0": "RUNNING", "20_1": "PENDING|DependencyNeverSatisfied"}
    slurm = SlurmStates(fake)
    st = slurm.query(["20_0", "20_1", "21"])
    assert slurm.sacct_error == "sacct: error"
    assert st["20_0"].state == "RUNNING" and st["20_1"].reason == "DependencyNeverSatisfied"
    assert "21" not in st  # unknown everywhere: the monitor reports it vanished
    assert any(c[0] == "scontrol" and c[-1] == "21" for c in fake.calls)


# -- the wait loop -------------------------------------------------------------------------------------------------
class FakeJob:
    def __init__(self, folder, job_id):
        self.job_id = job_id
        self.paths = type(
            "P", (), {"result_pickle": folder / f"{job_id}_result.pkl", "stderr": folder / f"{job_id}_log.err"}
        )()

    def finish(self, outcome, value, log=""):
        from submitit.core.utils import cloudpickle_dump

        cloudpickle_dump((outcome, value), self.paths.result_pickle)
        self.paths.stderr.write_text(log)


class FakeExecutor:
    def __init__(self, folder):
        self.folder, self.next, self.params, self.submissions = folder, 30, {}, []

    def update_parameters(self, **kw):
        self.params.update(kw)

    def map_array(self, fn, specs):
        assert isinstance(fn, BatchJob)
        base, self.next = self.next, self.next + 1
        ids = [str(base)] if len(specs) == 1 else [f"{base}_{i}" for i in range(len(specs))]
        jobs = [FakeJob(self.folder, j) for j in ids]
        self.submissions.append((self.params.get("dependency"), [s["variant"] for s in specs], jobs))
        return jobs


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def _spec(scene, variant):
    return {"suite": "s", "scene": scene, "variant": variant, "overrides": [], "profile": "cpu", "requeues": 0}


def _monitor(tmp_path, tasks, rows, fake, clock, **opts):
    ex = FakeExecutor(tmp_path)
    writes = []

    def on_change():
        write_batch_results(rows, tmp_path / "out", "s")
        writes.append([r.get("state") for r in rows])

    mon = Monitor(
        tasks,
        rows,
        BatchOptions(executor="slurm", poll_s=1.0, **opts),
        ex,
        on_change,
        states=SlurmStates(fake),
        clock=clock,
        sleep=lambda s: None,
        vanish_s=30.0,
    )
    return mon, ex, writes


def _scene_tasks(scene="sc"):
    base = Task({**_spec(scene, SHARED), "targets": ["base"]}, row=None)
    tasks = [base] + [Task(_spec(scene, v), row=i, after=base) for i, v in enumerate(("a", "b"))]
    base.dependents = tasks[1:]
    return tasks


def _row(spec, **kw):
    return {
        "suite": "s",
        "scene": spec["scene"],
        "variant": spec["variant"],
        "state": "ok",
        "stages_ran": 1,
        "error": None,
        "requeues": 0,
        **kw,
    }


def test_monitor_writes_rows_as_jobs_finish_and_reports_a_vanished_job(tmp_path):
    tasks, fake, clock = _scene_tasks(), FakeSlurm(), Clock()
    rows = [{**_row(t.spec), "state": "queued"} for t in tasks[1:]]
    mon, ex, writes = _monitor(tmp_path, tasks, rows, fake, clock)
    mon._submit_slurm()
    (dep0, _, [base_job]), (dep1, variants, (ja, jb)) = ex.submissions
    assert dep0 is None and dep1 == f"afterok:{base_job.job_id}" and variants == ["a", "b"]
    base_job.finish("success", _row(tasks[0].spec, stages_ran=2))
    fake.states = {base_job.job_id: "COMPLETED", ja.job_id: "RUNNING", jb.job_id: "PENDING"}
    mon._poll()
    assert tasks[0].done and tasks[0].ok and not tasks[1].done
    ja.finish("success", _row(tasks[1].spec, psnr=21.0))
    fake.states = {base_job.job_id: "COMPLETED", ja.job_id: "COMPLETED", jb.job_id: "RUNNING"}
    mon._poll()
    table = read_table(tmp_path / "out" / "results.parquet").to_pylist()  # written before b finished
    assert [r["state"] for r in table] == ["ok", "submitted"]
    assert table[0]["job_state"] == "COMPLETED" and table[0]["shared_job"] == base_job.job_id
    assert table[0]["log"] == str(ja.paths.stderr)
    del fake.states[jb.job_id]  # b is gone from Slurm and wrote nothing
    mon._poll()
    assert not tasks[2].done  # not yet: Slurm may just be slow to list it
    clock.t = 31.0
    mon._poll()
    b = read_table(tmp_path / "out" / "results.parquet").to_pylist()[1]
    assert b["state"] == "failed" and b["job_state"] == "VANISHED" and "vanished" in b["error"]
    assert writes[-2:] == [["ok", "submitted"], ["ok", "failed"]]


def test_monitor_failed_shared_job_means_variants_not_run_and_cancelled(tmp_path):
    tasks, fake, clock = _scene_tasks(), FakeSlurm(), Clock()
    rows = [{**_row(t.spec), "state": "queued"} for t in tasks[1:]]
    mon, ex, _ = _monitor(tmp_path, tasks, rows, fake, clock)
    mon._submit_slurm()
    base_job = ex.submissions[0][2][0]
    ja, jb = ex.submissions[1][2]
    base_job.finish("error", "Traceback ...\nSharedStagesFailed: scene 'sc': cameras.parquet: cannot be read")
    fake.states = {base_job.job_id: "FAILED", ja.job_id: "PENDING|Dependency", jb.job_id: "PENDING|Dependency"}
    mon._poll()
    assert [r["state"] for r in rows] == ["failed", "failed"]
    assert all(r["job_state"] == "NOT_RUN" and "cameras.parquet: cannot be read" in r["error"] for r in rows)
    assert rows[0]["log"] == str(base_job.paths.stderr)  # the log with the traceback
    assert ["scancel", ja.job_id] in fake.calls and ["scancel", jb.job_id] in fake.calls


def test_monitor_never_satisfied_dependency_and_cancelled_job(tmp_path):
    t1, t2 = Task(_spec("x", "a"), row=0), Task(_spec("y", "a"), row=1)
    fake, clock = FakeSlurm(), Clock()
    rows = [{**_row(t.spec), "state": "queued"} for t in (t1, t2)]
    mon, ex, _ = _monitor(tmp_path, [t1, t2], rows, fake, clock)
    mon._submit_slurm()
    j1, j2 = ex.submissions[0][2]
    j2.paths.stderr.write_text("slurmstepd: error: *** JOB 30_1 ON vm CANCELLED AT 2026-12-15T10:00:00 ***\n")
    fake.states = {j1.job_id: "PENDING|DependencyNeverSatisfied", j2.job_id: "CANCELLED"}
    mon._poll()
    assert rows[0]["job_state"] == "NOT_RUN" and "DependencyNeverSatisfied" in rows[0]["error"]
    assert ["scancel", j1.job_id] in fake.calls
    assert rows[1]["state"] == "failed" and rows[1]["job_state"] == "CANCELLED"
    assert "ended CANCELLED without a result" in rows[1]["error"] and "CANCELLED AT" in rows[1]["error"]


def test_monitor_max_wait_cancels_and_reports_unfinished(tmp_path):
    t1 = Task(_spec("x", "a"), row=0)
    fake, clock = FakeSlurm(), Clock()
    rows = [{**_row(t1.spec), "state": "queued"}]
    mon, ex, _ = _monitor(tmp_path, [t1], rows, fake, clock, max_wait_min=0.5)
    fake.states = {"30": "RUNNING"}

    def tick(s):
        clock.t += s

    mon.sleep = tick
    mon.run()  # returns: no hang on a job that never ends
    assert clock.t > 30 and rows[0]["state"] == "unfinished" and rows[0]["job_state"] == "RUNNING"
    assert "--max-wait (0.5 min)" in rows[0]["error"] and ["scancel", "30"] in fake.calls
    md = (tmp_path / "out" / "results.md").read_text()
    assert "0 ok, 0 failed, 1 unfinished" in md


@pytest.mark.parametrize("base_ok", [True, False])
def test_local_executor_runs_variants_after_their_shared_job_in_processes(tmp_path, base_ok):
    tasks, rows = _scene_tasks(), []
    rows = [{**_row(t.spec), "state": "queued"} for t in tasks[1:]]
    ex = FakeExecutor(tmp_path)
    mon = Monitor(tasks, rows, BatchOptions(executor="local", parallel=2), ex, lambda: None, sleep=lambda s: None)
    mon._launch_local()
    assert [v for _, v, _ in ex.submissions] == [[SHARED]]  # the variants wait for the shared job
    base_job = ex.submissions[0][2][0]
    base_job.state = "RUNNING"
    mon._poll()
    mon._launch_local()
    assert len(ex.submissions) == 1
    if base_ok:
        base_job.finish("success", _row(tasks[0].spec))
    else:
        base_job.finish("error", "Traceback ...\nSharedStagesFailed: scene 'sc': depth failed")
    base_job.state = "FINISHED"
    mon._poll()
    mon._launch_local()
    if base_ok:
        assert [v for _, v, _ in ex.submissions[1:]] == [["a"], ["b"]]  # then both, --parallel 2
    else:
        assert len(ex.submissions) == 1 and [r["job_state"] for r in rows] == ["NOT_RUN", "NOT_RUN"]
        assert all("depth failed" in r["error"] for r in rows)


# -- shared-stage planning -----------------------------------------------------------------------------------------
TOY = """
import json
def run(ctx):
    (ctx.out / "out.json").write_text(json.dumps({"k": ctx.params["k"], "views": len(ctx.scene.views)}))
"""


@pytest.fixture
def toy_suite(tmp_path, monkeypatch):
    proj = tmp_path / "proj"
    (proj / "plantoy").mkdir(parents=True)
    (proj / "plantoy" / "__init__.py").write_text("")
    (proj / "plantoy" / "stage.py").write_text(textwrap.dedent(TOY))
    (proj / "pipeline.yaml").write_text(
        textwrap.dedent("""
        version: 1
        profiles: {cpu: {device: cpu, params: {}}}
        stages:
          base: {module: plantoy.stage, needs: [], params: {k: 0}, outs: [out.json]}
          mid: {module: plantoy.stage, needs: [base], params: {k: 0}, outs: [out.json]}
          side: {module: plantoy.stage, needs: [], params: {k: 0}, outs: [out.json]}
          top: {module: plantoy.stage, needs: [mid, side], params: {k: 0}, outs: [out.json]}
    """)
    )
    monkeypatch.syspath_prepend(str(proj))
    monkeypatch.setenv("DROPS_ARTIFACTS", str(tmp_path / "store"))
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "outputs"))
    good = make_tiny_scene(tmp_path / "scenes" / "good", name="good")
    broken = tmp_path / "scenes" / "broken"
    broken.mkdir(parents=True)
    (broken / "scene.json").write_text("{not json")
    (proj / "suite.yaml").write_text(
        json.dumps(
            {
                "name": "plan",
                "pipeline": "pipeline.yaml",
                "scenes": [str(good), str(broken)],
                "variants": {"one": ["top.k=1"], "two": ["top.k=2", "side.k=2"]},
            }
        )
    )
    return load_batch_suite(proj / "suite.yaml")


def test_shared_targets_are_the_uncached_stages_every_variant_shares(toy_suite):
    specs = job_specs(toy_suite)
    good = [s for s in specs if s["scene"].endswith("good")]
    assert shared_targets(good) == ["mid"]  # base+mid shared; side and top differ
    assert shared_targets(good[:1]) == []  # one variant: nothing to share
    assert shared_targets([s for s in specs if s["scene"].endswith("broken")]) == []  # the jobs will say why
    run_job({**good[0], "targets": ["mid"]})  # the shared job ran: nothing left to share
    assert shared_targets(good) == []


def test_plan_tasks_shared_job_first_variants_depend_on_it(toy_suite):
    specs = job_specs(toy_suite)
    tasks = plan_tasks(specs, list(range(len(specs))))
    assert [(t.spec["variant"], t.row) for t in tasks] == [
        (SHARED, None),
        ("one", 0),
        ("two", 1),
        ("one", 2),
        ("two", 3),
    ]
    base = tasks[0]
    assert base.spec["targets"] == ["mid"] and base.dependents == tasks[1:3]
    assert all(t.after is base for t in tasks[1:3]) and all(t.after is None for t in tasks[3:])
    row = run_job(base.spec)  # the shared job runs exactly base and mid
    assert row["state"] == "ok" and row["stages_ran"] == 2
    assert run_job(tasks[1].spec)["stages_ran"] == 2  # then a variant runs only side and top


def test_job_out_of_requeues_is_a_timeout_row(toy_suite, monkeypatch):
    import plantoy.stage
    from submitit.core.utils import UncompletedJobError

    def timed_out(ctx):
        raise UncompletedJobError("Job not requeued because: timed-out too many times.")

    monkeypatch.setattr(plantoy.stage, "run", timed_out)
    spec = {**job_specs(toy_suite, max_requeue=2)[0], "requeues": 2}
    row = run_job(spec)
    assert row["state"] == "failed" and row["job_state"] == "TIMEOUT" and row["requeues"] == 2
    assert "time limit after 2 requeue(s)" in row["error"] and "--max-requeue 2" in row["error"]


def test_checkpoint_requeues_with_a_count_up_to_max():
    job = BatchJob()
    spec = {"scene": "s", "variant": "v", "requeues": 0, "max_requeue": 2}
    d = job.checkpoint(spec)
    assert d.function is job and d.args[0]["requeues"] == 1 and spec["requeues"] == 0
    assert job.checkpoint({**spec, "requeues": 2}) is None


# -- options → submitit / sbatch -----------------------------------------------------------------------------------
def test_slurm_parameters_share_the_node_and_render_into_sbatch(tmp_path):
    from submitit.slurm.slurm import _make_sbatch_string

    opts = BatchOptions(
        executor="slurm",
        parallel=2,
        timeout_min=1,
        account="acc",
        qos="short",
        constraint="avx2",
        partition="debug",
        slurm_args=parse_slurm_args(["mail-type=END"]),
    )
    p = slurm_parameters(opts, node=(2, 16000))
    assert p["cpus_per_task"] == 1 and p["mem"] == "8000M" and p["time"] == 1 and p["array_parallelism"] == 2
    assert p["signal_delay_s"] == 15 and p["additional_parameters"] == {"mail-type": "END"}
    text = _make_sbatch_string(command="run", folder=tmp_path, **p)
    for line in (
        "--account=acc",
        "--qos=short",
        "--constraint=avx2",
        "--partition=debug",
        "--mem=8000M",
        "--cpus-per-task=1",
        "--signal=USR2@15",
        "--mail-type=END",
        "--time=1",
    ):
        assert f"#SBATCH {line}" in text
    assert "export OMP_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}" in text
    explicit = slurm_parameters(
        BatchOptions(executor="slurm", parallel=4, cpus_per_job=3, mem="6G", timeout_min=600), node=(64, 256000)
    )
    assert (explicit["cpus_per_task"], explicit["mem"], explicit["signal_delay_s"]) == (3, "6G", 90)
    assert "mem" not in slurm_parameters(BatchOptions(executor="slurm"), node=None)


def test_local_parameters_threads_and_signal():
    p = local_parameters(BatchOptions(parallel=2, timeout_min=0.1))
    assert p["timeout_min"] == 0.1 and p["signal_delay_s"] == 1
    cores = __import__("os").cpu_count()
    assert f"export OMP_NUM_THREADS={max(1, cores // 2)}" in p["setup"]


def test_option_errors_are_one_clear_line():
    with pytest.raises(InputError, match="--mem expects"):
        check_options(BatchOptions(mem="8 gigs"))
    with pytest.raises(InputError, match="KEY=VALUE"):
        parse_slurm_args(["mail-type"])
    assert signal_delay_s(60) == 90 and signal_delay_s(2) == 30


def test_node_resources_from_sinfo():
    def sinfo(cmd, **kw):
        return subprocess.CompletedProcess(cmd, 0, stdout="16|64000\n8|32000\n")

    assert node_resources("debug", run=sinfo) == (8, 32000)
    assert node_resources(None, run=lambda c, **k: subprocess.CompletedProcess(c, 1, stdout="")) is None


def test_cli_rejects_a_bad_flag_value(tmp_path):
    from click.testing import CliRunner

    from drops_core.cli import cli

    (tmp_path / "s.yaml").write_text("scenes: [x]\n")
    res = CliRunner().invoke(cli, ["batch", str(tmp_path / "s.yaml"), "--slurm-arg", "nonsense"])
    assert res.exit_code == 2 and "--slurm-arg expects KEY=VALUE" in res.output


# -- threads -------------------------------------------------------------------------------------------------------
def test_thread_counts_follow_the_allocation(monkeypatch):
    assert local_threads(2, cores=2) == 1 and local_threads(1, cores=2) == 2 and local_threads(3, cores=2) == 1
    assert local_threads(2, cpus_per_job=4, cores=2) == 4
    assert job_threads({"SLURM_CPUS_PER_TASK": "3"}) == 3
    assert job_threads({"SLURM_CPUS_PER_TASK": "3", "DROPS_JOB_THREADS": "2"}) == 2
    assert job_threads({}) is None
    assert "export MKL_NUM_THREADS=2" in setup_lines(2)


def test_apply_threads_sets_torch_opencv_and_env(monkeypatch):
    import cv2
    import torch

    before = torch.get_num_threads(), cv2.getNumThreads()
    for k in ("OMP_NUM_THREADS", "DROPS_JOB_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
        monkeypatch.delenv(k, raising=False)
    try:
        apply_threads(1)
        assert torch.get_num_threads() == 1 and cv2.getNumThreads() == 1
        import os

        assert os.environ["OMP_NUM_THREADS"] == "1" and os.environ["DROPS_JOB_THREADS"] == "1"
    finally:
        torch.set_num_threads(before[0])
        cv2.setNumThreads(before[1])

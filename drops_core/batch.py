"""Batch runs: one job per (scene, variant) of a suite, through submitit (Slurm job arrays on a cluster, its local
executor on one machine, or inline in this process), resumable, with an aggregated results table.

The suite file is the bench suite (``drops_core.bench``: ``scenes``, ``variants``, ``profile``, ``pipeline``,
``until``). Each job runs the Runner up to ``until`` (default: ``evaluate`` if the pipeline declares it, else its last
stage) and returns a structured result; a job never raises, so one broken scene does not stop the others. Before
submitting, (scene, variant) pairs whose stages are all cached are collected in-process instead of submitted
(re-submitting a suite only runs what is missing). Results: ``results.parquet`` and ``results.md`` (bench's table
layout plus a per-job section and a failure report naming the scene and the error) in the output folder.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa
import yaml

from drops_core.bench import (EXTRA_METRICS, METRICS, RESULT_SCHEMA, Suite, _num, load_suite, results_markdown,
                               write_results)
from drops_core.errors import InputError

log = logging.getLogger("drops")

ENV_VARS = ("DROPS_ARTIFACTS", "DROPS_OUTPUTS", "DROPS_SCENES", "PYTHONPATH", "CUDA_VISIBLE_DEVICES",
            "OMP_NUM_THREADS")
BATCH_SCHEMA = pa.schema(list(RESULT_SCHEMA) + [("state", pa.string()), ("job_id", pa.string()),
                                                ("seconds", pa.float64()), ("log", pa.string())])


@dataclass
class BatchOptions:
    """How jobs are run. ``executor``: "local" (submitit's local executor: one subprocess per job), "slurm"
    (submitit job arrays) or "inline" (in this process, for debugging). Times in minutes."""

    executor: str = "local"
    folder: Path | None = None          # submitit logs and pickles (default <out>/jobs)
    partition: str | None = None
    gpus_per_job: int = 0
    cpus_per_job: int | None = None
    timeout_min: int = 60
    parallel: int = 1                   # jobs at once (local: waves; slurm: array parallelism)
    extra: dict = field(default_factory=dict)   # more submitit parameters (e.g. slurm_account)


def resolve_until(suite_path, suite: Suite) -> str:
    """The suite's ``until`` if it gives one, else ``evaluate`` when the pipeline declares it, else its last stage."""
    from drops_core.pipeline import load_pipeline

    raw = yaml.safe_load(Path(suite_path).read_text()) or {}
    if raw.get("until"):
        return str(raw["until"])
    stages = list(load_pipeline(suite.pipeline, profile=suite.profile).stages)
    return "evaluate" if "evaluate" in stages else stages[-1]


def job_specs(suite: Suite) -> list[dict]:
    """One picklable spec per (scene, variant): everything a job needs, including the environment it must see."""
    env = {k: os.environ[k] for k in ENV_VARS if k in os.environ}
    for k in ("DROPS_ARTIFACTS", "DROPS_OUTPUTS", "DROPS_SCENES"):  # absolute, jobs may start elsewhere
        if k in env:
            env[k] = str(Path(env[k]).resolve())
    env.setdefault("DROPS_ARTIFACTS", str(Path("artifacts").resolve()))
    env.setdefault("DROPS_OUTPUTS", str(Path("outputs").resolve()))
    env.setdefault("DROPS_SCENES", str(Path("scenes").resolve()))
    specs = []
    for scene in suite.scenes:
        p = Path(scene)
        scene_arg = str(p.resolve()) if p.exists() else scene
        for variant, ov in suite.variants.items():
            specs.append({"suite": suite.name, "scene": scene, "scene_arg": scene_arg, "variant": variant,
                          "overrides": list(ov), "profile": suite.profile, "until": suite.until,
                          "pipeline": None if suite.pipeline is None else str(suite.pipeline),
                          "cwd": str(Path.cwd()), "env": env})
    return specs


def _row(spec: dict) -> dict:
    return {"suite": spec["suite"], "scene": spec["scene"], "variant": spec["variant"],
            "overrides": " ".join(spec["overrides"]), "profile": spec["profile"], "error": None,
            "evaluate_artifact": None, "stages_ran": 0, "state": None, "job_id": None, "log": None}


def run_job(spec: dict, only_if_cached: bool = False) -> dict:
    """Run one (scene, variant) up to ``spec["until"]``; never raises. Returns a results row: ``state`` "ok" (ran),
    "cached" (nothing to run), "failed" (``error`` says why, naming the scene), or "todo" (``only_if_cached`` and
    something is not cached). Metrics come from the ``until`` artifact's metrics.json when it has one."""
    if not only_if_cached:  # in the job's process: the submitting shell's environment and folder
        os.environ.update(spec["env"])
        if spec["cwd"] and Path(spec["cwd"]).is_dir():
            os.chdir(spec["cwd"])
    if spec["pipeline"]:  # stage modules next to a custom pipeline.yaml are importable, like the project's stages/
        root = str(Path(spec["pipeline"]).parent)
        if root not in sys.path:
            sys.path.insert(0, root)
    row = _row(spec)
    t0 = time.time()
    try:
        from drops_core.pipeline import ArtifactStore, Runner, load_pipeline

        cfg = load_pipeline(spec["pipeline"], profile=spec["profile"], overrides=spec["overrides"])
        r = Runner(cfg, spec["scene_arg"], store=ArtifactStore(spec["env"]["DROPS_ARTIFACTS"]), show_progress=False)
        needed = set(r.plan(until=spec["until"]))
        cached = all(s.state == "cached" for s in r.status() if s.stage in needed)
        if only_if_cached and not cached:
            row["state"] = "todo"
            return row
        summary = r.run(until=spec["until"], wait=True)  # variants of one scene queue on its store lock
        row["stages_ran"] = sum(1 for v in summary.values() if not v["cached"])
        row["state"] = "ok" if row["stages_ran"] else "cached"
        row["time_s"] = sum(float((r.store.read_manifest(r.artifact(n)) or {}).get("seconds", 0.0)) for n in summary)
        art = r.artifact(spec["until"])
        row["evaluate_artifact"] = str(art)
        mpath = art / "metrics.json"
        if mpath.is_file():
            metrics = json.loads(mpath.read_text())
            for k in METRICS + EXTRA_METRICS:
                row[k] = _num(metrics.get(k))
    except Exception as e:  # a job reports, it never takes the batch down
        if only_if_cached:
            row["state"] = "todo"   # let the real job report it (with its log)
            return row
        row["state"] = "failed"
        from drops_core.errors import DropsError

        what = str(e) if isinstance(e, DropsError) else f"{type(e).__name__}: {e}"
        row["error"] = f"scene '{spec['scene']}' (variant {spec['variant']}): {what}"
        row["traceback"] = traceback.format_exc()
    row["seconds"] = time.time() - t0
    row["wall_s"] = row["seconds"]
    return row


def _executor(opts: BatchOptions, folder: Path):
    import submitit

    ex = submitit.AutoExecutor(folder=str(folder), cluster=opts.executor)
    params = {"timeout_min": int(opts.timeout_min), "name": "drops"}
    if opts.gpus_per_job:
        params["gpus_per_node"] = int(opts.gpus_per_job)
    if opts.cpus_per_job:
        params["cpus_per_task"] = int(opts.cpus_per_job)
    if opts.executor == "slurm":
        if opts.partition:
            params["slurm_partition"] = opts.partition
        params["slurm_array_parallelism"] = int(opts.parallel)
    elif opts.partition:
        log.warning("batch: --partition is ignored by the %s executor", opts.executor)
    params.update(opts.extra)
    ex.update_parameters(**params)
    return ex


def _collect(job, spec: dict) -> dict:
    """A submitted job's result row; a job that died (killed, timed out, import error) becomes a failure row."""
    try:
        row = job.result()
    except Exception as e:  # submitit wraps the job's death: name the scene and point at the log
        row = _row(spec)
        row["state"] = "failed"
        msg = str(e).strip().splitlines()
        row["error"] = (f"scene '{spec['scene']}' (variant {spec['variant']}): job {job.job_id} died: "
                        f"{msg[-1] if msg else type(e).__name__}")
    row["job_id"] = str(job.job_id)
    try:
        row["log"] = str(job.paths.stderr)
    except Exception:  # pragma: no cover - paths are informational
        pass
    return row


def run_batch(suite: Suite, opts: BatchOptions, out_dir, skip_cached: bool = True) -> list[dict]:
    """Run every (scene, variant) of ``suite`` as one job; returns the result rows in suite order."""
    if opts.executor not in ("local", "slurm", "inline"):
        raise InputError(f"--executor must be local, slurm or inline, got {opts.executor!r}")
    specs = job_specs(suite)
    rows: list[dict | None] = [None] * len(specs)
    todo = []
    for i, spec in enumerate(specs):
        if skip_cached:
            row = run_job(spec, only_if_cached=True)
            if row["state"] == "cached":
                log.info("batch: %s / %s cached, not submitted", spec["scene"], spec["variant"])
                rows[i] = row
                continue
        todo.append(i)
    if opts.executor == "inline":
        for i in todo:
            rows[i] = run_job(specs[i])
        return rows
    folder = Path(opts.folder) if opts.folder else Path(out_dir) / "jobs"
    folder.mkdir(parents=True, exist_ok=True)
    ex = _executor(opts, folder)
    waves = [todo] if opts.executor == "slurm" else [todo[k:k + max(1, opts.parallel)]
                                                     for k in range(0, len(todo), max(1, opts.parallel))]
    for wave in waves:
        if not wave:
            continue
        jobs = ex.map_array(run_job, [specs[i] for i in wave])
        log.info("batch: submitted %d job(s) to %s (%s)", len(jobs), opts.executor,
                 ", ".join(str(j.job_id) for j in jobs))
        for i, job in zip(wave, jobs):
            rows[i] = _collect(job, specs[i])
            if rows[i]["state"] == "failed":
                log.error("batch: %s", rows[i]["error"])
    return rows


def batch_markdown(rows: list[dict], suite_name: str) -> str:
    """bench's results table (failures listed there too) plus one line per job."""
    lines = [results_markdown(rows, suite_name).rstrip(), "", "## Jobs", "",
             "| scene | variant | state | stages ran | seconds | job | log |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        sec = f"{r['seconds']:.1f}" if r.get("seconds") is not None else "n/a"
        lines.append(f"| {r['scene']} | {r['variant']} | {r['state']} | {r.get('stages_ran', 0)} | {sec} | "
                     f"{r.get('job_id') or '-'} | {r.get('log') or '-'} |")
    failed = [r for r in rows if r.get("state") == "failed"]
    lines += ["", f"{len(rows)} job(s): {len(rows) - len(failed)} ok, {len(failed)} failed", ""]
    return "\n".join(lines)


def write_batch_results(rows: list[dict], out_dir, suite_name: str) -> tuple[Path, Path]:
    """results.parquet (bench columns + state, job_id, seconds, log), results.md and, when a job failed,
    failures.log (its traceback) in ``out_dir``."""
    pq, md = write_results(rows, out_dir, suite_name, schema=BATCH_SCHEMA, markdown=batch_markdown)
    tb = [f"== {r['scene']} / {r['variant']}\n{r['traceback']}" for r in rows if r.get("traceback")]
    if tb:
        (Path(out_dir) / "failures.log").write_text("\n".join(tb))
    return pq, md


def load_batch_suite(path) -> Suite:
    """The bench suite with ``until`` resolved against the pipeline's stages."""
    suite = load_suite(path)
    suite.until = resolve_until(path, suite)
    return suite

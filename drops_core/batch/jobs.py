"""What one batch job is: a picklable spec per (scene, variant), the function that runs it in the job's process
and returns its results row (it never raises, so one broken scene does not stop the others), and the
checkpointable callable submitit runs, which is requeued when the timeout / preemption signal arrives.

``dmp_fit`` checkpoints into its run's scratch folder (every ``checkpoint_every`` iterations) and a new run with
the same key resumes from there; so on submitit's signal the job needs to save nothing more: it exits, is requeued
(at most ``max_requeue`` times, counted in the spec's ``requeues`` and reported in the row) and the requeued run
continues the fit from its last checkpoint. Stages without a checkpoint start again.
"""

from __future__ import annotations

import logging
import os
import sys
import time
import traceback
from pathlib import Path

from drops_core.batch.plan import importable, runner_for
from drops_core.batch.threads import apply_threads, job_threads
from drops_core.suites import Suite, measure_run

log = logging.getLogger("drops")

# what a job takes from the submitting shell (thread counts are not among them: they follow the job's allocation)
ENV_VARS = ("DROPS_ARTIFACTS", "DROPS_OUTPUTS", "DROPS_SCENES", "PYTHONPATH", "CUDA_VISIBLE_DEVICES", "SLURM_CONF")


class SharedStagesFailed(RuntimeError):
    """A scene's shared-stages job failed: the job exits non-zero, so Slurm never starts the variants after it."""


def job_specs(suite: Suite, max_requeue: int = 3) -> list[dict]:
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
            specs.append(
                {
                    "suite": suite.name,
                    "scene": scene,
                    "scene_arg": scene_arg,
                    "variant": variant,
                    "overrides": list(ov),
                    "profile": suite.profile,
                    "until": suite.until,
                    "pipeline": None if suite.pipeline is None else str(suite.pipeline),
                    "cwd": str(Path.cwd()),
                    "env": env,
                    "requeues": 0,
                    "max_requeue": int(max_requeue),
                }
            )
    return specs


def new_row(spec: dict) -> dict:
    """A results row with the spec's identity and nothing measured yet."""
    return {
        "suite": spec["suite"],
        "scene": spec["scene"],
        "variant": spec["variant"],
        "overrides": " ".join(spec["overrides"]),
        "profile": spec["profile"],
        "error": None,
        "evaluate_artifact": None,
        "stages_ran": 0,
        "state": None,
        "job_id": None,
        "log": None,
        "job_state": None,
        "requeues": int(spec.get("requeues", 0)),
        "shared_job": None,
    }


def _targets(spec: dict) -> list[str]:
    return list(spec.get("targets") or [spec["until"]])


def _run_stages(spec: dict, row: dict, only_if_cached: bool) -> dict:
    r = runner_for(spec)
    needed = {s for t in _targets(spec) for s in r.plan(until=t)}
    if only_if_cached and not all(s.state == "cached" for s in r.status() if s.stage in needed):
        row["state"] = "todo"
        return row
    summary = {}
    for t in _targets(spec):
        ran = r.run(until=t, wait=True)  # jobs of one scene queue on its store lock (never interleave)
        summary.update({k: v for k, v in ran.items() if k not in summary or not v["cached"]})
    row.update(measure_run(r, summary, None if spec.get("targets") else spec["until"]))
    row["state"] = "ok" if row["stages_ran"] else "cached"
    return row


def _failure(spec: dict, e: Exception) -> tuple[str, str | None]:
    """(error text naming the scene, scheduler-like state for a time limit) of an exception in a job."""
    from drops_core.errors import DropsError

    where = f"scene '{spec['scene']}' (variant {spec['variant']})"
    if type(e).__name__ == "UncompletedJobError":  # submitit's signal handler: out of requeues
        return (
            f"{where}: reached its time limit after {spec.get('requeues', 0)} requeue(s) "
            f"(--max-requeue {spec.get('max_requeue')}; submitit: {str(e).strip()}); raise --timeout or "
            "--max-requeue, a re-run resumes from the last checkpoint",
            "TIMEOUT",
        )
    what = str(e) if isinstance(e, DropsError) else f"{type(e).__name__}: {e}"
    return f"{where}: {what}", None


def run_job(spec: dict, only_if_cached: bool = False) -> dict:
    """Run one (scene, variant) up to ``spec["until"]`` (or a scene's shared stages, ``spec["targets"]``); never
    raises. Returns a results row: ``state`` "ok" (ran), "cached" (nothing to run), "failed" (``error`` says why,
    naming the scene; ``traceback``), or "todo" (``only_if_cached`` and something is not cached). Metrics come
    from the ``until`` artifact's metrics.json when it has one."""
    if not only_if_cached:  # in the job's process: the submitting shell's environment and folder
        os.environ.update(spec["env"])
        if spec["cwd"] and Path(spec["cwd"]).is_dir():
            os.chdir(spec["cwd"])
    importable(spec)
    row = new_row(spec)
    t0 = time.time()
    try:
        row = _run_stages(spec, row, only_if_cached)
    except Exception as e:  # a job reports, it never takes the batch down
        if only_if_cached:
            row["state"] = "todo"  # let the real job report it (with its log)
            return row
        row["state"] = "failed"
        row["error"], row["job_state"] = _failure(spec, e)
        row["traceback"] = traceback.format_exc()
    row["seconds"] = time.time() - t0
    row["wall_s"] = row["seconds"]
    return row


def _job_logging() -> None:
    """The job's log (its stderr file) gets the drops log lines: stage starts, timings, errors."""
    logger = logging.getLogger("drops")
    if not any(getattr(h, "_drops_batch", False) for h in logger.handlers):
        h = logging.StreamHandler(sys.stderr)
        h.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        h._drops_batch = True
        logger.addHandler(h)
        logger.setLevel(logging.INFO)


def _ignore_late_signal() -> None:
    """The work is done: a time-limit signal now (Slurm may send it up to a minute early) must neither requeue the
    job nor kill it while submitit writes its result (the job would end FAILED although it finished)."""
    import signal

    if os.environ.get("SUBMITIT_EXECUTOR"):
        from submitit.core.job_environment import JobEnvironment

        signal.signal(JobEnvironment._usr_sig(), signal.SIG_IGN)


class BatchJob:
    """The callable submitit runs for each job. Checkpointable: on the timeout / preemption signal submitit calls
    :meth:`checkpoint` and requeues the job with the spec it returns."""

    def __call__(self, spec: dict) -> dict:
        _job_logging()
        n = job_threads()
        if n:
            apply_threads(n)
        log.info(
            "batch job: %s / %s, %s thread(s), requeued %d time(s)",
            spec["scene"],
            spec["variant"],
            n or "default",
            spec.get("requeues", 0),
        )
        row = run_job(spec)
        _ignore_late_signal()
        if row.get("traceback"):
            print(row["traceback"], file=sys.stderr, flush=True)
        if spec.get("targets") and row["state"] == "failed":
            raise SharedStagesFailed(row["error"])
        return row

    def checkpoint(self, spec: dict):
        """The requeued submission (the spec with one more requeue), or None once ``max_requeue`` is reached."""
        from submitit.helpers import DelayedSubmission

        n = int(spec.get("requeues", 0))
        if n >= int(spec.get("max_requeue", 3)):
            log.warning(
                "batch job: %s / %s not requeued: already requeued %d time(s)", spec["scene"], spec["variant"], n
            )
            return None
        log.warning(
            "batch job: %s / %s got the timeout/preemption signal: requeued (%d of at most %d); "
            "a checkpointed stage resumes from its last checkpoint",
            spec["scene"],
            spec["variant"],
            n + 1,
            spec.get("max_requeue"),
        )
        return DelayedSubmission(self, {**spec, "requeues": n + 1})

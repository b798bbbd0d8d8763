"""The whole batch: the suite loaded (``until`` resolved against the pipeline), the options checked, cached jobs
collected in-process, the others run (inline, or submitted and watched by :class:`~drops_core.batch.monitor.Monitor`),
the results tables rewritten as jobs finish."""

from __future__ import annotations

import contextlib
import logging
from pathlib import Path

import yaml

from drops_core.batch.executors import BatchOptions, check_options, job_thread_count, make_executor, parse_slurm_args
from drops_core.batch.jobs import job_specs, new_row, run_job
from drops_core.batch.monitor import Monitor
from drops_core.batch.plan import plan_tasks
from drops_core.batch.results import write_batch_results
from drops_core.suites import Suite, load_suite

log = logging.getLogger("drops")


def resolve_until(suite_path, suite: Suite) -> str:
    """The suite's ``until`` if it gives one, else ``evaluate`` when the pipeline declares it, else its last stage."""
    from drops_core.pipeline import load_pipeline

    raw = yaml.safe_load(Path(suite_path).read_text()) or {}
    if raw.get("until"):
        return str(raw["until"])
    stages = list(load_pipeline(suite.pipeline, profile=suite.profile).stages)
    return "evaluate" if "evaluate" in stages else stages[-1]


def load_batch_suite(path) -> Suite:
    """The bench suite with ``until`` resolved against the pipeline's stages."""
    suite = load_suite(path)
    suite.until = resolve_until(path, suite)
    return suite


@contextlib.contextmanager
def torch_threads(n: int | None):
    """torch's intra-op thread count set to ``n`` (unchanged for None) inside the block."""
    import torch

    before = torch.get_num_threads()
    if n:
        torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def run_batch(suite: Suite, opts: BatchOptions, out_dir, skip_cached: bool = True) -> list[dict]:
    """Run every (scene, variant) of ``suite`` as one job; returns the rows in suite order. results.parquet /
    results.md in ``out_dir`` are rewritten after every job that finishes. Rows of jobs cut off by
    ``opts.max_wait_min`` have state "unfinished"."""
    check_options(opts)
    specs = job_specs(suite, opts.max_requeue)
    rows: list[dict | None] = [None] * len(specs)
    todo = []
    with torch_threads(job_thread_count(opts)):  # a job's thread count is in its stages' cache keys
        cached_rows = [run_job(spec, only_if_cached=True) if skip_cached else None for spec in specs]
    for i, spec in enumerate(specs):
        row = cached_rows[i]
        if row is not None and row["state"] == "cached":
            log.info("batch: %s / %s cached, not submitted", spec["scene"], spec["variant"])
            rows[i] = row
        else:
            rows[i] = {**new_row(spec), "state": "queued"}
            todo.append(i)

    def write():
        write_batch_results(rows, out_dir, suite.name)

    if opts.executor == "inline":
        for i in todo:
            rows[i] = run_job(specs[i])
            write()
    elif todo:
        folder = Path(opts.folder) if opts.folder else Path(out_dir) / "jobs"
        folder.mkdir(parents=True, exist_ok=True)
        Monitor(plan_tasks(specs, todo), rows, opts, make_executor(opts, folder), write).run()
    write()
    return rows


def run_batch_file(suite_path, options: dict, out_dir=None, skip_cached: bool = True) -> tuple[list[dict], Path, Path]:
    """``drops batch``: the suite at ``suite_path`` run with the :class:`BatchOptions` fields in ``options``
    (``slurm_args`` as ``--slurm-arg`` gives them, KEY=VALUE strings) into ``out_dir`` (default
    ``outputs/batch/<suite name>/``). Returns the rows and the paths of results.parquet and results.md."""
    from drops_core.pipeline.runner import outputs_root

    suite = load_batch_suite(suite_path)
    out = Path(out_dir) if out_dir else outputs_root() / "batch" / suite.name
    opts = BatchOptions(**{**options, "slurm_args": parse_slurm_args(options.get("slurm_args"))})
    rows = run_batch(suite, opts, out, skip_cached=skip_cached)
    return rows, out / "results.parquet", out / "results.md"

"""Batch runs: one job per (scene, variant) of a suite, through submitit (Slurm jobs on a cluster, its local
executor on one machine, or inline in this process), resumable, with a results table rewritten as jobs finish.

The suite file is the bench suite (``drops_core.suites``: ``scenes``, ``variants``, ``profile``, ``pipeline``,
``until``). Each job runs the Runner up to ``until`` (default: ``evaluate`` if the pipeline declares it, else its
last stage) and returns a structured row; a job never raises, so one broken scene does not stop the others.
Before submitting, (scene, variant) pairs whose stages are all cached are collected in-process (a re-run only
runs what is missing); per scene, the stages every variant shares run once in a job the variants wait for
(:mod:`.plan`). Modules: :mod:`.run` (the whole batch), :mod:`.jobs` (what a job runs; requeue on the timeout
signal), :mod:`.executors` (options → submitit / Slurm parameters), :mod:`.monitor` (submit and wait),
:mod:`.states` (states from Slurm), :mod:`.threads` (threads per job), :mod:`.results` (the tables).
``drops bench`` runs the same suites differently (:mod:`drops_core.suites` says how).
"""

from __future__ import annotations

from drops_core.batch.executors import BatchOptions, parse_slurm_args

__all__ = [
    "BATCH_SCHEMA",
    "BatchJob",
    "BatchOptions",
    "batch_markdown",
    "job_specs",
    "load_batch_suite",
    "parse_slurm_args",
    "resolve_until",
    "run_batch",
    "run_batch_file",
    "run_job",
    "write_batch_results",
]

# The rest is imported on first use: ``drops --help`` (which generates ``drops batch``'s options from BatchOptions)
# then needs neither pyarrow, OpenCV nor the scene format.
_LAZY = {
    "BATCH_SCHEMA": "drops_core.batch.results",
    "batch_markdown": "drops_core.batch.results",
    "write_batch_results": "drops_core.batch.results",
    "BatchJob": "drops_core.batch.jobs",
    "job_specs": "drops_core.batch.jobs",
    "run_job": "drops_core.batch.jobs",
    "load_batch_suite": "drops_core.batch.run",
    "resolve_until": "drops_core.batch.run",
    "run_batch": "drops_core.batch.run",
    "run_batch_file": "drops_core.batch.run",
    "torch_threads": "drops_core.batch.run",
}


def __getattr__(name: str):
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(_LAZY[name]), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))

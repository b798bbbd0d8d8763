"""CPU threads of a batch job: as many as its allocation gives it, for torch, OpenMP/BLAS and OpenCV.

Without this every job starts one thread per core of the machine, and two jobs side by side on 2 cores (each
spinning 2 threads) ran many times slower than one. A job's count comes from ``DROPS_JOB_THREADS`` (set by
``drops batch`` for every job it starts), else Slurm's ``SLURM_CPUS_PER_TASK``. The OpenMP/BLAS variables must be in
the job's environment before numpy or torch load, so the executors export them in the job's start-up lines
(:func:`setup_lines`); :func:`apply_threads` then sets torch's and OpenCV's pools in the job's process.
"""

from __future__ import annotations

import os

JOB_THREADS_ENV = "DROPS_JOB_THREADS"
THREAD_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS")


def local_threads(parallel: int, cpus_per_job: int | None = None, cores: int | None = None) -> int:
    """Threads per job of the local executor: ``cpus_per_job`` if given, else the machine's cores / ``parallel``."""
    if cpus_per_job:
        return max(1, int(cpus_per_job))
    cores = cores or os.cpu_count() or 1
    return max(1, cores // max(1, int(parallel)))


def job_threads(environ=None) -> int | None:
    """The thread count a job was given (``DROPS_JOB_THREADS``, else ``SLURM_CPUS_PER_TASK``); None if neither."""
    env = os.environ if environ is None else environ
    for k in (JOB_THREADS_ENV, "SLURM_CPUS_PER_TASK"):
        v = str(env.get(k, "")).strip()
        if v.isdigit() and int(v) > 0:
            return int(v)
    return None


def thread_env(n: int) -> dict[str, str]:
    """The environment that caps OpenMP/BLAS pools (and tells drops) at ``n`` threads."""
    return {k: str(int(n)) for k in (JOB_THREADS_ENV,) + THREAD_ENV}


def setup_lines(n: int | None = None) -> list[str]:
    """Shell lines run before a job's Python starts: export the thread variables, ``n`` threads, or (``None``, on
    Slurm) the task's ``SLURM_CPUS_PER_TASK``."""
    value = str(int(n)) if n is not None else "${SLURM_CPUS_PER_TASK:-1}"
    return [f"export {k}={value}" for k in (JOB_THREADS_ENV,) + THREAD_ENV]


def apply_threads(n: int) -> None:
    """Use ``n`` threads in this process: environment (for libraries loaded later), torch and OpenCV."""
    os.environ.update(thread_env(n))
    import cv2
    import torch

    torch.set_num_threads(int(n))
    cv2.setNumThreads(int(n))

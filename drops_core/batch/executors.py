"""How ``drops batch`` options become submitit executors and Slurm job parameters.

Defaults let ``--parallel N`` jobs share a node: without ``--cpus-per-job`` / ``--mem`` a Slurm job asks for
1/N of the CPUs and of the memory of the partition's smallest node (``sinfo``), instead of Slurm's default
(on a cluster without ``DefMemPerCPU``, the whole node's memory, so jobs ran one at a time). The time-limit
signal comes :func:`signal_delay_s` before the limit (submitit's fixed 90 s ended short jobs early).
"""

from __future__ import annotations

import logging
import math
import re
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

from drops_core.batch.threads import local_threads, setup_lines
from drops_core.errors import InputError

log = logging.getLogger("drops")

MEM_RE = re.compile(r"^\d+[KMGT]?$")
SLURM_ONLY = ("mem", "account", "qos", "constraint", "partition", "slurm_args")


def _cli(help: str | None = None, **click_kwargs) -> dict:
    """Field metadata for ``drops batch``'s option of the field: its help line and other click.option arguments
    (``flag``: the option's name when it is not --field-name; ``choices``). Its default and type are the field's."""
    return {"cli": {"help": help, **click_kwargs}}


@dataclass
class BatchOptions:
    """How jobs are run. ``executor``: "local" (submitit's local executor: one subprocess per job), "slurm"
    (submitit, Slurm jobs) or "inline" (in this process, for debugging). Times in minutes.

    The fields with ``cli`` metadata are ``drops batch``'s options, generated from them in that order
    (:func:`drops_core.cli.common.dataclass_options`): the default and the help line are written here only."""

    executor: str = field(
        default="local",
        metadata=_cli(
            "local: one subprocess per job (submitit); slurm: Slurm jobs; inline: in this process.",
            choices=("local", "slurm", "inline"),
            show_default=True,
        ),
    )
    folder: Path | None = None  # submitit logs and pickles (default <out>/jobs)
    partition: str | None = field(default=None, metadata=_cli("Slurm partition."))
    gpus_per_job: int = field(default=0, metadata=_cli(show_default=True))
    cpus_per_job: int | None = field(
        default=None,
        metadata=_cli(
            "CPUs (threads) per job [default: a node's CPUs / --parallel (slurm), cores / --parallel (local)]."
        ),
    )
    mem: str | None = field(  # Slurm syntax: 8G, 16000M
        default=None, metadata=_cli("Slurm memory per job, e.g. 8G [default: a node's memory / --parallel].")
    )
    account: str | None = field(default=None, metadata=_cli("Slurm account."))
    qos: str | None = field(default=None, metadata=_cli("Slurm quality of service."))
    constraint: str | None = field(default=None, metadata=_cli("Slurm node features (sbatch --constraint)."))
    slurm_args: dict = field(  # more sbatch flags: {"mail-type": "END"} (on the command line KEY=VALUE strings)
        default_factory=dict,
        metadata=_cli(
            "Any other sbatch option (repeatable), e.g. --slurm-arg mail-type=END.",
            flag="--slurm-arg",
            multiple=True,
            metavar="KEY=VALUE",
            type=str,
        ),
    )
    timeout_min: float = field(
        default=60,
        metadata=_cli(
            "Per-job time limit in minutes (a job is requeued from its checkpoint when it runs out).",
            flag="--timeout",
            show_default=True,
        ),
    )
    max_requeue: int = field(  # requeues after the timeout / preemption signal
        default=3,
        metadata=_cli("Requeues per job after the time-limit / preemption signal.", show_default=True),
    )
    max_wait_min: float | None = field(  # stop waiting (and cancel what is left) after this long
        default=None,
        metadata=_cli(
            "Stop waiting after this many minutes: cancel what is left and report it unfinished.", flag="--max-wait"
        ),
    )
    parallel: int = field(  # jobs at once (local) / per node and array (slurm)
        default=1, metadata=_cli("Jobs at once (local) / per node and array (slurm).", show_default=True)
    )
    poll_s: float | None = None  # between state checks (default: 1 s local, 5 s slurm)
    extra: dict = field(default_factory=dict)  # more submitit executor parameters (native names)


def parse_slurm_args(items) -> dict:
    """``["KEY=VALUE", ...]`` (``--slurm-arg``) → {KEY: VALUE}, KEY an sbatch long option without dashes."""
    out = {}
    for it in items or ():
        key, sep, value = str(it).partition("=")
        key = key.strip().lstrip("-")
        if not sep or not re.fullmatch(r"[a-z][a-z0-9-]*", key):
            raise InputError(
                f"--slurm-arg expects KEY=VALUE with KEY an sbatch option (e.g. mail-type=END), got {it!r}"
            )
        out[key] = value
    return out


def check_options(opts: BatchOptions) -> None:
    """One clear line for a bad option value."""
    if opts.executor not in ("local", "slurm", "inline"):
        raise InputError(f"--executor must be local, slurm or inline, got {opts.executor!r}")
    if opts.mem is not None and not MEM_RE.match(str(opts.mem)):
        raise InputError(
            f"--mem expects Slurm's syntax (a number with an optional K/M/G/T suffix, e.g. 8G), got {opts.mem!r}"
        )
    if opts.parallel < 1 or (opts.cpus_per_job is not None and opts.cpus_per_job < 1):
        raise InputError("--parallel and --cpus-per-job must be at least 1")
    if opts.timeout_min <= 0 or opts.max_requeue < 0:
        raise InputError("--timeout must be > 0 minutes and --max-requeue >= 0")


def signal_delay_s(timeout_min: float) -> int:
    """Seconds before the time limit that the checkpoint signal comes: a quarter of the limit, 1 to 90 s."""
    return int(min(90, max(1, timeout_min * 60 / 4)))


def node_resources(partition: str | None, run=subprocess.run) -> tuple[int, int] | None:
    """(CPUs, memory MB) of the partition's smallest node from ``sinfo``; None if sinfo does not say."""
    cmd = ["sinfo", "-h", "-o", "%c|%m"] + (["-p", partition] if partition else [])
    try:
        p = run(cmd, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    sizes = []
    for line in (p.stdout or "").splitlines() if p.returncode == 0 else []:
        c, _, m = line.strip().partition("|")
        if c.rstrip("+").isdigit() and m.rstrip("+").isdigit():
            sizes.append((int(c.rstrip("+")), int(m.rstrip("+"))))
    return (min(s[0] for s in sizes), min(s[1] for s in sizes)) if sizes else None


def slurm_parameters(opts: BatchOptions, node: tuple[int, int] | None) -> dict:
    """submitit SlurmExecutor parameters (its native names) for ``opts`` on nodes of ``node`` = (CPUs, MB)."""
    n = max(1, int(opts.parallel))
    cpus = opts.cpus_per_job or (max(1, node[0] // n) if node else 1)
    params = {
        "job_name": "drops",
        "time": max(1, math.ceil(opts.timeout_min)),
        "cpus_per_task": int(cpus),
        "signal_delay_s": signal_delay_s(opts.timeout_min),
        "array_parallelism": n,
        "setup": setup_lines(None),
    }
    if opts.mem:
        params["mem"] = str(opts.mem)
    elif node:
        params["mem"] = f"{max(1, node[1] // n)}M"
    for k in ("partition", "account", "qos", "constraint"):
        if getattr(opts, k):
            params[k] = str(getattr(opts, k))
    if opts.gpus_per_job:
        params["gpus_per_node"] = int(opts.gpus_per_job)
    if opts.slurm_args:
        params["additional_parameters"] = dict(opts.slurm_args)
    params.update(opts.extra)
    return params


def local_parameters(opts: BatchOptions) -> dict:
    """submitit LocalExecutor parameters: the time limit, its signal and the job's thread count."""
    ignored = [k for k in SLURM_ONLY if getattr(opts, k)]
    if ignored:
        log.warning("batch: %s ignored by the local executor", ", ".join("--" + k.replace("_", "-") for k in ignored))
    params = {
        "timeout_min": float(opts.timeout_min),
        "signal_delay_s": signal_delay_s(opts.timeout_min),
        "setup": setup_lines(local_threads(opts.parallel, opts.cpus_per_job)),
    }
    if opts.gpus_per_job:
        params["gpus_per_node"] = int(opts.gpus_per_job)
    params.update(opts.extra)
    return params


def job_thread_count(opts: BatchOptions) -> int | None:
    """The CPU threads each job of ``opts`` will run with (None: the inline executor, in this process). The
    submitting process checks what is cached at this count: it is part of every CPU stage's cache key."""
    if opts.executor == "local":
        return local_threads(opts.parallel, opts.cpus_per_job)
    if opts.executor == "slurm":
        node = None if opts.cpus_per_job else node_resources(opts.partition)
        return int(opts.cpus_per_job or (max(1, node[0] // max(1, int(opts.parallel))) if node else 1))
    return None


def make_executor(opts: BatchOptions, folder: Path):
    """The submitit executor of ``opts.executor`` ("local" or "slurm"), parameters set."""
    import submitit

    if opts.executor == "slurm":
        try:
            ex = submitit.SlurmExecutor(folder=str(folder), max_num_timeout=int(opts.max_requeue))
        except RuntimeError as e:
            raise InputError(f"--executor slurm: {e} (no Slurm client commands on this machine)") from e
        node = node_resources(opts.partition)
        if node is None and not (opts.cpus_per_job and opts.mem):
            log.warning(
                "batch: sinfo gave no node size; jobs ask for %s CPU(s) and Slurm's default memory "
                "(pass --cpus-per-job and --mem)",
                opts.cpus_per_job or 1,
            )
        ex.update_parameters(**slurm_parameters(opts, node))
        return ex
    ex = submitit.LocalExecutor(folder=str(folder), max_num_timeout=int(opts.max_requeue))
    ex.update_parameters(**local_parameters(opts))
    return ex

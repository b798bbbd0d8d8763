"""Job states from Slurm itself: ``sacct`` (accounting), else ``squeue`` and ``scontrol``, so that a job Slurm no
longer knows is reported instead of waited for.

``sacct`` answers for finished jobs (COMPLETED, FAILED, CANCELLED, TIMEOUT, OUT_OF_MEMORY, ...); ``squeue`` gives
the reason a job is pending (``DependencyNeverSatisfied``) and, on a cluster without accounting, the states Slurm
still holds in memory (``MinJobAge``), as does ``scontrol show job``. Ids are submitit's: ``123`` or ``123_4``
(array task).
"""

from __future__ import annotations

import re
import subprocess
from dataclasses import dataclass

TERMINAL = frozenset(
    {
        "COMPLETED",
        "FAILED",
        "CANCELLED",
        "TIMEOUT",
        "OUT_OF_MEMORY",
        "NODE_FAIL",
        "BOOT_FAIL",
        "DEADLINE",
        "PREEMPTED",
        "REVOKED",
    }
)
NEVER_RUNS = "DependencyNeverSatisfied"


@dataclass
class JobState:
    state: str  # Slurm's state word (CANCELLED, not "CANCELLED by 0")
    reason: str | None = None  # squeue's reason (pending jobs)
    source: str = "sacct"  # which command said so

    @property
    def terminal(self) -> bool:
        return self.state in TERMINAL


def normalise(state: str) -> str:
    """``"CANCELLED by 0"`` → ``CANCELLED``, ``"RUNNING+"`` → ``RUNNING``."""
    return (state or "").strip().split(" ")[0].rstrip("+") or "UNKNOWN"


def _task_ids(job_id: str) -> list[str]:
    """``7`` → [7]; ``7_3`` → [7_3]; a pending range ``7_[0-2,5%2]`` → [7_0, 7_1, 7_2, 7_5]."""
    m = re.fullmatch(r"(\d+)_\[([\d,\-]+)(%\d+)?\]", job_id)
    if not m:
        return [job_id]
    out = []
    for part in m.group(2).split(","):
        a, _, b = part.partition("-")
        out += [f"{m.group(1)}_{i}" for i in range(int(a), int(b or a) + 1)]
    return out


def parse_sacct(text: str) -> dict[str, JobState]:
    """``sacct -X -P -n -o JobID,State`` lines → {job id: state} (job steps ``123.batch`` are skipped)."""
    out = {}
    for line in text.splitlines():
        parts = line.strip().split("|")
        if len(parts) < 2 or not parts[0] or "." in parts[0]:
            continue
        for jid in _task_ids(parts[0]):
            out[jid] = JobState(normalise(parts[1]), source="sacct")
    return out


def parse_squeue(text: str) -> dict[str, JobState]:
    """``squeue -h -r --states=all -o %i|%T|%r`` lines → {job id: state with reason}."""
    out = {}
    for line in text.splitlines():
        parts = line.strip().split("|")
        if len(parts) >= 2 and parts[0]:
            reason = parts[2] if len(parts) > 2 and parts[2] not in ("", "None", "(null)") else None
            out[parts[0]] = JobState(normalise(parts[1]), reason, source="squeue")
    return out


def parse_scontrol(text: str) -> JobState | None:
    """One job of ``scontrol -o show job ID`` → its state (None when Slurm does not know the id)."""
    m = re.search(r"\bJobState=(\S+)", text)
    if not m:
        return None
    r = re.search(r"\bReason=(\S+)", text)
    reason = r.group(1) if r and r.group(1) not in ("None", "(null)") else None
    return JobState(normalise(m.group(1)), reason, source="scontrol")


def _run(cmd: list[str]) -> subprocess.CompletedProcess | None:
    try:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return None


class SlurmStates:
    """Asks Slurm for the states of job ids; ``runner`` (for tests) runs a command and returns a CompletedProcess."""

    def __init__(self, runner=_run):
        self.run = runner  # also used to scancel
        self.sacct_error: str | None = None  # why sacct did not answer, when it did not

    def query(self, job_ids: list[str]) -> dict[str, JobState]:
        """{job id: state} for the ids Slurm knows; an id missing from the answer is unknown to Slurm."""
        if not job_ids:
            return {}
        bases = sorted({j.split("_")[0] for j in job_ids})
        states = self._sacct(bases)
        queue = self._squeue(bases)
        for jid, st in queue.items():  # squeue is fresher for live jobs and knows why a job is pending
            if jid not in states or not states[jid].terminal:
                states[jid] = st
            elif st.reason and states[jid].reason is None:
                states[jid].reason = st.reason
        for jid in job_ids:
            if jid not in states:
                p = self.run(["scontrol", "-o", "show", "job", jid])
                st = parse_scontrol(p.stdout) if p is not None and p.returncode == 0 else None
                if st is not None:
                    states[jid] = st
        return {j: states[j] for j in job_ids if j in states}

    def _sacct(self, bases: list[str]) -> dict[str, JobState]:
        p = self.run(["sacct", "-X", "-P", "-n", "-o", "JobID,State", "-j", ",".join(bases)])
        if p is None or p.returncode != 0:
            self.sacct_error = (p.stderr.strip() if p is not None else "") or "sacct not found"
            return {}
        self.sacct_error = None
        return parse_sacct(p.stdout)

    def _squeue(self, bases: list[str]) -> dict[str, JobState]:
        p = self.run(["squeue", "-h", "-r", "--states=all", "-o", "%i|%T|%r", "-j", ",".join(bases)])
        return parse_squeue(p.stdout) if p is not None else {}

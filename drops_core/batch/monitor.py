"""Waiting for a batch's jobs: submit them (Slurm: all at once, a scene's variant jobs ``afterok`` on its
shared-stages job; local: in processes, at most ``--parallel`` at once, a variant after its shared job), then poll
the scheduler until each has finished, reporting every finished job at once (``on_change`` rewrites the results).

A job is finished when Slurm gives a final state (COMPLETED, FAILED, CANCELLED, TIMEOUT, OUT_OF_MEMORY, ...), when
Slurm has not known it for ``vanish_s`` (it vanished: reported, not waited for), or when its dependency can
never be satisfied. ``--max-wait`` bounds the whole wait: what is left then is cancelled and reported unfinished.
"""

from __future__ import annotations

import logging
import time

from drops_core.batch.jobs import BatchJob, new_row
from drops_core.batch.plan import Task
from drops_core.batch.states import NEVER_RUNS, SlurmStates
from drops_core.errors import InputError

log = logging.getLogger("drops")

LOCAL_STATES = {"FINISHED": "COMPLETED", "INTERRUPTED": "CANCELLED", "NO PROCESS AND NO RESULT": "VANISHED"}


def _last_line(text: str | None) -> str:
    lines = [ln.strip() for ln in (text or "").splitlines() if ln.strip()]
    return lines[-1] if lines else ""


def _slurm_note(path) -> str:
    """Slurm's own line in a job's log (``*** JOB 12 ON node CANCELLED AT ... ***``), if there is one."""
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return ""
    notes = [ln.strip() for ln in text.splitlines() if "***" in ln and "DUE TO JOB REQUEUE" not in ln]
    return notes[-1] if notes else ""


def _log_tail(paths) -> str:
    """The last line submitit logged for a job (e.g. that it was requeued, or gave up on a time limit)."""
    try:
        last = _last_line(paths.stdout.read_text(errors="replace"))
    except (OSError, AttributeError):
        return ""
    return f"last log line: {last}" if last else ""


def read_outcome(job, wait_s: float = 10.0, sleep=time.sleep) -> tuple[str, object] | None:
    """submitit's ("success", row) / ("error", traceback) of a finished job, None if it wrote no result."""
    from submitit.core.utils import pickle_load

    path = job.paths.result_pickle
    for _ in range(int(wait_s)):  # a result written just before the job's end may take a moment to show
        if path.exists():
            break
        sleep(1.0)
    if not path.exists():
        return None
    try:
        return pickle_load(path)
    except Exception as e:  # noqa: BLE001 - an unreadable result is a failure to report
        return ("error", f"unreadable result {path}: {e}")


class Monitor:
    """Runs ``tasks`` on the submitit executor ``ex`` and fills ``rows`` (index = task.row) as they finish."""

    def __init__(
        self,
        tasks: list[Task],
        rows: list,
        opts,
        ex,
        on_change,
        states=None,
        clock=time.monotonic,
        sleep=time.sleep,
        vanish_s: float = 90.0,
    ):
        self.tasks, self.rows, self.opts, self.ex, self.on_change = tasks, rows, opts, ex, on_change
        self.slurm = opts.executor == "slurm"
        self.states = states or SlurmStates()
        self.clock, self.sleep, self.vanish_s = clock, sleep, vanish_s
        self.poll_s = opts.poll_s if opts.poll_s is not None else (5.0 if self.slurm else 1.0)
        self.unfinished: list[Task] = []

    # -- submitting ----------------------------------------------------------------------------------------------
    def _submit(self, tasks: list[Task], dependency: str | None = None) -> None:
        if not tasks:
            return
        if self.slurm:
            self.ex.update_parameters(dependency=dependency)
        try:
            jobs = self.ex.map_array(BatchJob(), [t.spec for t in tasks])
        except Exception as e:  # sbatch refused (bad account, qos, partition, ...)
            self.cancel([t for t in self.tasks if t.job is not None and not t.done])
            raise InputError(
                f"{self.opts.executor} refused the batch's jobs: {_last_line(str(e)) or e} "
                "(check --partition, --account, --qos, --constraint, --mem, --slurm-arg)"
            ) from e
        for t, j in zip(tasks, jobs):
            t.job, t.job_id, t.state = j, str(j.job_id), "PENDING"
            if t.row is not None:
                self.rows[t.row].update(
                    job_id=t.job_id,
                    state="submitted",
                    log=str(j.paths.stderr),
                    shared_job=t.after.job_id if t.after else None,
                )
        log.info(
            "batch: submitted %d job(s)%s: %s",
            len(jobs),
            f" ({dependency})" if dependency else "",
            ", ".join(t.job_id for t in tasks),
        )

    def _submit_slurm(self) -> None:
        self._submit([t for t in self.tasks if t.after is None])
        for base in [t for t in self.tasks if t.dependents]:
            self._submit(base.dependents, dependency=f"afterok:{base.job_id}")
        self.ex.update_parameters(dependency=None)

    def _launch_local(self) -> None:
        running = sum(1 for t in self.tasks if t.job is not None and not t.done)
        for t in self.tasks:
            if running >= self.opts.parallel:
                return
            if t.job is None and not t.done and (t.after is None or (t.after.done and t.after.ok)):
                self._submit([t])
                running += 1

    # -- waiting -------------------------------------------------------------------------------------------------
    def run(self) -> None:
        """Submit and wait until every task is finished or ``max_wait_min`` has passed."""
        t0 = self.clock()
        if self.slurm:
            self._submit_slurm()
        self.on_change()
        while not all(t.done for t in self.tasks):
            if not self.slurm:
                self._launch_local()
            self._poll()
            if all(t.done for t in self.tasks):
                break
            if self.opts.max_wait_min is not None and self.clock() - t0 > 60.0 * self.opts.max_wait_min:
                self._give_up()
                break
            self.sleep(self.poll_s)

    def _poll(self) -> None:
        live = [t for t in self.tasks if t.job is not None and not t.done]
        if self.slurm:
            states = self.states.query([t.job_id for t in live])
            for t in live:
                if not t.done:  # a dependent may have been settled by its shared job just before
                    self._check_slurm(t, states.get(t.job_id))
        else:
            for t in live:
                st = t.job.state
                t.state = LOCAL_STATES.get(st, st)
                if st != "RUNNING":
                    self._finish(t)

    def _check_slurm(self, t: Task, st) -> None:
        now = self.clock()
        has_result = t.job.paths.result_pickle.exists()
        if st is None:  # Slurm does not know the job (any more)
            t.first_unknown = now if t.first_unknown is None else t.first_unknown
            if has_result or now - t.first_unknown > self.vanish_s:
                t.state = t.state if has_result else "VANISHED"
                self._finish(t)
            return
        t.first_unknown, t.state = None, st.state
        if st.terminal:
            self._finish(t)
        elif st.state == "PENDING" and st.reason == NEVER_RUNS:
            self.cancel([t])
            self._not_run(t, f"its dependency can never be satisfied (Slurm: {NEVER_RUNS})")
        elif has_result:  # finished, Slurm still winding it down: give it a minute to say so
            t.pickle_seen = now if t.pickle_seen is None else t.pickle_seen
            if now - t.pickle_seen > 60.0:
                self._finish(t)

    # -- finishing -----------------------------------------------------------------------------------------------
    def _finish(self, t: Task) -> None:
        """Record a finished job's row (its own, or one made from the scheduler's state) and its dependents'."""
        outcome = read_outcome(
            t.job, wait_s=10.0 if t.state not in ("VANISHED", "CANCELLED") else 1.0, sleep=self.sleep
        )
        if outcome is not None and outcome[0] == "success":
            row, t.ok = dict(outcome[1]), True
            if t.state in (None, "PENDING", "RUNNING", "COMPLETING", "UNKNOWN"):
                t.state = "COMPLETED"
        else:
            row = self._failed_row(t, outcome)
        row.update(job_id=t.job_id, log=str(t.job.paths.stderr), shared_job=t.after.job_id if t.after else None)
        row["job_state"] = row.get("job_state") or t.state
        t.result = row
        if t.row is not None:
            self.rows[t.row] = row
        done = sum(1 for x in self.tasks if x.done)
        log.log(
            logging.ERROR if row["state"] == "failed" else logging.INFO,
            "batch: [%d/%d] %s: %s (job %s %s)%s",
            done,
            len(self.tasks),
            t.name,
            row["state"],
            t.job_id,
            row["job_state"],
            f": {row['error']}" if row.get("error") else "",
        )
        if not t.ok:
            for d in t.dependents:
                self._not_run(d, f"its shared-stages job {t.job_id} ended {row['job_state']}: {row.get('error')}")
        self.on_change()

    def _failed_row(self, t: Task, outcome) -> dict:
        """The row of a job that returned none: it raised (``outcome`` is its traceback), vanished, or ended in a
        scheduler state (CANCELLED, TIMEOUT, OUT_OF_MEMORY, ...) without a result."""
        where = f"scene '{t.spec['scene']}' (variant {t.spec['variant']})"
        row = new_row(t.spec)
        row["state"] = "failed"
        try:  # the requeues so far are in the spec submitit re-wrote at the last requeue
            row["requeues"] = int(t.job.submission().args[0].get("requeues", 0))
        except Exception:  # noqa: BLE001 - no submission file (fake or vanished job): the count is unknown
            pass
        if outcome is not None:
            row["error"] = f"{where}: job {t.job_id} failed: {_last_line(outcome[1])}"
            row["traceback"] = str(outcome[1])
            t.state = "FAILED" if t.state in (None, "COMPLETED", "RUNNING", "COMPLETING") else t.state
        elif t.state == "VANISHED":
            row["error"] = (
                f"{where}: job {t.job_id} vanished: Slurm (sacct, squeue, scontrol) has no record "
                f"of it for {self.vanish_s:.0f} s and it wrote no result"
                + (f" (sacct: {self.states.sacct_error})" if self.states.sacct_error else "")
            )
        else:
            if not self.slurm and t.state == "COMPLETED":  # the local job's process ended, its task gave none
                t.state = "FAILED"
            note = _slurm_note(t.job.paths.stderr) or _log_tail(t.job.paths)
            row["error"] = f"{where}: job {t.job_id} ended {t.state} without a result" + (f": {note}" if note else "")
        return row

    def _not_run(self, t: Task, why: str) -> None:
        if t.done:
            return
        if t.job is not None:
            self.cancel([t])
        row = self.rows[t.row] if t.row is not None else new_row(t.spec)
        row.update(
            state="failed",
            job_state="NOT_RUN",
            shared_job=t.after.job_id if t.after else None,
            error=f"scene '{t.spec['scene']}' (variant {t.spec['variant']}): not run: {why}",
        )
        if t.after is not None and t.after.job is not None:  # the shared job's log holds the traceback
            row["log"] = str(t.after.job.paths.stderr)
        t.result, t.state = row, "NOT_RUN"
        log.error("batch: %s: %s", t.name, row["error"])

    def _give_up(self) -> None:
        """``--max-wait`` ran out: cancel every job not finished and mark its row unfinished."""
        left = [t for t in self.tasks if not t.done]
        self.cancel([t for t in left if t.job is not None])
        for t in left:
            state = t.state or "NOT_SUBMITTED"
            row = self.rows[t.row] if t.row is not None else new_row(t.spec)
            row.update(
                state="unfinished",
                job_state=state,
                error=(
                    f"scene '{t.spec['scene']}' (variant {t.spec['variant']}): job {t.job_id or '-'} still {state} "
                    f"when --max-wait ({self.opts.max_wait_min:g} min) ran out; cancelled, a re-run resumes it"
                ),
            )
            t.result = row
        self.unfinished = left
        self.on_change()

    def cancel(self, tasks: list[Task]) -> None:
        """Cancel the jobs of ``tasks`` (scancel on Slurm, SIGINT to the local job)."""
        ids = [t.job_id for t in tasks if t.job_id]
        if not ids:
            return
        if self.slurm:
            self.states.run(["scancel", *ids])
        else:
            for t in tasks:
                t.job.cancel(check=False)
        log.warning("batch: cancelled job(s) %s", ", ".join(ids))

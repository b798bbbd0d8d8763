"""The batch results: ``results.parquet`` (bench's columns plus the job's state, id, scheduler state, requeues,
shared-stages job, seconds and log), ``results.md`` (bench's table, one line per job, the failure report) and
``failures.log`` (tracebacks). All three are rewritten atomically (a temporary file renamed into place) after
every job that finishes, so a reader never sees a half-written file and an interrupted batch leaves what it had.
"""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa

from drops_core.suites import RESULT_SCHEMA, results_markdown

BATCH_SCHEMA = pa.schema(
    list(RESULT_SCHEMA)
    + [
        ("state", pa.string()),
        ("job_id", pa.string()),
        ("seconds", pa.float64()),
        ("log", pa.string()),
        ("job_state", pa.string()),
        ("requeues", pa.int32()),
        ("shared_job", pa.string()),
    ]
)
FINAL = ("ok", "cached", "failed")


def batch_markdown(rows: list[dict], suite_name: str) -> str:
    """bench's results table (failures listed there too) plus one line per job."""
    lines = [
        results_markdown(rows, suite_name).rstrip(),
        "",
        "## Jobs",
        "",
        "| scene | variant | state | job state | stages ran | requeues | seconds | job | after | log |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        sec = f"{r['seconds']:.1f}" if r.get("seconds") is not None else "n/a"
        lines.append(
            f"| {r['scene']} | {r['variant']} | {r['state']} | {r.get('job_state') or '-'} | "
            f"{r.get('stages_ran') or 0} | {r.get('requeues') or 0} | {sec} | {r.get('job_id') or '-'} | "
            f"{r.get('shared_job') or '-'} | {r.get('log') or '-'} |"
        )
    failed = sum(r.get("state") == "failed" for r in rows)
    ok = sum(r.get("state") in ("ok", "cached") for r in rows)
    waiting = len(rows) - ok - failed
    tail = f", {waiting} unfinished" if waiting else ""
    lines += ["", f"{len(rows)} job(s): {ok} ok, {failed} failed{tail}", ""]
    return "\n".join(lines)


def write_batch_results(rows: list[dict], out_dir, suite_name: str) -> tuple[Path, Path]:
    """Write (atomically, through the safe publisher: no link followed) results.parquet, results.md and, when a job
    failed, failures.log in ``out_dir``."""
    from drops_core.io import write_table
    from drops_core.io.publish import publish_text, publishing

    out = Path(out_dir)
    pq, md = out / "results.parquet", out / "results.md"
    with publishing(pq, out) as tmp:
        write_table(tmp, {f.name: [r.get(f.name) for r in rows] for f in BATCH_SCHEMA}, BATCH_SCHEMA)
    publish_text(md, batch_markdown(rows, suite_name), out)
    tb = [f"== {r['scene']} / {r['variant']}\n{r['traceback']}" for r in rows if r.get("traceback")]
    if tb:
        publish_text(out / "failures.log", "\n".join(tb), out)
    return pq, md

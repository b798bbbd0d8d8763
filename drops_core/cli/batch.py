"""``drops batch`` / ``bench``: scenes × variants of a suite. ``batch`` is the resumable job runner (submitit:
local subprocesses, Slurm jobs, or inline), ``bench`` the quick in-process table of a suite; both measure a run
the same way (:func:`drops_core.suites.measure_run`), see :mod:`drops_core.suites` for how they differ."""

from __future__ import annotations

import logging
import sys

import click

from drops_core.batch import BatchOptions
from drops_core.cli.common import dataclass_options

log = logging.getLogger("drops")


@click.command("batch")
@click.argument("suite_path", metavar="SUITE.yaml", type=click.Path(dir_okay=False))
@dataclass_options(BatchOptions)
@click.option("--no-skip-cached", is_flag=True, help="Submit every job, even when all its stages are cached.")
@click.option(
    "--out",
    "out_dir",
    default=None,
    type=click.Path(file_okay=False),
    help="Output folder (default outputs/batch/<suite name>/).",
)
def batch_cmd(suite_path, no_skip_cached, out_dir, **options):
    """One job per scene x variant of SUITE.yaml (resumable: cached runs are not resubmitted; per scene, the stages
    no variant changes run once, before the variants); results.parquet + results.md, rewritten as jobs finish,
    with a failure report. Exit 1 if any job failed or was cut off by --max-wait."""
    from drops_core.batch import run_batch_file

    rows, pq, md = run_batch_file(suite_path, options, out_dir, skip_cached=not no_skip_cached)
    click.echo(md.read_text())
    failed = [r for r in rows if r.get("state") == "failed"]
    left = [r for r in rows if r.get("state") == "unfinished"]
    if left:
        click.echo(
            f"drops batch: --max-wait {options['max_wait_min']:g} min ran out with {len(left)} job(s) unfinished "
            f"({', '.join(str(r.get('job_id') or '-') + ' ' + str(r.get('job_state')) for r in left)}): "
            "cancelled; run the same command again to resume them",
            err=True,
        )
    click.echo(f"{len(rows)} job(s), {len(failed)} failed; wrote {pq} and {md}")
    if failed or left:
        sys.exit(1)


@click.command("bench")
@click.argument("suite_path", metavar="SUITE.yaml", type=click.Path(dir_okay=False))
@click.option(
    "--out",
    "out_dir",
    default=None,
    type=click.Path(file_okay=False),
    help="Output folder (default outputs/bench/<suite name>/).",
)
def bench_cmd(suite_path, out_dir):
    """Run scenes x variants of SUITE.yaml (cached runs are reused) and write results.parquet + results.md."""
    from drops_core.suites import run_suite_file

    rows, pq, md = run_suite_file(suite_path, out_dir, log=log)
    click.echo(md.read_text())
    failed = sum(1 for r in rows if r.get("error"))
    click.echo(f"{len(rows)} run(s), {failed} failed; wrote {pq} and {md}")
    if failed:
        sys.exit(1)


COMMANDS = (batch_cmd, bench_cmd)

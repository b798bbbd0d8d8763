"""``drops run`` / ``stage`` / ``status`` / ``params``: the pipeline on one scene, and what it would do."""

from __future__ import annotations

import json
import time

import click

from drops_core.cli.common import WAIT_HELP, close_run_log, make_runner, pipeline_options, setup_logging


@click.command()
@click.argument("seq")
@pipeline_options
@click.option("--until", default=None, metavar="STAGE", help="Stop after this stage (runs what it needs).")
@click.option("--force", multiple=True, metavar="STAGE", help="Re-run this stage even if cached (repeatable).")
@click.option("--wait", is_flag=True, help=WAIT_HELP)
def run(seq, profile, overrides, pipeline_path, until, force, wait):
    """Run the pipeline on SEQ; cached stages are skipped."""
    r = make_runner(seq, profile, overrides, pipeline_path)
    out_dir = r.outputs_dir
    setup_logging(False, out_dir / "run.log")
    t0 = time.time()
    try:
        summary = r.run(until=until, force=tuple(force), wait=wait)
    finally:
        close_run_log()
    ran = {k: v for k, v in summary.items() if not v["cached"]}
    click.echo(
        f"{len(ran)} stage(s) ran, {len(summary) - len(ran)} cached, {time.time() - t0:.1f} s; results in {out_dir}/"
    )
    for k, v in summary.items():
        took = "cached" if v["cached"] else f"{v['seconds']:.1f} s"
        click.echo(f"  {k:<18} {took:>10}  {v['folder']}")


@click.command()
@click.argument("name")
@click.argument("seq", required=False)
@pipeline_options
@click.option("--with-deps", is_flag=True, help="Also run the upstream stages it needs (when not cached).")
@click.option("--wait", is_flag=True, help=WAIT_HELP)
@click.option("--help-params", is_flag=True, help="Print every param of stage NAME (as `drops params NAME`) and exit.")
def stage(name, seq, profile, overrides, pipeline_path, with_deps, wait, help_params):
    """Run one stage NAME on SEQ (re-runs it even if cached)."""
    if help_params:
        _echo_params(name, profile, overrides, pipeline_path)
        return
    if seq is None:
        raise click.UsageError("missing argument SEQ (the scene to run the stage on)")
    r = make_runner(seq, profile, overrides, pipeline_path)
    if with_deps:
        r.run(until=name, force=(name,), wait=wait)
    else:
        r.run(only=name, force=(name,), wait=wait)
    click.echo(f"{name}: {r.artifact(name)}")


def _echo_params(name, profile, overrides, pipeline_path, as_json=False):
    from drops_core.pipeline import load_pipeline
    from drops_core.pipeline.params import MISSING

    cfg = load_pipeline(pipeline_path, profile=profile, overrides=overrides)
    rows = cfg.describe_params(name)
    if as_json:
        click.echo(json.dumps({"stage": name, "profile": profile, "params": rows}, indent=2, default=str))
        return
    spec = cfg.stages[name]
    cls = spec.params_class
    where = f"{cls.__module__}.{cls.__qualname__}" if cls is not None else "pipeline.yaml (no Params dataclass)"
    click.echo(f"{name}: {spec.module}, params defined in {where}; profile {profile}")
    width = max((len(r["name"]) for r in rows), default=4)
    for r in rows:
        shown = f"{r['value']!r}"
        if r["source"] != "default":
            has_default = r["default"] is not MISSING
            shown += f"  ({r['source']}; default {r['default']!r})" if has_default else f"  ({r['source']})"
        click.echo(f"  {r['name']:<{width}}  {shown}")
        if r["help"] or r.get("bounds"):
            shown_bounds = f" [{r['bounds']}]" if r.get("bounds") else ""
            click.echo(f"  {'':<{width}}    {r['help']}{shown_bounds}".rstrip())


@click.command()
@click.argument("name")
@pipeline_options
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
def params(name, profile, overrides, pipeline_path, as_json):
    """Every param of stage NAME: its value for the profile, where it was set (default, pipeline.yaml, profile,
    --set) and one line of meaning."""
    _echo_params(name, profile, overrides, pipeline_path, as_json)


@click.command()
@click.argument("seq")
@pipeline_options
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
@click.option(
    "--verify",
    is_flag=True,
    help="Re-hash cached artifacts and the scene's files; altered artifacts are rebuilt by the next run.",
)
def status(seq, profile, overrides, pipeline_path, as_json, verify):
    """Per stage: cached / stale / missing, why, and its artifact folder."""
    r = make_runner(seq, profile, overrides, pipeline_path, rehash_scene=verify)
    st = r.status(verify=verify)
    providers = {s.stage: r.providers(s.stage) for s in st}
    if as_json:
        rows = [dict(s.as_dict(), providers=providers[s.stage]) for s in st]
        click.echo(json.dumps({"scene": r.scene.name, "profile": profile, "stages": rows}, indent=2))
        return
    click.echo(f"scene '{r.scene.name}' ({r.scene.root}), profile {profile}, store {r.store_root}")
    for s in st:
        extra = (
            f"  [{', '.join(f'{k}={v}' for k, v in s.info.items() if k in ('provider', 'oracle'))}]" if s.info else ""
        )
        click.echo(f"  {s.stage:<18} {s.state:<8} {s.key}{extra}")
        if providers[s.stage]:
            click.echo(f"  {'':<18} providers: {', '.join(providers[s.stage])}")
        if s.folder is not None:
            click.echo(f"  {'':<18} {s.folder}")
        for why in s.reasons:
            click.echo(f"  {'':<18} - {why}")


COMMANDS = (run, stage, params, status)

"""The ``drops`` command line. Every command that takes SEQ accepts a scene name (under $DROPS_SCENES or ./scenes)
or a path to a scene folder. User errors print one clear message and exit 2 (a traceback only with --debug)."""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path

import click

from drops_core.errors import DropsError, SceneValidationError

log = logging.getLogger("drops")


_DEBUG = False


class _Cli(click.Group):
    def invoke(self, ctx):
        debug = _DEBUG or bool(ctx.params.get("debug"))
        try:
            return super().invoke(ctx)
        except SceneValidationError as e:
            if debug:
                raise
            click.echo(str(e), err=True)
            sys.exit(2)
        except DropsError as e:
            if debug:
                raise
            click.echo(f"error: {e}", err=True)
            sys.exit(2)
        except KeyboardInterrupt:
            click.echo("interrupted: the running stage left nothing cached; re-run to resume", err=True)
            sys.exit(130)


def _setup_logging(verbose: bool, log_file: Path | None = None):
    root = logging.getLogger("drops")
    root.setLevel(logging.DEBUG if verbose else logging.INFO)
    if not root.handlers:
        h = logging.StreamHandler(sys.stderr)
        h.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s", "%H:%M:%S"))
        root.addHandler(h)
    if log_file is not None:
        log_file.parent.mkdir(parents=True, exist_ok=True)
        fh = logging.FileHandler(log_file)
        fh.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        root.addHandler(fh)


@click.group(cls=_Cli)
@click.option("--debug", is_flag=True, help="Show tracebacks for errors.")
@click.option("-v", "--verbose", is_flag=True, help="Debug logging.")
def cli(debug, verbose):
    """drops: 4D reconstruction of a moving object from a static pre-scan plus a monocular video."""
    _setup_logging(verbose)


def _pipeline_options(f):
    f = click.option("--pipeline", "pipeline_path", type=click.Path(dir_okay=False), default=None,
                     help="pipeline.yaml to use (default: the project's).")(f)
    f = click.option("--set", "overrides", multiple=True, metavar="STAGE.PARAM=VALUE",
                     help="Override a param (repeatable); values are YAML.")(f)
    f = click.option("--profile", default="cpu", show_default=True, help="Params profile from pipeline.yaml.")(f)
    return f


def _runner(seq, profile, overrides, pipeline_path):
    from drops_core.pipeline import Runner, load_pipeline

    cfg = load_pipeline(pipeline_path, profile=profile, overrides=overrides)
    return Runner(cfg, seq)


@cli.command()
@click.argument("seq")
@_pipeline_options
@click.option("--until", default=None, metavar="STAGE", help="Stop after this stage (runs what it needs).")
@click.option("--force", multiple=True, metavar="STAGE", help="Re-run this stage even if cached (repeatable).")
def run(seq, profile, overrides, pipeline_path, until, force):
    """Run the pipeline on SEQ; cached stages are skipped."""
    from drops_core.pipeline.runner import outputs_root

    r = _runner(seq, profile, overrides, pipeline_path)
    out_dir = outputs_root() / r.scene.name
    _setup_logging(False, out_dir / "run.log")
    t0 = time.time()
    summary = r.run(until=until, force=tuple(force))
    ran = {k: v for k, v in summary.items() if not v["cached"]}
    click.echo(f"{len(ran)} stage(s) ran, {len(summary) - len(ran)} cached, {time.time() - t0:.1f} s; "
               f"results in {out_dir}/")
    for k, v in summary.items():
        took = "cached" if v["cached"] else f"{v['seconds']:.1f} s"
        click.echo(f"  {k:<18} {took:>10}  {v['folder']}")


@cli.command()
@click.argument("name")
@click.argument("seq")
@_pipeline_options
@click.option("--with-deps", is_flag=True, help="Also run the upstream stages it needs (when not cached).")
def stage(name, seq, profile, overrides, pipeline_path, with_deps):
    """Run one stage NAME on SEQ (re-runs it even if cached)."""
    r = _runner(seq, profile, overrides, pipeline_path)
    if with_deps:
        r.run(until=name, force=(name,))
    else:
        r.run(only=name, force=(name,))
    click.echo(f"{name}: {r.artifact(name)}")


@cli.command()
@click.argument("seq")
@_pipeline_options
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
@click.option("--verify", is_flag=True, help="Re-hash cached artifacts; altered ones are rebuilt by the next run.")
def status(seq, profile, overrides, pipeline_path, as_json, verify):
    """Per stage: cached / stale / missing, why, and its artifact folder."""
    r = _runner(seq, profile, overrides, pipeline_path)
    st = r.status(verify=verify)
    if as_json:
        click.echo(json.dumps({"scene": r.scene.name, "profile": profile, "stages": [s.as_dict() for s in st]},
                              indent=2))
        return
    click.echo(f"scene '{r.scene.name}' ({r.scene.root}), profile {profile}, store {r.store.root}")
    for s in st:
        extra = f"  [{', '.join(f'{k}={v}' for k, v in s.info.items() if k in ('provider', 'oracle'))}]" \
            if s.info else ""
        click.echo(f"  {s.stage:<18} {s.state:<8} {s.key}{extra}")
        if s.folder is not None:
            click.echo(f"  {'':<18} {s.folder}")
        for why in s.reasons:
            click.echo(f"  {'':<18} - {why}")


@cli.command()
@click.argument("scene")
def validate(scene):
    """Check a scene folder against scene format v1; lists every problem (exit 2 if any)."""
    from drops_core.errors import SceneValidationError
    from drops_core.scene import resolve_scene
    from drops_core.scene.validate import validate_scene

    root = resolve_scene(scene)
    problems = validate_scene(root)
    if problems:
        raise SceneValidationError(root, problems)
    click.echo(f"{root}: valid scene format v1")


@cli.command()
@click.option("--dry-run", is_flag=True, help="Only list what would be removed.")
def gc(dry_run):
    """Remove artifacts that no profile's last run refers to, and leftovers of interrupted runs."""
    from drops_core.pipeline import ArtifactStore

    removed = ArtifactStore().gc(dry_run=dry_run)
    for p in removed:
        click.echo(("would remove " if dry_run else "removed ") + str(p))
    click.echo(f"{len(removed)} folder(s) {'to remove' if dry_run else 'removed'}")


@cli.group()
def prepare():
    """Write scene-format v1 scenes (the built-in demo, dataset adapters)."""


@prepare.command("demo")
@click.option("--out", type=click.Path(file_okay=False), default=None, help="Scene folder (default scenes/demo).")
@click.option("--res", default=128, show_default=True, help="Image width = height in pixels.")
@click.option("--frames", default=30, show_default=True, help="Video frames.")
@click.option("--background", type=click.Choice(["plain", "textured"]), default="plain", show_default=True)
@click.option("--seed", default=0, show_default=True)
def prepare_demo(out, res, frames, background, seed):
    """Generate the built-in articulated demo scene (pybullet TinyRenderer, CPU)."""
    from drops_core.scene.demo import generate_demo
    from drops_core.scene.format import scenes_root

    name = "demo" if background == "plain" else "demo_textured"
    out = Path(out) if out else scenes_root() / name
    path = generate_demo(out, res=res, frames=frames, seed=seed, background=background)
    click.echo(f"wrote {path}")


# -- evaluation outputs: render / export / bench (issue 7) -----------------------------------------------------------
def _fitted_model_dir(r, seq) -> Path:
    """The cached dmp_fit artifact of runner ``r``, or a clear error telling how to make it."""
    from drops_core.errors import MissingArtifactError

    if "dmp_fit" not in r.config.stages:
        raise MissingArtifactError(f"{r.config.path} has no 'dmp_fit' stage, so there is no fitted model to use")
    if not r.store.is_complete(r.scene.name, "dmp_fit", r.key("dmp_fit")):
        raise MissingArtifactError(f"no fitted model for scene '{r.scene.name}' with the current params/code "
                                   f"(profile {r.config.profile}): run `drops run {seq}` first")
    return r.artifact("dmp_fit")


@cli.command("render")
@click.argument("seq")
@click.option("--cameras", "cameras_path", required=True, type=click.Path(dir_okay=False),
              help="Parquet of scene-format camera rows (frame, fx, fy, cx, cy, w2c, width, height[, split, view]).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output folder.")
@_pipeline_options
def render_cmd(seq, cameras_path, out_dir, profile, overrides, pipeline_path):
    """Render arbitrary cameras with the fitted model of SEQ: <split>_<view:03d>_<frame:04d>.png (RGBA, alpha =
    rendered alpha) and <same>_depth.exr (float32 camera z, metres) per row."""
    from drops_core.dynamic import DynamicModel
    from drops_core.novel_view import read_camera_table, render_camera_rows
    from drops_core.pipeline.runner import resolve_device

    r = _runner(seq, profile, overrides, pipeline_path)
    model = DynamicModel.load(_fitted_model_dir(r, seq), device=resolve_device(r.config.device))
    rows = read_camera_table(cameras_path)
    written = render_camera_rows(model, rows, out_dir)
    click.echo(f"rendered {len(written)} camera(s) into {out_dir}/")


@cli.command("export")
@click.argument("seq")
@click.option("--out", "out_dir", default=None, type=click.Path(file_okay=False),
              help="Output folder (default outputs/<scene name>/).")
@click.option("--per-frame-ply", is_flag=True, default=None, help="Also write frames/frame_<t>.ply.")
@_pipeline_options
def export_cmd(seq, out_dir, per_frame_ply, profile, overrides, pipeline_path):
    """Export the fitted model of SEQ: canonical.ply, trajectories.parquet, orbit.mp4, tracks.png/.mp4,
    metrics.json (from the cached evaluate artifact, if any) and a self-contained report.html."""
    from drops_core.dynamic import DynamicModel
    from drops_core.export import export_all
    from drops_core.pipeline.runner import outputs_root, resolve_device

    r = _runner(seq, profile, overrides, pipeline_path)
    dmp = _fitted_model_dir(r, seq)
    device = resolve_device(r.config.device)
    model = DynamicModel.load(dmp, device=device)
    params = dict(r.config.stages["export"].params) if "export" in r.config.stages else {}
    if per_frame_ply is not None:
        params["per_frame_ply"] = per_frame_ply
    ev = None
    if "evaluate" in r.config.stages and r.store.is_complete(r.scene.name, "evaluate", r.key("evaluate")):
        ev = r.artifact("evaluate")
    else:
        log.warning("no cached evaluate artifact for '%s': the report has no metrics (run `drops run %s`)",
                    r.scene.name, seq)
    out = Path(out_dir) if out_dir else outputs_root() / r.scene.name
    written = export_all(model, r.scene, out, params, eval_dir=ev, dmp_dir=dmp, log=log)
    click.echo(f"wrote {len(written)} file(s) into {out}/ (open {out / 'report.html'})")


@cli.command("bench")
@click.argument("suite_path", metavar="SUITE.yaml", type=click.Path(dir_okay=False))
@click.option("--out", "out_dir", default=None, type=click.Path(file_okay=False),
              help="Output folder (default outputs/bench/<suite name>/).")
def bench_cmd(suite_path, out_dir):
    """Run scenes x variants of SUITE.yaml (cached runs are reused) and write results.parquet + results.md."""
    from drops_core.bench import default_out_dir, load_suite, run_suite, write_results

    suite = load_suite(suite_path)
    rows = run_suite(suite, log=log)
    pq, md = write_results(rows, Path(out_dir) if out_dir else default_out_dir(suite), suite.name)
    click.echo(md.read_text())
    failed = sum(1 for r in rows if r.get("error"))
    click.echo(f"{len(rows)} run(s), {failed} failed; wrote {pq} and {md}")
    if failed:
        sys.exit(1)


def main(argv=None):  # console-script entry point
    """``--debug`` may stand anywhere on the command line."""
    global _DEBUG
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--debug" in argv:
        _DEBUG = True
        argv = [a for a in argv if a != "--debug"]
    cli.main(args=argv, prog_name="drops")


if __name__ == "__main__":
    main()

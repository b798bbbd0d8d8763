"""The ``drops`` command line. Every command that takes SEQ accepts a scene name (under $DROPS_SCENES or ./scenes)
or a path to a scene folder. User errors print one clear message and exit 2 (a traceback only with --debug)."""

from __future__ import annotations

import errno
import json
import logging
import sys
import time
from pathlib import Path

import click

from drops_core.errors import DropsError, SceneValidationError
from drops_core.viewer.scene import SceneOptions
from drops_core.viewer.server import DEFAULT_HOST, DEFAULT_PORT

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
        except OSError as e:  # a full or read-only disk that no layer below named: still one line, exit 2
            from drops_core.io.checked import is_disk_full, os_write_error

            if debug or not (is_disk_full(e) or e.errno == errno.EROFS):
                raise
            click.echo(
                f"error: {os_write_error(e.filename or 'a file', e, 'DROPS_ARTIFACTS / DROPS_OUTPUTS')}", err=True
            )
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
        from drops_core.pipeline.runlog import RunLogHandler
        from drops_core.pipeline.runner import outputs_root

        _close_run_log()  # one run.log at a time
        fh = RunLogHandler(log_file, outputs_root())
        fh.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        root.addHandler(fh)


def _close_run_log():
    """Detach and close the run.log handler of the last `drops run` in this process (if any)."""
    from drops_core.pipeline.runlog import RunLogHandler

    root = logging.getLogger("drops")
    for h in [h for h in root.handlers if isinstance(h, RunLogHandler)]:
        root.removeHandler(h)
        h.close()


@click.group(cls=_Cli)
@click.option("--debug", is_flag=True, help="Show tracebacks for errors.")
@click.option("-v", "--verbose", is_flag=True, help="Debug logging.")
def cli(debug, verbose):
    """drops: 4D reconstruction of a moving object from a static pre-scan plus a monocular video."""
    _setup_logging(verbose)


def _pipeline_options(f):
    f = click.option(
        "--pipeline",
        "pipeline_path",
        type=click.Path(dir_okay=False),
        default=None,
        help="pipeline.yaml to use (default: the project's).",
    )(f)
    f = click.option(
        "--set",
        "overrides",
        multiple=True,
        metavar="STAGE.PARAM=VALUE",
        help="Override a param (repeatable); values are YAML.",
    )(f)
    f = click.option("--profile", default="cpu", show_default=True, help="Params profile from pipeline.yaml.")(f)
    return f


def _runner(seq, profile, overrides, pipeline_path, rehash_scene=False):
    from drops_core.pipeline import Runner, load_pipeline

    cfg = load_pipeline(pipeline_path, profile=profile, overrides=overrides)
    return Runner(cfg, seq, rehash_scene=rehash_scene)


def _providers(module: str) -> list[str]:
    """The names in the stage module's provider registry (``PROVIDERS``); [] for a stage without one."""
    import importlib

    registry = getattr(importlib.import_module(module), "PROVIDERS", None)
    return registry.names() if registry is not None else []


_WAIT_HELP = "When another run holds this scene's store lock, wait for it instead of refusing."


@cli.command()
@click.argument("seq")
@_pipeline_options
@click.option("--until", default=None, metavar="STAGE", help="Stop after this stage (runs what it needs).")
@click.option("--force", multiple=True, metavar="STAGE", help="Re-run this stage even if cached (repeatable).")
@click.option("--wait", is_flag=True, help=_WAIT_HELP)
def run(seq, profile, overrides, pipeline_path, until, force, wait):
    """Run the pipeline on SEQ; cached stages are skipped."""
    from drops_core.pipeline.runner import outputs_root

    r = _runner(seq, profile, overrides, pipeline_path)
    out_dir = outputs_root() / r.scene.name
    _setup_logging(False, out_dir / "run.log")
    t0 = time.time()
    try:
        summary = r.run(until=until, force=tuple(force), wait=wait)
    finally:
        _close_run_log()
    ran = {k: v for k, v in summary.items() if not v["cached"]}
    click.echo(
        f"{len(ran)} stage(s) ran, {len(summary) - len(ran)} cached, {time.time() - t0:.1f} s; results in {out_dir}/"
    )
    for k, v in summary.items():
        took = "cached" if v["cached"] else f"{v['seconds']:.1f} s"
        click.echo(f"  {k:<18} {took:>10}  {v['folder']}")


@cli.command()
@click.argument("name")
@click.argument("seq", required=False)
@_pipeline_options
@click.option("--with-deps", is_flag=True, help="Also run the upstream stages it needs (when not cached).")
@click.option("--wait", is_flag=True, help=_WAIT_HELP)
@click.option("--help-params", is_flag=True, help="Print every param of stage NAME (as `drops params NAME`) and exit.")
def stage(name, seq, profile, overrides, pipeline_path, with_deps, wait, help_params):
    """Run one stage NAME on SEQ (re-runs it even if cached)."""
    if help_params:
        _echo_params(name, profile, overrides, pipeline_path)
        return
    if seq is None:
        raise click.UsageError("missing argument SEQ (the scene to run the stage on)")
    r = _runner(seq, profile, overrides, pipeline_path)
    if with_deps:
        r.run(until=name, force=(name,), wait=wait)
    else:
        r.run(only=name, force=(name,), wait=wait)
    click.echo(f"{name}: {r.artifact(name)}")


def _echo_params(name, profile, overrides, pipeline_path, as_json=False):
    from drops_core.pipeline import load_pipeline
    from drops_core.pipeline.params import MISSING, describe

    cfg = load_pipeline(pipeline_path, profile=profile, overrides=overrides)
    if name not in cfg.stages:
        raise DropsError(f"unknown stage '{name}' (known: {', '.join(cfg.stages)})")
    spec = cfg.stages[name]
    if spec.params_class is None:
        rows = [
            {"name": k, "value": v, "default": v, "source": "pipeline.yaml", "type": type(v).__name__, "help": ""}
            for k, v in spec.params.items()
        ]
    else:
        rows = describe(spec.params_class, spec.params, spec.param_sources)
    if as_json:
        click.echo(json.dumps({"stage": name, "profile": profile, "params": rows}, indent=2, default=str))
        return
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


@cli.command()
@click.argument("name")
@_pipeline_options
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
def params(name, profile, overrides, pipeline_path, as_json):
    """Every param of stage NAME: its value for the profile, where it was set (default, pipeline.yaml, profile,
    --set) and one line of meaning."""
    _echo_params(name, profile, overrides, pipeline_path, as_json)


@cli.command()
@click.argument("seq")
@_pipeline_options
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
@click.option(
    "--verify",
    is_flag=True,
    help="Re-hash cached artifacts and the scene's files; altered artifacts are rebuilt by the next run.",
)
def status(seq, profile, overrides, pipeline_path, as_json, verify):
    """Per stage: cached / stale / missing, why, and its artifact folder."""
    r = _runner(seq, profile, overrides, pipeline_path, rehash_scene=verify)
    st = r.status(verify=verify)
    providers = {s.stage: _providers(r.config.stages[s.stage].module) for s in st}
    if as_json:
        rows = [dict(s.as_dict(), providers=providers[s.stage]) for s in st]
        click.echo(json.dumps({"scene": r.scene.name, "profile": profile, "stages": rows}, indent=2))
        return
    click.echo(f"scene '{r.scene.name}' ({r.scene.root}), profile {profile}, store {r.store.root}")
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
    """Remove artifacts that the last run of no profile used (built or cached), and leftovers of interrupted runs;
    scenes a live run holds are skipped."""
    from drops_core.pipeline import ArtifactStore

    report = ArtifactStore().gc(dry_run=dry_run)
    for p in report.removed:
        click.echo(("would remove " if dry_run else "removed ") + str(p))
    for held in report.skipped:
        click.echo(f"skipped: {held}")
    click.echo(f"{len(report.removed)} folder(s) {'to remove' if dry_run else 'removed'}")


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


# -- evaluation outputs: render / export / bench --------------------------------------------------------------------
def _fitted_model_dir(r, seq) -> Path:
    """The cached dmp_fit artifact of runner ``r``, or a clear error telling how to make it."""
    from drops_core.errors import MissingArtifactError

    if "dmp_fit" not in r.config.stages:
        raise MissingArtifactError(f"{r.config.path} has no 'dmp_fit' stage, so there is no fitted model to use")
    if not r.store.is_complete(r.scene.name, "dmp_fit", r.key("dmp_fit")):
        raise MissingArtifactError(
            f"no fitted model for scene '{r.scene.name}' with the current params/code "
            f"(profile {r.config.profile}): run `drops run {seq}` first"
        )
    return r.artifact("dmp_fit")


@cli.command("render")
@click.argument("seq")
@click.option(
    "--cameras",
    "cameras_path",
    required=True,
    type=click.Path(dir_okay=False),
    help="Parquet of scene-format camera rows (frame, fx, fy, cx, cy, w2c, width, height[, split, view]).",
)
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
@click.option(
    "--out",
    "out_dir",
    default=None,
    type=click.Path(file_okay=False),
    help="Output folder (default outputs/<scene name>/).",
)
@click.option(
    "--per-frame-ply/--no-per-frame-ply",
    default=None,
    help="Write frames/frame_<t>.ply (default: export.per_frame_ply, auto = up to a size limit).",
)
@click.option("--wait", is_flag=True, help=_WAIT_HELP)
@_pipeline_options
def export_cmd(seq, out_dir, per_frame_ply, wait, profile, overrides, pipeline_path):
    """Export the fitted model of SEQ: canonical.ply, trajectories.parquet, orbit.mp4, tracks.png/.mp4,
    metrics.json (from the cached evaluate artifact, if any) and a self-contained report.html, with the pipeline's
    export params (--set export.PARAM=VALUE). Holds the scene's store lock (as a run does); the files are written
    to a staging folder and published into the output folder one by one, atomically, through no link."""
    from drops_core.io.publish import staged
    from drops_core.pipeline.runner import outputs_root

    r = _runner(seq, profile, overrides, pipeline_path)
    out = Path(out_dir) if out_dir else outputs_root() / r.scene.name
    with r.store.lock(r.scene.name, what="export").acquire(wait=wait):
        with staged(out, out if out_dir else outputs_root()) as tmp:
            written = _export_into(r, seq, tmp, per_frame_ply)
    click.echo(f"wrote {len(written)} file(s) into {out}/ (open {out / 'report.html'})")


def _export_into(r, seq, out: Path, per_frame_ply) -> list[Path]:
    """export_all of runner ``r``'s fitted model into ``out`` with the pipeline's export params."""
    import dataclasses

    from drops_core.dynamic import DynamicModel
    from drops_core.export import export_all
    from drops_core.pipeline.config import stage_config
    from drops_core.pipeline.runner import resolve_device

    dmp = _fitted_model_dir(r, seq)
    model = DynamicModel.load(dmp, device=resolve_device(r.config.device))
    # the pipeline's export params (profile and --set applied); a pipeline without an export stage: the project's
    spec = r.config.stages.get("export")
    cfg = spec.typed_params() if spec is not None and spec.params_class is not None else stage_config("export")
    if per_frame_ply is not None:
        cfg = dataclasses.replace(cfg, per_frame_ply=per_frame_ply)
    ev = None
    if "evaluate" in r.config.stages and r.store.is_complete(r.scene.name, "evaluate", r.key("evaluate")):
        ev = r.artifact("evaluate")
    else:
        log.warning(
            "no cached evaluate artifact for '%s': the report has no metrics (run `drops run %s`)", r.scene.name, seq
        )
    return export_all(model, r.scene, out, cfg, eval_dir=ev, dmp_dir=dmp, log=log)


@cli.command("view")
@click.argument("seq")
@click.option("--port", default=DEFAULT_PORT, show_default=True, help="Port of the web viewer.")
@click.option("--host", default=DEFAULT_HOST, show_default=True, help="Address to listen on (0.0.0.0: all).")
@click.option(
    "--tracks",
    "num_tracks",
    default=SceneOptions.num_tracks,
    show_default=True,
    help="Fitted 3D tracks shown at first.",
)
@click.option("--tail", default=SceneOptions.tail, show_default=True, help="Track tail length in frames at first.")
@click.option("--paused", is_flag=True, help="Start paused at frame 0 (default: playing).")
def view_cmd(seq, port, host, num_tracks, tail, paused):
    """Interactive 4D viewer of SEQ's results in the browser (viser): SEQ is a scene name, a scene folder or a
    results folder (outputs/<scene>/, also one copied from another machine). Reads canonical.ply,
    trajectories.parquet and, if there, cameras.parquet, scene_info.json, gt_tracks.parquet."""
    from drops_core.viewer.data import load_results, resolve_results
    from drops_core.viewer.server import serve

    data = load_results(resolve_results(seq), seq)
    serve(data, host, port, SceneOptions(num_tracks=num_tracks, tail=tail), play=not paused, echo=click.echo)


@cli.command("bench")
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
    from drops_core.suites import default_out_dir, load_suite, run_suite, write_results

    suite = load_suite(suite_path)
    rows = run_suite(suite, log=log)
    pq, md = write_results(rows, Path(out_dir) if out_dir else default_out_dir(suite), suite.name)
    click.echo(md.read_text())
    failed = sum(1 for r in rows if r.get("error"))
    click.echo(f"{len(rows)} run(s), {failed} failed; wrote {pq} and {md}")
    if failed:
        sys.exit(1)


# -- dataset adapters and batch runs --------------------------------------------------------------------------------
def _out_or_default(out, src) -> Path:
    from drops_core.scene.format import scenes_root

    return Path(out) if out else scenes_root() / Path(src).stem


@prepare.command("panoptic")
@click.argument("src", type=click.Path(exists=True, file_okay=False))
@click.option(
    "--video-cam", required=True, help="Camera id of the monocular video (e.g. 0); the others are test views."
)
@click.option("--frames", default=None, metavar="A:B", help="Frame range (B exclusive; default all).")
@click.option(
    "--tapvid3d",
    type=click.Path(exists=True, dir_okay=False),
    default=None,
    help="TAP-Vid-3D .npz of the video camera → gt_tracks.parquet (world coordinates).",
)
@click.option("--fps", default=30.0, show_default=True)
@click.option("--out", type=click.Path(file_okay=False), default=None, help="Scene folder (default scenes/<SRC name>).")
def prepare_panoptic_cmd(src, video_cam, frames, tapvid3d, fps, out):
    """Panoptic Studio sequence SRC in the Dynamic3DGaussians layout (train_meta.json, ims/, seg/)."""
    from drops_core.datasets.panoptic import prepare_panoptic

    path = prepare_panoptic(src, _out_or_default(out, src), video_cam, frames=frames, tapvid3d=tapvid3d, fps=fps)
    click.echo(f"wrote {path}")


@prepare.command("meshseq")
@click.argument("src", type=click.Path(exists=True, file_okay=False))
@click.option("--res", default=256, show_default=True, help="Image width = height in pixels.")
@click.option("--prescan-views", default=150, show_default=True, help="Fibonacci-sphere pre-scan cameras.")
@click.option("--frames", default=None, metavar="A:B", help="Mesh range (B exclusive; default all).")
@click.option("--fps", default=30.0, show_default=True)
@click.option(
    "--up",
    type=click.Choice(["x", "y", "z"]),
    default="z",
    show_default=True,
    help="Up axis of the meshes (Truebones/GLB exports are usually y).",
)
@click.option("--fov", "fov_deg", default=40.0, show_default=True, help="Field of view in degrees.")
@click.option("--max-tracks", default=10000, show_default=True, help="GT tracks: at most this many vertices.")
@click.option("--seed", default=0, show_default=True)
@click.option("--out", type=click.Path(file_okay=False), default=None, help="Scene folder (default scenes/<SRC name>).")
def prepare_meshseq_cmd(src, res, prescan_views, frames, fps, up, fov_deg, max_tracks, seed, out):
    """Per-frame meshes in SRC (OBJ/PLY/GLB, constant topology) rendered with the paper's camera protocol."""
    from drops_core.datasets.meshseq import prepare_meshseq

    path = prepare_meshseq(
        src,
        _out_or_default(out, src),
        res=res,
        prescan_views=prescan_views,
        frames=frames,
        fps=fps,
        up=up,
        fov_deg=fov_deg,
        max_tracks=max_tracks,
        seed=seed,
        progress=True,
    )
    click.echo(f"wrote {path}")


@prepare.command("urdf")
@click.argument("urdf", type=click.Path(exists=True, dir_okay=False))
@click.option(
    "--motion",
    required=True,
    type=click.Path(exists=True, dir_okay=False),
    help="YAML/JSON motion spec: joints: {name: {amplitude, period, phase} | {keyframes: [[t, v], ...]}}.",
)
@click.option("--res", default=256, show_default=True)
@click.option("--prescan-views", default=150, show_default=True)
@click.option("--frames", type=int, default=None, help="Frames (default: the motion spec's, else 60).")
@click.option("--fps", type=float, default=None, help="Frame rate (default: the motion spec's, else 30).")
@click.option("--num-tracks", default=2000, show_default=True, help="GT tracks: link surface samples.")
@click.option("--fov", "fov_deg", default=40.0, show_default=True)
@click.option("--seed", default=0, show_default=True)
@click.option(
    "--out", type=click.Path(file_okay=False), default=None, help="Scene folder (default scenes/<URDF stem>)."
)
def prepare_urdf_cmd(urdf, motion, res, prescan_views, frames, fps, num_tracks, fov_deg, seed, out):
    """Articulated URDF posed over time by a motion spec, rendered with the paper's camera protocol."""
    from drops_core.datasets.urdf import prepare_urdf

    path = prepare_urdf(
        urdf,
        motion,
        _out_or_default(out, urdf),
        res=res,
        prescan_views=prescan_views,
        frames=frames,
        fps=fps,
        num_tracks=num_tracks,
        fov_deg=fov_deg,
        seed=seed,
        progress=True,
    )
    click.echo(f"wrote {path}")


def _box(value):
    if value is None:
        return None
    try:
        box = tuple(float(v) for v in value.split(","))
    except ValueError:
        box = ()
    if len(box) != 4:
        raise click.BadParameter(f"expected x0,y0,x1,y1 pixels, got {value!r}")
    return box


@prepare.command("video")
@click.argument("video", type=click.Path(exists=True))
@click.option(
    "--prescan",
    type=click.Path(exists=True, file_okay=False),
    default=None,
    help="Folder of walk-around images of the static object.",
)
@click.option("--split-frame", type=int, default=None, help="Or: the first N frames of VIDEO are the walk-around.")
@click.option("--focal", type=float, default=None, help="Focal length in pixels (default: a guess, 1.2·max(W, H)).")
@click.option(
    "--mask",
    type=click.Path(exists=True, dir_okay=False),
    default=None,
    help="Object mask of the first video frame (PNG, >127 = object).",
)
@click.option("--box", default=None, metavar="X0,Y0,X1,Y1", help="Or: object box in the first video frame.")
@click.option("--every", default=1, show_default=True, help="Keep every N-th video frame.")
@click.option("--fps", type=float, default=None, help="Frame rate (default: the video's, else 30).")
@click.option("--scale", type=float, default=None, help="Metres per SfM unit (default: unknown similarity).")
@click.option("--upsample", default=1, show_default=True, help="SfM image upsampling (helps small images).")
@click.option("--threads", default=2, show_default=True)
@click.option(
    "--out", type=click.Path(file_okay=False), default=None, help="Scene folder (default scenes/<VIDEO stem>)."
)
def prepare_video_cmd(video, prescan, split_frame, focal, mask, box, every, fps, scale, upsample, threads, out):
    """A casual capture: walk around the static object, then film it moving (COLMAP cameras, CPU masks)."""
    from drops_core.datasets.video import prepare_video

    path = prepare_video(
        video,
        _out_or_default(out, video),
        prescan=prescan,
        split_frame=split_frame,
        focal=focal,
        mask=mask,
        box=_box(box),
        every=every,
        fps=fps,
        scale=scale,
        threads=threads,
        upsample=upsample,
    )
    click.echo(f"wrote {path}")


@cli.command("batch")
@click.argument("suite_path", metavar="SUITE.yaml", type=click.Path(dir_okay=False))
@click.option(
    "--executor",
    type=click.Choice(["local", "slurm", "inline"]),
    default="local",
    show_default=True,
    help="local: one subprocess per job (submitit); slurm: Slurm jobs; inline: in this process.",
)
@click.option("--partition", default=None, help="Slurm partition.")
@click.option("--gpus-per-job", default=0, show_default=True)
@click.option(
    "--cpus-per-job",
    type=int,
    default=None,
    help="CPUs (threads) per job [default: a node's CPUs / --parallel (slurm), cores / --parallel (local)].",
)
@click.option("--mem", default=None, help="Slurm memory per job, e.g. 8G [default: a node's memory / --parallel].")
@click.option("--account", default=None, help="Slurm account.")
@click.option("--qos", default=None, help="Slurm quality of service.")
@click.option("--constraint", default=None, help="Slurm node features (sbatch --constraint).")
@click.option(
    "--slurm-arg",
    "slurm_args",
    multiple=True,
    metavar="KEY=VALUE",
    help="Any other sbatch option (repeatable), e.g. --slurm-arg mail-type=END.",
)
@click.option(
    "--timeout",
    "timeout_min",
    type=float,
    default=60,
    show_default=True,
    help="Per-job time limit in minutes (a job is requeued from its checkpoint when it runs out).",
)
@click.option(
    "--max-requeue", default=3, show_default=True, help="Requeues per job after the time-limit / preemption signal."
)
@click.option(
    "--max-wait",
    "max_wait_min",
    type=float,
    default=None,
    help="Stop waiting after this many minutes: cancel what is left and report it unfinished.",
)
@click.option("--parallel", default=1, show_default=True, help="Jobs at once (local) / per node and array (slurm).")
@click.option("--no-skip-cached", is_flag=True, help="Submit every job, even when all its stages are cached.")
@click.option(
    "--out",
    "out_dir",
    default=None,
    type=click.Path(file_okay=False),
    help="Output folder (default outputs/batch/<suite name>/).",
)
def batch_cmd(
    suite_path,
    executor,
    partition,
    gpus_per_job,
    cpus_per_job,
    mem,
    account,
    qos,
    constraint,
    slurm_args,
    timeout_min,
    max_requeue,
    max_wait_min,
    parallel,
    no_skip_cached,
    out_dir,
):
    """One job per scene x variant of SUITE.yaml (resumable: cached runs are not resubmitted; per scene, the stages
    no variant changes run once, before the variants); results.parquet + results.md, rewritten as jobs finish,
    with a failure report. Exit 1 if any job failed or was cut off by --max-wait."""
    from drops_core.batch import BatchOptions, load_batch_suite, parse_slurm_args, run_batch
    from drops_core.pipeline.runner import outputs_root

    suite = load_batch_suite(suite_path)
    out = Path(out_dir) if out_dir else outputs_root() / "batch" / suite.name
    opts = BatchOptions(
        executor=executor,
        partition=partition,
        gpus_per_job=gpus_per_job,
        cpus_per_job=cpus_per_job,
        mem=mem,
        account=account,
        qos=qos,
        constraint=constraint,
        slurm_args=parse_slurm_args(slurm_args),
        timeout_min=timeout_min,
        max_requeue=max_requeue,
        max_wait_min=max_wait_min,
        parallel=parallel,
    )
    rows = run_batch(suite, opts, out, skip_cached=not no_skip_cached)
    pq, md = out / "results.parquet", out / "results.md"
    click.echo(md.read_text())
    failed = [r for r in rows if r.get("state") == "failed"]
    left = [r for r in rows if r.get("state") == "unfinished"]
    if left:
        click.echo(
            f"drops batch: --max-wait {max_wait_min:g} min ran out with {len(left)} job(s) unfinished "
            f"({', '.join(str(r.get('job_id') or '-') + ' ' + str(r.get('job_state')) for r in left)}): "
            "cancelled; run the same command again to resume them",
            err=True,
        )
    click.echo(f"{len(rows)} job(s), {len(failed)} failed; wrote {pq} and {md}")
    if failed or left:
        sys.exit(1)


# -- in-the-wild pre-scan from a mesh -------------------------------------------------------------------------------
@prepare.command("mesh-prescan")
@click.argument("mesh", type=click.Path(exists=True, dir_okay=False))
@click.argument("video_scene")
@click.option(
    "--out",
    type=click.Path(file_okay=False),
    default=None,
    help="New scene folder (default <VIDEO_SCENE>_meshprescan beside it; the input is never modified).",
)
@click.option("--views", default=64, show_default=True, help="Pre-scan views of the aligned mesh (>= 60).")
@click.option("--candidates", default=96, show_default=True, help="Candidate renders for view selection.")
@click.option("--hemisphere", is_flag=True, help="Candidates only above the mesh's --mesh-up axis.")
@click.option(
    "--mesh-up",
    type=click.Choice(["x", "y", "z"]),
    default="z",
    show_default=True,
    help="The mesh's up axis (used with --hemisphere).",
)
@click.option(
    "--score",
    "score_by",
    type=click.Choice(["pnp", "fundamental"]),
    default="pnp",
    show_default=True,
    help="Candidate score: PnP-RANSAC or fundamental-matrix RANSAC inliers of the SIFT matches.",
)
@click.option("--matcher", type=click.Choice(["sift", "mast3r"]), default="sift", show_default=True)
@click.option(
    "--mast3r-checkpoint",
    type=click.Path(dir_okay=False),
    default=None,
    help="Local MASt3R checkpoint (with --matcher mast3r).",
)
@click.option("--rounds", default=5, show_default=True, help="Max re-render-and-rematch refinement rounds.")
@click.option(
    "--scale",
    type=float,
    default=None,
    help="Mesh units -> metres; required when the video has no depth (else measured from depth).",
)
@click.option("--min-inliers", default=30, show_default=True, help="Fail below this many PnP inliers.")
@click.option("--max-reproj-px", default=1.5, show_default=True, help="Fail above this RMS reprojection error.")
@click.option(
    "--up",
    type=click.Choice(["camera", "x", "y", "z"]),
    default="camera",
    show_default=True,
    help="Up axis of the pre-scan sphere: frame 0's image-up, or a world axis.",
)
def prepare_mesh_prescan_cmd(
    mesh,
    video_scene,
    out,
    views,
    candidates,
    hemisphere,
    mesh_up,
    score_by,
    matcher,
    mast3r_checkpoint,
    rounds,
    scale,
    min_inliers,
    max_reproj_px,
    up,
):
    """Align MESH (no pre-scan captured: a generated / scanned / CAD mesh) to frame 0 of VIDEO_SCENE and write a
    new scene whose pre-scan is rendered from the aligned mesh, with alignment_report.json."""
    from drops_core.inthewild.align import AlignConfig
    from drops_core.inthewild.prescan import prepare_mesh_prescan

    cfg = AlignConfig(
        candidates=candidates,
        hemisphere=hemisphere,
        up=tuple(float(a == mesh_up) for a in "xyz"),
        score_by=score_by,
        rounds=rounds,
        min_inliers=min_inliers,
        max_reproj_px=max_reproj_px,
        scale=scale,
    )
    path, al = prepare_mesh_prescan(
        mesh,
        video_scene,
        out,
        views=views,
        matcher=matcher,
        checkpoint=mast3r_checkpoint,
        cfg=cfg,
        up=up,
        log=click.echo,
    )
    r = al.report
    click.echo(
        f"wrote {path}: {r['inliers']} inliers, {r['reprojection_rms_px']:.3f} px RMS, scale {al.s:.4f}, "
        f"mask IoU {r['mask_iou']}; report {path / 'alignment_report.json'}"
    )


# -- your own reconstruction: COLMAP / nerfstudio pre-scans --------------------------------------------------------
def _posed_options(f):
    """Options shared by `prepare colmap` and `prepare nerfstudio`."""
    opts = [
        click.option(
            "--video",
            required=True,
            type=click.Path(exists=True),
            help="Video file or folder of frames of the object moving.",
        ),
        click.option(
            "--masks",
            "masks_dir",
            type=click.Path(exists=True, file_okay=False),
            default=None,
            help="Folder of object masks, <image name>.png for every pre-scan image and video frame "
            "(a video file's frames are 00000, 00001, ...).",
        ),
        click.option(
            "--mask",
            type=click.Path(exists=True, dir_okay=False),
            default=None,
            help="Or: object mask of the first video frame (propagated through the video).",
        ),
        click.option("--box", default=None, metavar="X0,Y0,X1,Y1", help="Or: object box in the first video frame."),
        click.option(
            "--focal",
            type=float,
            default=None,
            help="Video focal length in pixels (default: the model's camera of the video's size).",
        ),
        click.option("--scale", type=float, default=None, help="Metres per model unit (default: unknown)."),
        click.option("--fps", type=float, default=None, help="Frame rate (default: the video's, else 30)."),
        click.option(
            "--min-inliers", default=15, show_default=True, help="2D-3D inliers a video frame needs to register."
        ),
        click.option("--upsample", default=1, show_default=True, help="Feature upsampling (helps small images)."),
        click.option("--threads", default=2, show_default=True),
        click.option(
            "--out", type=click.Path(file_okay=False), default=None, help="Scene folder (default scenes/<video name>)."
        ),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def _posed_kwargs(masks_dir, mask, box, focal, scale, fps, min_inliers, upsample, threads) -> dict:
    return dict(
        masks_dir=masks_dir,
        mask=mask,
        box=_box(box),
        focal=focal,
        scale=scale,
        fps=fps,
        min_inliers=min_inliers,
        upsample=upsample,
        threads=threads,
    )


@prepare.command("colmap")
@click.argument("sparse_dir", type=click.Path(exists=True, file_okay=False))
@click.argument("images_dir", type=click.Path(exists=True, file_okay=False))
@_posed_options
def prepare_colmap_cmd(sparse_dir, images_dir, video, out, **kw):
    """A COLMAP model of the walk-around (SPARSE_DIR: cameras/images/points3D .bin or .txt; IMAGES_DIR: its
    images) as the pre-scan, the video registered into it (pycolmap, intrinsics fixed)."""
    from drops_core.datasets.colmap import prepare_colmap

    path = prepare_colmap(sparse_dir, images_dir, video, _out_or_default(out, video), **_posed_kwargs(**kw))
    click.echo(f"wrote {path}")


@prepare.command("nerfstudio")
@click.argument("transforms", type=click.Path(exists=True, dir_okay=False))
@_posed_options
def prepare_nerfstudio_cmd(transforms, video, out, **kw):
    """A nerfstudio / instant-ngp TRANSFORMS.json of the walk-around as the pre-scan, the video registered into it
    (pycolmap, intrinsics fixed)."""
    from drops_core.datasets.nerfstudio import prepare_nerfstudio

    path = prepare_nerfstudio(transforms, video, _out_or_default(out, video), **_posed_kwargs(**kw))
    click.echo(f"wrote {path}")


def main(argv=None):  # console-script entry point
    """``--debug`` may stand anywhere on the command line. An interrupted command always ends (the watchdog of
    :mod:`drops_core.pipeline.watchdog`), so it never keeps a scene lock."""
    global _DEBUG
    try:
        from drops_core.pipeline import watchdog  # imports the pipeline package: Ctrl-C may land here too

        watchdog.install()
        argv = list(sys.argv[1:] if argv is None else argv)
        if "--debug" in argv:
            _DEBUG = True
            argv = [a for a in argv if a != "--debug"]
        cli.main(args=argv, prog_name="drops")
    except KeyboardInterrupt:
        if _DEBUG:
            raise
        print("drops: interrupted", file=sys.stderr)
        sys.exit(130)


if __name__ == "__main__":
    main()

"""``drops render`` / ``export`` / ``view``: what a scene's fitted model gives (renders of any camera, the exported
files and report, the interactive viewer)."""

from __future__ import annotations

import click

from drops_core.cli.common import WAIT_HELP, make_runner, pipeline_options
from drops_core.viewer.scene import SceneOptions
from drops_core.viewer.server import DEFAULT_HOST, DEFAULT_PORT


@click.command("render")
@click.argument("seq")
@click.option(
    "--cameras",
    "cameras_path",
    required=True,
    type=click.Path(dir_okay=False),
    help="Parquet of scene-format camera rows (frame, fx, fy, cx, cy, w2c, width, height[, split, view]).",
)
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output folder.")
@pipeline_options
def render_cmd(seq, cameras_path, out_dir, profile, overrides, pipeline_path):
    """Render arbitrary cameras with the fitted model of SEQ: <split>_<view:03d>_<frame:04d>.png (RGBA, alpha =
    rendered alpha) and <same>_depth.exr (float32 camera z, metres) per row."""
    from drops_core.fitted import render_cameras

    written = render_cameras(make_runner(seq, profile, overrides, pipeline_path), cameras_path, out_dir)
    click.echo(f"rendered {len(written)} camera(s) into {out_dir}/")


@click.command("export")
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
@click.option("--wait", is_flag=True, help=WAIT_HELP)
@pipeline_options
def export_cmd(seq, out_dir, per_frame_ply, wait, profile, overrides, pipeline_path):
    """Export the fitted model of SEQ: canonical.ply, trajectories.parquet, orbit.mp4, tracks.png/.mp4,
    metrics.json (from the cached evaluate artifact, if any) and a self-contained report.html, with the pipeline's
    export params (--set export.PARAM=VALUE). Holds the scene's store lock (as a run does); the files are written
    to a staging folder and published into the output folder one by one, atomically, through no link."""
    from drops_core.fitted import export_fitted

    r = make_runner(seq, profile, overrides, pipeline_path)
    out, written = export_fitted(r, out_dir, per_frame_ply=per_frame_ply, wait=wait)
    click.echo(f"wrote {len(written)} file(s) into {out}/ (open {out / 'report.html'})")


@click.command("view")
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


COMMANDS = (render_cmd, export_cmd, view_cmd)

"""export: canonical.ply, trajectories.parquet, optional per-frame PLYs, orbit.mp4, tracks.png/.mp4, metrics.json
and report.html into the artifact; pipeline.yaml ``publish`` copies them to outputs/<scene name>/."""

from __future__ import annotations

from drops_core.dynamic import DynamicModel
from drops_core.export import export_all


def run(ctx):
    model = DynamicModel.load(ctx.input("dmp_fit"), device=ctx.device)
    written = export_all(model, ctx.scene, ctx.out, ctx.params, eval_dir=ctx.input("evaluate"),
                         dmp_dir=ctx.input("dmp_fit"), progress=ctx.progress, log=ctx.log)
    ctx.record(provider="drops", files=len(written), gaussians=len(model.canonical), frames=model.num_frames)

"""export: canonical.ply, trajectories.parquet, optional per-frame PLYs, orbit.mp4, tracks.png/.mp4, metrics.json,
report.html and the rest of :mod:`drops_core.export` into the artifact; pipeline.yaml ``publish`` copies them to
outputs/<scene name>/. Params: :class:`drops_core.params.export.Params`."""

from __future__ import annotations

from drops_core.dynamic import DynamicModel
from drops_core.export import export_all
from drops_core.params.export import Params


def run(ctx):
    cfg: Params = ctx.config
    model = DynamicModel.load(ctx.input("dmp_fit"), device=ctx.device)
    written = export_all(
        model,
        ctx.scene,
        ctx.out,
        cfg,
        eval_dir=ctx.input("evaluate"),
        dmp_dir=ctx.input("dmp_fit"),
        progress=ctx.progress,
        log=ctx.log,
    )
    ctx.record(provider="drops", files=len(written), gaussians=len(model.canonical), frames=model.num_frames)

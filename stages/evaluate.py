"""evaluate: render every view of the ``split`` (test) at its frame with the fitted model; masked/full PSNR and SSIM,
LPIPS/CLIP when checkpoints are configured (else "unavailable"), 3D tracking vs gt_tracks.parquet when the scene
has it.

Outputs: ``metrics.json``, ``per_view.parquet`` (one row per test view), ``per_frame_tracking.parquet`` (one row per
frame; only with GT tracks; empty table otherwise), ``previews/<split>_<view:03d>_<frame:04d>_{render,gt}.png``.
With ``ceilings`` (default) the static and motion-oracle references are evaluated too (``metrics.json``
"ceilings"; ``psnr_<name>`` columns per view and ``epe_all_<name>`` per frame). Params:
:class:`drops_core.params.evaluate.Params`."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa

from drops_core.dynamic import DynamicModel
from drops_core.evaluation.evaluate import evaluate_model
from drops_core.io import write_png, write_table
from drops_core.params.evaluate import Params

VIEW_FIELDS = [("split", pa.string()), ("view", pa.int32()), ("frame", pa.int32())] + [
    (c, pa.float64()) for c in ("psnr", "ssim", "psnr_full", "ssim_full", "lpips", "clip", "mask_fraction")
]


def view_schema(columns) -> pa.Schema:
    """per_view.parquet: VIEW_FIELDS, then the reference models' ``psnr_<name>`` columns that ``columns`` has."""
    known = {name for name, _ in VIEW_FIELDS}
    return pa.schema(VIEW_FIELDS + [(c, pa.float64()) for c in columns if c not in known])


def run(ctx):
    cfg: Params = ctx.config
    model = DynamicModel.load(ctx.input("dmp_fit"), device=ctx.device)
    ev = evaluate_model(model, ctx.scene, cfg, device=ctx.device, progress=ctx.progress, log=ctx.log)
    (ctx.out / "metrics.json").write_text(json.dumps(ev.metrics, indent=2) + "\n")
    cols = {k: [None if isinstance(x, float) and not np.isfinite(x) else x for x in v] for k, v in ev.per_view.items()}
    write_table(ctx.out / "per_view.parquet", cols, view_schema(cols))
    pf = ev.per_frame or {"frame": np.zeros(0, np.int32)}
    write_table(ctx.out / "per_frame_tracking.parquet", {k: np.asarray(v) for k, v in pf.items()})
    for stem, render, gt in ev.previews:
        write_png(ctx.out / "previews" / f"{stem}_render.png", render)
        write_png(ctx.out / "previews" / f"{stem}_gt.png", gt)
    m = ev.metrics
    ctx.record(
        provider="drops",
        views=m["num_views"],
        psnr=m["psnr"],
        ssim=m["ssim"],
        epe=m["epe"],
        lpips="available" if m["lpips"] != "unavailable" else "unavailable",
        clip="available" if m["clip"] != "unavailable" else "unavailable",
    )
    ctx.log.info(
        "[evaluate] %d views: PSNR %s SSIM %s LPIPS %s CLIP %s EPE %s",
        m["num_views"],
        m["psnr"],
        m["ssim"],
        m["lpips"],
        m["clip"],
        m["epe"],
    )
    for name, ref in m.get("ceilings", {}).items():
        ctx.log.info("[evaluate] %s reference: PSNR %s EPE %s", name, ref["psnr"], ref["epe"])

"""Where the motion variants lose the GT tracks: EPE split by the tracks' visibility in the video (ever seen by the
video camera vs never) and by where their Gaussian sits in its grid (within two pixels of a depth edge of its
virtual view vs interior), for dmp / mlp / direct under the same schedule (issue 26 step 6).

A GT track is followed, as in evaluation, by the exported Gaussian nearest its first defined position; its EPE is
the mean over its defined frames (cm). A depth edge of a grid: a valid pixel whose valid 8-neighbour lies more than
``--edge-footprints`` pixel footprints deeper or shallower (the rule of ``dmp_fit.depth_edge_footprints``).

Usage: .venv/bin/python bench/epe_split.py SCENE... [--variants dmp mlp direct] [--set stage.param=value]... [--run]
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.ndimage import binary_dilation

from drops_core.canonical_grids import depth_of
from drops_core.dynamic import DynamicModel
from drops_core.formats.grids import load_canonical
from drops_core.metrics.tracking import tracking_metrics
from drops_core.motion.frames import depth_edges
from drops_core.pipeline import Runner, load_pipeline


def near_edges(grids, views, footprints: float, dilate: int = 2) -> np.ndarray:
    """[N] bool over the flat Gaussians: within ``dilate`` px of a depth edge of their view's grid."""
    depth = depth_of(grids, views).numpy()  # [V, H, W]
    mask = grids.mask.numpy()
    marks = [
        binary_dilation(depth_edges(np.where(mask[v], depth[v], 0.0), views[v].fx, footprints), iterations=dilate)
        for v in range(len(views))
    ]
    return np.stack(marks)[mask]


def split_row(scene: str, overrides: list[str], run: bool, footprints: float) -> dict:
    r = Runner(load_pipeline(profile="cpu", overrides=overrides), scene, show_progress=False)
    if run:
        r.run(until="dmp_fit")
    fit = r.artifact("dmp_fit")
    dyn = DynamicModel.load(fit)
    grids, views = load_canonical(r.artifact("canonical_refine"))
    keep = grids.dedup_active(0).numpy()  # the exported Gaussians (export_dedup_set 0) in flat order
    edge = near_edges(grids, views, footprints)[keep]
    gt_xyz, gt_vis, _ = r.scene.load_gt_tracks()
    res = tracking_metrics(gt_xyz, gt_vis, dyn.means.numpy())
    per_track = np.nanmean(res.errors, axis=0) * 100  # [K] cm
    seen = (
        np.asarray(gt_vis, bool)[: res.errors.shape[0]].any(0) if gt_vis is not None else np.ones(len(per_track), bool)
    )
    on_edge = edge[res.matched]
    cells = {"all": np.ones_like(seen), "seen": seen, "never seen": ~seen, "edge": on_edge, "interior": ~on_edge}
    return {k: (float(np.nanmean(per_track[v])) if v.any() else float("nan"), int(v.sum())) for k, v in cells.items()}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--variants", nargs="+", default=["dmp", "mlp", "direct"])
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="stage.param=value")
    ap.add_argument("--edge-footprints", type=float, default=6.0)
    ap.add_argument("--run", action="store_true", help="run the stages up to dmp_fit first")
    args = ap.parse_args(argv)
    cols = ("all", "seen", "never seen", "edge", "interior")
    print("| scene | variant | " + " | ".join(f"EPE {c} (cm)" for c in cols) + " |")
    print("| --- | --- |" + " --- |" * len(cols))
    for scene in args.scenes:
        for variant in args.variants:
            row = split_row(scene, args.sets + [f"dmp_fit.motion={variant}"], args.run, args.edge_footprints)
            print(f"| {scene} | {variant} | " + " | ".join(f"{row[c][0]:.2f} ({row[c][1]})" for c in cols) + " |")


if __name__ == "__main__":
    main()

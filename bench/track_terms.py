"""Do the fit's terms prefer the true motion? Each unweighted term of the motion objective, averaged over every
frame, with the ``direct`` motion model holding (a) no motion, (b) the warm start from the lifted 2D tracks and (c)
the GT motion (the motion oracle's: each canonical Gaussian follows the robust Procrustes motion of its nearest GT
tracks). A term that is lower at (b) than at (c) pulls the fit away from the truth (issue 14's diagnosis; issue 26's
test of checked tracks from every query frame). De-duplication set 0, no gradient.

Usage: .venv/bin/python bench/track_terms.py SCENE... [--set stage.param=value]...
"""

from __future__ import annotations

import argparse
import json

import torch

from drops_core.evaluation.ceilings import ORACLE_K, ORACLE_ROBUST_FRACTION
from drops_core.motion.rigid import motion_from_tracks
from drops_core.motion.setup import load_fit_inputs, prepare_fit
from drops_core.motion.warm_start import warm_start_motion
from drops_core.pipeline import Runner, load_pipeline

TERMS = ("l1", "ssim", "depth", "track", "reproj", "coarse_iso", "dense_iso", "rigid")


def fit_setup(scene: str, overrides: list[str]):
    """The dmp_fit set-up of ``scene`` with the direct model and no warm start (upstream stages run if needed)."""
    runner = Runner(
        load_pipeline(profile="cpu", overrides=overrides + ["dmp_fit.motion=direct", "dmp_fit.warm_start=false"]),
        scene,
        show_progress=False,
    )
    spec = runner.config.stages["dmp_fit"]
    for need in spec.needs:
        runner.run(until=need)
    folders = {n: runner.artifact(n) for n in spec.needs}
    info = {n: json.loads((folders[n] / "manifest.json").read_text()).get("info", {}) for n in spec.needs}
    cfg = spec.typed_params()
    return runner.scene, cfg, prepare_fit(load_fit_inputs(runner.scene, folders, info), cfg, "cpu")


def gt_motion(scene, model, length_scale: float):
    xyz = torch.as_tensor(scene.load_gt_tracks()[0][: model.num_frames])
    defined = torch.isfinite(xyz).all(-1).double()
    return motion_from_tracks(
        model.canon_means,
        torch.nan_to_num(xyz),
        defined,
        k=ORACLE_K,
        robust_scale=ORACLE_ROBUST_FRACTION * length_scale,
    )


@torch.no_grad()
def mean_terms(setup) -> dict[str, float]:
    objective = setup.trainer.objective
    objective.clear_references()
    active = setup.trainer.objective.grids.dedup_active(0).to(setup.trainer.model.canon_means.device)
    sums: dict[str, float] = {}
    for frame in setup.frames:
        for name, value in objective.terms(frame, setup.render_fn, 0, active).items():
            sums[name] = sums.get(name, 0.0) + float(value)
    return {k: v / len(setup.frames) for k, v in sums.items()}


def scene_rows(scene_name: str, overrides: list[str]) -> dict[str, dict[str, float]]:
    scene, cfg, setup = fit_setup(scene_name, overrides)
    model, scale = setup.trainer.model, setup.trainer.objective.length_scale
    n, T = model.num_gaussians, model.num_frames
    identity = torch.zeros(T, n, 4)
    identity[..., 0] = 1.0
    model.load_motion(identity, torch.zeros(T, n, 3))
    rows = {"static": mean_terms(setup)}
    warm = warm_start_motion(model, setup.frames, scale, cfg)
    if warm is not None:
        model.load_motion(*warm.as_deform(model.center))
        rows["warm start"] = mean_terms(setup)
    model.load_motion(*gt_motion(scene, model, scale).as_deform(model.center))
    rows["GT motion"] = mean_terms(setup)
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="stage.param=value")
    args = ap.parse_args(argv)
    print(f"`.venv/bin/python bench/track_terms.py {' '.join(args.scenes)}{''.join(' --set ' + s for s in args.sets)}`")
    for scene in args.scenes:
        rows = scene_rows(scene, args.sets)
        print(f"\n{scene}: mean unweighted terms over every frame (direct model)\n")
        print("| motion | " + " | ".join(TERMS) + " |")
        print("| --- |" + " --- |" * len(TERMS))
        for label, terms in rows.items():
            print(f"| {label} | " + " | ".join(f"{terms[t]:.4g}" if t in terms else "–" for t in TERMS) + " |")
        if "warm start" in rows:
            for t in ("track", "reproj"):
                if t in rows["GT motion"]:
                    verdict = (
                        "prefers the truth"
                        if rows["GT motion"][t] < rows["warm start"][t]
                        else "prefers a wrong motion"
                    )
                    print(
                        f"\n{t}: {verdict} (GT motion {rows['GT motion'][t]:.4g}, "
                        f"warm start {rows['warm start'][t]:.4g})"
                    )


if __name__ == "__main__":
    main()

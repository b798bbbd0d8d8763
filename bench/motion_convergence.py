"""Motion-fit convergence: test masked PSNR, EPE and δ0.05 against iterations and wall time, per variant.

For each variant one fit runs to the largest ``--at`` iteration count with the stage's own set-up
(drops_core.motion.setup.prepare_fit, as stages/dmp_fit.py: inputs, model, trainer, warm start); the model is
evaluated (drops_core.evaluation.evaluate, the evaluate stage's metrics) at every ``--at`` count, 0 = right after
the warm start. Fit time excludes evaluation time. The fit's schedules (``lr_final_factor``, ``anneal``) span the
largest count, so with a schedule an intermediate row is a snapshot of the long fit, not a shorter fit of its own. The
static and motion-oracle references of the canonical model are printed once. ``--profile-steps N`` prints instead
where one iteration's time goes (torch profiler over N steps). ``--plot-from JSON...`` redraws the figure from
earlier ``--json`` files.

Usage: .venv/bin/python bench/motion_convergence.py [--scene demo] [--variants dmp mlp direct]
       [--at 0 250 500 1000] [--set dmp_fit.param=value]... [--threads 2] [--json FILE] [--plot FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch

from drops_core.evaluation.ceilings import ORACLE_K, ORACLE_ROBUST_FRACTION
from drops_core.evaluation.evaluate import evaluate_model
from drops_core.motion.fit import export_dynamic, fit
from drops_core.motion.rigid import motion_from_tracks
from drops_core.motion.setup import load_fit_inputs, prepare_fit
from drops_core.motion.warm_start import distill
from drops_core.params.evaluate import Params as EvaluateParams
from drops_core.pipeline import Runner, load_pipeline
from drops_core.pipeline.context import StageContext
from drops_core.pipeline.params import to_dict

METRICS = ("psnr", "epe", "delta_0.05")


def stage_context(runner: Runner, name: str, out: Path, **changes) -> StageContext:
    """A context for stage ``name`` on the runner's artifacts, its params with ``changes`` (field=value) applied."""
    spec = runner.config.stages[name]
    config = replace(spec.typed_params(), **changes)
    return StageContext(
        stage=name,
        scene=runner.scene,
        params=to_dict(config),
        config=config,
        out=out,
        outputs_dir=out,
        device="cpu",
        inputs={d: runner.artifact(d) for d in spec.needs},
        show_progress=False,
    )


def setup_fit(ctx: StageContext):
    """The dmp_fit stage's set-up (inputs, model, trainer, warm start) of ``ctx``."""
    inputs = load_fit_inputs(ctx.scene, ctx.inputs, {name: ctx.input_info(name) for name in ctx.inputs})
    return prepare_fit(inputs, ctx.config, "cpu")


def evaluate(trainer, grids, scene, eval_params, dedup_set: int, ceilings=False) -> dict:
    """The evaluate stage's metrics of the model exported as dmp_fit exports it (de-duplication set ``dedup_set``)."""
    dyn = export_dynamic(trainer, grids, dedup_set=dedup_set)
    ev = evaluate_model(dyn, scene, dataclasses.replace(eval_params, ceilings=ceilings, num_previews=0))
    return ev.metrics


def start_from_gt(setup, scene) -> None:
    """Diagnostic: distil the GT motion (the motion oracle's, from the scene's GT tracks) into the model instead."""
    xyz = torch.as_tensor(scene.load_gt_tracks()[0][: setup.trainer.model.num_frames])
    defined = torch.isfinite(xyz).all(-1).double()
    model = setup.trainer.model
    motion = motion_from_tracks(
        model.canon_means,
        torch.nan_to_num(xyz),
        defined,
        k=ORACLE_K,
        robust_scale=ORACLE_ROBUST_FRACTION * setup.trainer.objective.length_scale,
    )
    distill(model, motion, 300, 5e-3, setup.trainer.objective.length_scale, seed=0)


def run_variant(
    runner: Runner, variant: str, at: list[int], eval_params: EvaluateParams, log, start: str = "stage"
) -> tuple[list[dict], dict]:
    with tempfile.TemporaryDirectory() as tmp:
        ctx = stage_context(
            runner,
            "dmp_fit",
            Path(tmp),
            motion=variant,
            iterations=max(at),
            **({"warm_start": False} if start == "gt" else {}),
        )
        t0 = time.perf_counter()
        setup = setup_fit(ctx)
        if start == "gt":
            start_from_gt(setup, runner.scene)
        clock = {"fit": time.perf_counter() - t0, "since": time.perf_counter()}
        rows = []

        def snapshot(trainer):
            step = trainer.step_count
            if step not in at:
                return
            clock["fit"] += time.perf_counter() - clock["since"]
            m = evaluate(trainer, setup.grids, runner.scene, eval_params, ctx.config.export_dedup_set)
            rows.append(
                {"variant": variant, "iterations": step, "fit_seconds": clock["fit"], **{k: m[k] for k in METRICS}}
            )
            log.info(
                "%s %5d its %7.1f s: PSNR %.2f EPE %.4f d0.05 %.3f",
                variant,
                step,
                clock["fit"],
                m["psnr"],
                m["epe"],
                m["delta_0.05"],
            )
            clock["since"] = time.perf_counter()

        snapshot(setup.trainer)
        fit(setup.trainer, setup.frames, max(at), setup.render_fn, on_step=snapshot)
        refs = evaluate(
            setup.trainer, setup.grids, runner.scene, eval_params, ctx.config.export_dedup_set, ceilings=True
        )["ceilings"]
        return rows, refs


def profile_step(runner: Runner, steps: int) -> None:
    """Print the torch-profiler table of ``steps`` DMP iterations (self CPU time per operator)."""
    from torch.profiler import ProfilerActivity, profile

    with tempfile.TemporaryDirectory() as tmp:
        ctx = stage_context(runner, "dmp_fit", Path(tmp))
        setup = setup_fit(ctx)
        fit(setup.trainer, setup.frames, 3, setup.render_fn)  # warm-up
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            fit(setup.trainer, setup.frames, 3 + steps, setup.render_fn)
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=25))


def plot(rows: list[dict], refs: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for variant in dict.fromkeys(r["variant"] for r in rows):
        rs = [r for r in rows if r["variant"] == variant]
        axes[0].plot([r["iterations"] for r in rs], [r["psnr"] for r in rs], "o-", label=variant)
        axes[1].plot([r["fit_seconds"] for r in rs], [r["psnr"] for r in rs], "o-", label=variant)
        axes[2].plot([r["iterations"] for r in rs], [100 * r["epe"] for r in rs], "o-", label=variant)
    for name, style in (("motion_oracle", "--"), ("static", ":")):
        if name in refs:
            for ax, key, f in ((axes[0], "psnr", 1), (axes[1], "psnr", 1), (axes[2], "epe", 100)):
                ax.axhline(f * refs[name][key], color="k", ls=style, lw=1, label=name.replace("_", " "))
    axes[0].set(xlabel="iterations", ylabel="test masked PSNR (dB)")
    axes[1].set(xlabel="fit wall time (s)", ylabel="test masked PSNR (dB)")
    axes[2].set(xlabel="iterations", ylabel="EPE (cm)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="demo")
    ap.add_argument("--variants", nargs="+", default=["dmp", "mlp", "direct"])
    ap.add_argument("--at", nargs="+", type=int, default=[0, 250, 500, 1000])
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--profile-steps", type=int, default=0)
    ap.add_argument(
        "--start",
        choices=["stage", "gt"],
        default="stage",
        help="gt: a diagnostic start from the GT motion (does the fit stay there?)",
    )
    ap.add_argument("--json", type=Path)
    ap.add_argument("--plot", type=Path)
    ap.add_argument("--plot-from", nargs="+", type=Path, help="draw --plot from these --json files; no fitting")
    a = ap.parse_args(argv)
    if a.plot_from:
        runs = [json.loads(p.read_text()) for p in a.plot_from]
        plot([r for run in runs for r in run["rows"]], runs[0]["references"], a.plot)
        return
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    log = logging.getLogger("drops")
    torch.set_num_threads(a.threads)
    torch.use_deterministic_algorithms(True)
    runner = Runner(load_pipeline(profile="cpu", overrides=a.overrides), a.scene, show_progress=False)
    runner.run(until="canonical_refine")
    runner.run(until="tracks")
    eval_params = runner.config.stages["evaluate"].typed_params()
    if a.profile_steps:  # the profile alone (add --set dmp_fit.warm_iterations=0 to skip the warm start's regression)
        profile_step(runner, a.profile_steps)
        return
    rows, refs = [], {}
    for variant in a.variants:
        r, refs = run_variant(runner, variant, sorted(set(a.at)), eval_params, log, a.start)
        rows += r
    print("| variant | iterations | fit s | PSNR | EPE (cm) | δ0.05 |\n| --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(
            f"| {r['variant']} | {r['iterations']} | {r['fit_seconds']:.0f} | {r['psnr']:.2f} | "
            f"{100 * r['epe']:.2f} | {r['delta_0.05']:.3f} |"
        )
    for name, ref in refs.items():
        print(f"| {name} | - | - | {ref['psnr']:.2f} | {100 * ref['epe']:.2f} | {ref['delta_0.05']:.3f} |")
    if a.json:
        a.json.write_text(json.dumps({"rows": rows, "references": refs, "overrides": a.overrides}, indent=2))
    if a.plot:
        plot(rows, refs, a.plot)


if __name__ == "__main__":
    main()

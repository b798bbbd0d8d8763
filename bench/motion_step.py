"""The cost of one motion-fit step: seconds per step of the dmp_fit stage's own fit, and where they go.

Builds the fit exactly as the dmp_fit stage does (drops_core.motion.setup.prepare_fit, on the scene's cached
artifacts; the warm start is skipped: it does not change what a step computes), runs ``--warmup`` steps, then times
``--steps`` steps ``--repeat`` times and prints the median seconds per step. ``--profile`` prints instead the torch
profiler's table of the timed steps (self CPU time per operator). To compare two versions of the code on a loaded
machine, run each version's script alternately (A B A B …) and compare medians: the ratio is what to quote.

Usage: .venv/bin/python bench/motion_step.py [--scene demo] [--set dmp_fit.param=value]... [--threads 2]
       [--steps 20] [--repeat 3] [--warmup 3] [--profile] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch

from drops_core.motion.fit import fit
from drops_core.motion.setup import load_fit_inputs, prepare_fit
from drops_core.pipeline import Runner, load_pipeline
from drops_core.pipeline.context import StageContext
from drops_core.pipeline.params import to_dict


def fit_setup(runner: Runner, out: Path):
    """The dmp_fit stage's set-up on the runner's cached artifacts, without the warm start."""
    spec = runner.config.stages["dmp_fit"]
    config = replace(spec.typed_params())
    ctx = StageContext(
        stage="dmp_fit",
        scene=runner.scene,
        params=to_dict(config),
        config=config,
        out=out,
        outputs_dir=out,
        device="cpu",
        inputs={d: runner.artifact(d) for d in spec.needs},
        show_progress=False,
    )
    inputs = load_fit_inputs(ctx.scene, ctx.inputs, {name: ctx.input_info(name) for name in ctx.inputs})
    return prepare_fit(inputs, config, "cpu", warm_start=False)


def time_steps(setup, steps: int) -> tuple[float, float]:
    """(wall seconds, process CPU seconds) per step over the next ``steps`` steps of the fit. On a loaded machine
    the CPU time (all threads) moves less than the wall time."""
    start = setup.trainer.step_count
    t0, c0 = time.perf_counter(), time.process_time()
    fit(setup.trainer, setup.frames, start + steps, setup.render_fn)
    return (time.perf_counter() - t0) / steps, (time.process_time() - c0) / steps


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="demo")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    torch.use_deterministic_algorithms(True)
    runner = Runner(load_pipeline(profile="cpu", overrides=a.overrides), a.scene, show_progress=False)
    runner.run(until="canonical_refine")
    runner.run(until="tracks")
    with tempfile.TemporaryDirectory() as tmp:
        setup = fit_setup(runner, Path(tmp))
        time_steps(setup, a.warmup)
        if a.profile:
            from torch.profiler import ProfilerActivity, profile

            with profile(activities=[ProfilerActivity.CPU]) as prof:
                time_steps(setup, a.steps)
            print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=30))
            return
        runs = [time_steps(setup, a.steps) for _ in range(a.repeat)]
    wall, cpu = statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs)
    print(
        f"{a.scene}: {wall:.4f} s / step wall, {cpu:.4f} s / step CPU ({a.threads} threads; median of {a.repeat} × "
        f"{a.steps} steps; wall per run {[round(r[0], 4) for r in runs]})"
    )
    if a.json:
        a.json.write_text(
            json.dumps({"scene": a.scene, "seconds_per_step": wall, "cpu_seconds_per_step": cpu, "runs": runs})
        )


if __name__ == "__main__":
    main()

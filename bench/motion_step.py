"""The cost of one motion-fit step: seconds per step of the dmp_fit stage's own fit, and where they go.

Builds the fit exactly as the dmp_fit stage does (drops_core.motion.setup.prepare_fit, on the scene's cached
artifacts; the warm start is skipped: it does not change what a step computes), runs ``--warmup`` steps, then times
``--steps`` steps ``--repeat`` times and prints the median seconds per step. ``--profile`` prints instead the torch
profiler's table of the timed steps (self CPU time per operator). ``--convs`` prints instead where the Deep
Motion Prior's time goes against what its convolutions alone cost: every trainable convolution of one U-Net pass
(shapes recorded from the pass itself), its multiply-accumulates, the seconds of the U-Net pass forward + backward,
and the seconds of the same convolutions run bare (``F.conv2d`` forward + backward on random tensors of those
shapes, the same memory layout and threads): the floor that no change outside the convolutions can go below; then
the bare convolutions again in float32 and in bfloat16 (a precision the fit does not use: what it would change).
To compare two versions of the code on a loaded machine, run each version's script alternately (A B A B …) and
compare medians: the ratio is what to quote.

Usage: .venv/bin/python bench/motion_step.py [--scene demo] [--set dmp_fit.param=value]... [--threads 2]
       [--steps 20] [--repeat 3] [--warmup 3] [--profile | --convs] [--json FILE]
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


def record_convs(model) -> list[tuple[torch.Size, torch.Tensor, tuple, tuple]]:
    """(input shape, weight, stride, padding) of every convolution with a trainable weight in one forward pass of
    ``model`` (a DMPMotion) at frame 0."""
    import torch.nn.functional as F

    calls, plain = [], F.conv2d

    def spy(x, weight, bias=None, stride=1, padding=0, *args, **kwargs):
        if weight.requires_grad:
            calls.append((x.shape, weight.detach(), stride, padding))
        return plain(x, weight, bias, stride, padding, *args, **kwargs)

    F.conv2d = spy
    try:
        with torch.no_grad():
            model.forward_grid(0)
    finally:
        F.conv2d = plain
    return calls


def conv_macs(calls) -> int:
    """Multiply-accumulates of the recorded convolutions' forward pass."""
    import torch.nn.functional as F

    total = 0
    for shape, weight, stride, padding in calls:
        out = F.conv2d(torch.zeros(1, *shape[1:]), weight, None, stride, padding).shape  # [1, C_out, H', W']
        total += shape[0] * out[1] * out[2] * out[3] * weight[0].numel()
    return total


def time_unet(model, repeat: int) -> float:
    """Median seconds of one U-Net pass (all V grids, one frame) forward + backward."""
    times = []
    for r in range(repeat + 1):
        t0 = time.perf_counter()
        quat, trans = model.forward_grid(r % model.num_frames)
        (quat.sum() + trans.sum()).backward()
        times.append(time.perf_counter() - t0)
    return statistics.median(times[1:])


def time_bare_convs(calls, memory_format, repeat: int, dtype=torch.float32) -> float:
    """Median seconds of the recorded convolutions alone in ``dtype``, forward + backward (the input's gradient
    too, except for the first layer's, whose input is data)."""
    import torch.nn.functional as F

    gen = torch.Generator().manual_seed(0)
    tensors = []
    for i, (shape, weight, stride, padding) in enumerate(calls):
        x = torch.randn(shape, generator=gen).to(dtype).contiguous(memory_format=memory_format).requires_grad_(i > 0)
        w = weight.to(dtype).contiguous(memory_format=memory_format).requires_grad_(True)
        tensors.append((x, w, stride, padding))
    times = []
    for _ in range(repeat + 1):
        t0 = time.perf_counter()
        for x, w, stride, padding in tensors:
            F.conv2d(x, w, None, stride, padding).sum().backward()
        times.append(time.perf_counter() - t0)
    return statistics.median(times[1:])


def print_conv_floor(setup, repeat: int) -> None:
    model = setup.trainer.model
    calls = record_convs(model)
    macs = conv_macs(calls)
    unet = time_unet(model, repeat)
    bare = time_bare_convs(calls, model.net.memory_format, repeat)
    flops = 3 * 2 * macs  # forward + the two backward convolutions (input and weight gradients), 2 FLOP per MAC
    print(f"U-Net: {len(calls)} trainable convolutions, {macs / 1e9:.3f} GMAC forward (≈ {flops / 1e9:.1f} GFLOP")
    print("  forward + backward)")
    print(f"  U-Net pass forward + backward: {unet:.4f} s ({flops / unet / 1e9:.1f} GFLOP/s)")
    print(f"  the same convolutions bare:    {bare:.4f} s ({flops / bare / 1e9:.1f} GFLOP/s): the floor of a pass")
    fp32, bf16 = [time_bare_convs(calls, model.net.memory_format, repeat, d) for d in (torch.float32, torch.bfloat16)]
    print(f"  bare again, float32 / bfloat16: {fp32:.4f} / {bf16:.4f} s (what bfloat16 convolutions would change)")
    for shape, weight, stride, _ in calls:
        print(f"    in {tuple(shape)} weight {tuple(weight.shape)} stride {stride}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="demo")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--convs", action="store_true", help="the U-Net pass against its bare convolutions")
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
        if a.convs:
            print_conv_floor(setup, a.repeat)
            return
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

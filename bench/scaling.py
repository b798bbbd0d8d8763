"""How drops' cost grows with the work (issue 29, part 1): per stage wall time and peak resident memory along three
axes — video/pre-scan resolution, video frames, pre-scan views — each varied with the others at the demo's values
(128², 30 frames, 64 pre-scan views), and the fitted exponent k of time ∝ sizeᵏ and memory ∝ sizeᵏ per axis.

Scenes come from the demo generator (drops_core.scene.demo.generate_demo, as ``drops prepare demo``); the pipeline
runs with the ``cpu`` profile on each, the iterative stages on a *miniature* of their default schedule: every
step-valued param (prescan_3dgs iterations and its densification / opacity-reset schedule, canonical_refine
iterations, dmp_fit iterations and warm-start iterations) × ``--scale`` (default 0.1). Each stage runs in a child
process of its own (``Runner.run(only=stage, force=...)``), forked from a process that has imported torch, the
pipeline and every stage module once (so a child does not pay the imports, seconds each on a loaded machine). Its
peak resident memory is that child's ``ru_maxrss`` from ``os.wait4``: the kernel's high-water mark of that one
process (and of any child it waited for, e.g. ffmpeg), so nothing between two polls is missed (psutil sampling
would) and one stage's peak never leaks into the next (``RUSAGE_CHILDREN`` is the maximum over every child so far).
It starts at the resident pages the child inherits (the imports, reported as ``baseline``), as a fresh process
would start at its imports. Seconds are the runner's own for the stage (its run and commit).

Per-step cost: the child times every progress update of the stage's loops (``StageContext.progress``); the cost of
one step is (last − first update) / steps between them, so set-up, evaluation and the first step stay out. A full
default-length fit is estimated as the measured stage time + per-step cost × (default steps − steps run), the
default steps being those of pipeline.yaml's cpu profile. That is an extrapolation from short fits: per-step cost
that changes over a long fit (the pre-scan's Gaussian count under densification; the miniature schedule densifies
over the same fraction of its steps) is only approximated.

Usage: .venv/bin/python bench/scaling.py [--axes res frames views] [--sizes res=64,128,256 frames=15,30,60 ...]
       [--scale 0.1] [--work DIR] [--json FILE] [--plot FILE] [--set stage.param=value]... [--quick]
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

AXES = ("res", "frames", "views")
CENTER = {"res": 128, "frames": 30, "views": 64}  # the demo's values (drops prepare demo / generate_demo defaults)
SIZES = {"res": [64, 128, 256], "frames": [15, 30, 60], "views": [32, 64, 128]}
AXIS_LABEL = {"res": "image pixels (res²)", "frames": "video frames", "views": "pre-scan views"}
# --quick: tiny scenes, one size per axis besides the shared tiny centre (so every axis still has two points)
QUICK_CENTER = {"res": 32, "frames": 3, "views": 10}
QUICK_SIZES = {"res": [32, 40], "frames": [3, 4], "views": [10, 12]}
QUICK_SETS = [  # as tests/e2e/test_end_to_end.py's TINY: every stage runs for real, only the work shrinks
    "prescan_3dgs.iterations=12",
    "prescan_3dgs.densify_from=4",
    "prescan_3dgs.densify_until=9",
    "prescan_3dgs.densify_every=4",
    "prescan_3dgs.init_points=500",
    "virtual_stereo.resolution=24",
    "canonical_refine.iterations=6",
    "tracks.num_queries=32",
    "dmp_fit.iterations=6",
    "dmp_fit.warm_iterations=6",
    "dmp_fit.checkpoint_every=2",
    "dmp_fit.reference_refresh=2",
    "dmp_fit.dense_k=8",
    "evaluate.num_previews=1",
    "export.orbit_frames=4",
    "export.num_tracks=10",
    "export.num_previews=1",
]
# step-valued params scaled together by --scale (a miniature of the default schedule)
SCHEDULE = {
    "prescan_3dgs": ("iterations", "densify_from", "densify_until", "densify_every", "opacity_reset_every"),
    "canonical_refine": ("iterations",),
    "dmp_fit": ("iterations", "warm_iterations"),
}
MIN_ONE = {"iterations", "densify_every", "warm_iterations"}  # must stay >= 1
# the loops of the iterative stages: progress label -> the param that counts its steps
LOOPS = {
    "prescan_3dgs": {"prescan_3dgs": "iterations"},
    "canonical_refine": {"canonical_refine": "iterations"},
    "dmp_fit": {"warm start": "warm_iterations", "dmp_fit": "iterations"},
}

log = logging.getLogger("scaling")


# -- pure helpers (unit-tested) --------------------------------------------------------------------------------
def scaled_schedule(default_params: dict[str, dict], scale: float) -> list[str]:
    """``--set`` items for the miniature schedule: each SCHEDULE param of the cpu profile's ``default_params``
    ({stage: params}) × ``scale``, rounded (at least 1 where 0 means something else)."""
    out = []
    for stage, names in SCHEDULE.items():
        for name in names:
            v = default_params[stage][name]
            n = int(round(v * scale))
            if name in MIN_ONE or v > 0:
                n = max(n, 1)
            out.append(f"{stage}.{name}={n}")
    return out


def fit_exponent(sizes, values) -> float | None:
    """k of values ∝ sizesᵏ, least squares in log-log; None with fewer than two distinct positive points."""
    pts = [(float(s), float(v)) for s, v in zip(sizes, values) if v is not None and s > 0 and v > 0]
    if len({s for s, _ in pts}) < 2:
        return None
    x, y = (np.log([p[i] for p in pts]) for i in (0, 1))
    return float(np.polyfit(x, y, 1)[0])


def per_step_seconds(stamps: list[list[float]]) -> float | None:
    """Seconds per step from a loop's progress stamps [[steps done, time], ...]: (last − first) / steps between
    (the first stamp is the end of the first step, so its warm-up stays out); None with fewer than 2 stamps."""
    if len(stamps) < 2 or stamps[-1][0] <= stamps[0][0]:
        return None
    return (stamps[-1][1] - stamps[0][1]) / (stamps[-1][0] - stamps[0][0])


def axis_size(axis: str, value: int) -> int:
    """The size a fit runs over: pixels for the resolution axis (res²), the count for the others."""
    return value * value if axis == "res" else value


def size_label(axis: str, value: int) -> str:
    return f"{value}²" if axis == "res" else f"{value} {'fr' if axis == 'frames' else 'views'}"


# -- the child: one stage in a process of its own ---------------------------------------------------------------
_STAMPS: dict[str, list[list[float]]] = {}  # the child's progress stamps of every loop of its stage, by label


def _install_progress_timer(stage: str) -> None:
    """StageContext.progress returns a LogProgress that also stamps (steps done, monotonic time) per update."""
    from drops_core.pipeline.context import StageContext
    from drops_core.pipeline.progress import LogProgress, progress_label

    class TimedProgress(LogProgress):
        def __init__(self, *a, label: str, **kw):
            super().__init__(*a, **kw)
            self._stamps = _STAMPS.setdefault(label, [])

        def update(self, n=1):
            super().update(n)
            self._stamps.append([self.n - self._n0, time.monotonic()])

    def progress(self, iterable=None, total=None, desc=None, **kw):
        label = desc or self.stage
        return TimedProgress(
            iterable, total=total, desc=progress_label(self.stage, desc), log=self.log, label=label, **kw
        )

    StageContext.progress = progress


def child_main(spec_path: str) -> int:
    """Run one stage as ``spec`` (JSON) says; write {seconds, loops, key} to spec["result"]."""
    from drops_core.pipeline import ArtifactStore, Runner, load_pipeline

    spec = json.loads(Path(spec_path).read_text())
    stage = spec["stage"]
    _install_progress_timer(stage)
    cfg = load_pipeline(profile=spec["profile"], overrides=spec["sets"])
    runner = Runner(cfg, spec["scene"], store=ArtifactStore(spec["store"]), show_progress=False)
    scratch = runner.store.stage_dir(runner.scene.name, stage) / f".scratch-{runner.key(stage)}"
    shutil.rmtree(scratch, ignore_errors=True)  # never resume an interrupted earlier run: time the whole stage
    summary = runner.run(only=stage, force=(stage,))
    Path(spec["result"]).write_text(
        json.dumps({"seconds": summary[stage]["seconds"], "loops": _STAMPS, "key": runner.key(stage)})
    )
    return 0


def zygote_main() -> int:
    """A process that imports torch, the pipeline and every stage module once, then forks one child per request
    (a spec path per line on stdin) and answers each with one JSON line {"exit", "maxrss_kb"} (``os.wait4``:
    that child's own high-water mark, which starts at the resident pages it inherits, as a fresh process's would
    start at its imports). Its first line is its own peak after the imports (the baseline). The children's
    stdout goes to stderr, so the answers stay alone on stdout."""
    import importlib
    import resource
    import threading

    import torch  # noqa: F401

    from drops_core.pipeline import load_pipeline

    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    for spec in load_pipeline().stages.values():
        importlib.import_module(spec.module)
    answers = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    answers.write(json.dumps({"baseline_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}) + "\n")
    answers.flush()
    for line in sys.stdin:
        if threading.active_count() != 1:  # forking a threaded process is unsafe; never expected here
            raise RuntimeError("zygote: threads running before a fork")
        pid = os.fork()
        if pid == 0:  # the child
            code = 1
            try:
                code = child_main(line.strip())
            except BaseException:
                import traceback

                traceback.print_exc()
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(code)
        _, status, usage = os.wait4(pid, 0)
        answers.write(json.dumps({"exit": os.waitstatus_to_exitcode(status), "maxrss_kb": usage.ru_maxrss}) + "\n")
        answers.flush()
    return 0


class Zygote:
    """The parent's handle on a :func:`zygote_main` process."""

    def __init__(self, work: Path):
        self.work = work
        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--zygote"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        self.baseline_mb = json.loads(self._answer())["baseline_kb"] / 1024.0

    def _answer(self) -> str:
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the zygote process ended (exit {self.proc.wait()})")
        return line

    def run(self, spec: dict) -> dict:
        """Run ``spec`` in a forked child → its result plus ``wall_s`` and ``peak_mb`` (ru_maxrss of that child)."""
        fd, spec_path = tempfile.mkstemp(suffix=".json", dir=self.work)
        os.close(fd)
        result = Path(spec_path).with_suffix(".result.json")
        Path(spec_path).write_text(json.dumps(dict(spec, result=str(result))))
        t0 = time.monotonic()
        try:
            self.proc.stdin.write(spec_path + "\n")
            self.proc.stdin.flush()
            answer = json.loads(self._answer())
            wall = time.monotonic() - t0
            if answer["exit"] != 0:
                raise RuntimeError(f"stage {spec['stage']} failed (exit {answer['exit']}); its traceback is above")
            out = json.loads(result.read_text())
        finally:
            Path(spec_path).unlink(missing_ok=True)
            result.unlink(missing_ok=True)
        out.update(wall_s=wall, peak_mb=answer["maxrss_kb"] / 1024.0)  # Linux: KiB
        return out

    def close(self):
        if self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait()


# -- the parent ---------------------------------------------------------------------------------------------------
def ensure_scene(scenes: Path, res: int, frames: int, views: int) -> tuple[Path, float]:
    """The generated scene for (res, frames, views) under ``scenes`` (reused when there) → (path, seconds)."""
    from drops_core.scene.demo import generate_demo

    path = scenes / f"scale_r{res}_f{frames}_v{views}"
    meta = path / "scene.json"
    if meta.is_file():
        gen = json.loads(meta.read_text()).get("generator") or {}
        if (gen.get("res"), gen.get("frames"), gen.get("prescan_views")) == (res, frames, views):
            return path, 0.0
    t0 = time.monotonic()
    generate_demo(path, res=res, frames=frames, prescan_views=views, progress=False)
    return path, time.monotonic() - t0


def measure_scene(scene: Path, sets: list[str], profile: str, store: Path, zygote: Zygote, default_steps: dict) -> dict:
    """Every stage of the pipeline on ``scene``, each in a child process of its own → {stage: figures}."""
    from drops_core.pipeline import load_pipeline

    cfg = load_pipeline(profile=profile, overrides=sets)
    out = {}
    for stage in cfg.stages:  # dependency order
        r = zygote.run({"stage": stage, "scene": str(scene), "sets": sets, "profile": profile, "store": str(store)})
        fig = {"seconds": r["seconds"], "wall_s": r["wall_s"], "peak_mb": r["peak_mb"], "full_seconds": r["seconds"]}
        loops = {}
        for label, param in LOOPS.get(stage, {}).items():
            steps = int(cfg.stages[stage].params[param])
            per = per_step_seconds(r.get("loops", {}).get(label, []))
            default = int(default_steps[stage][param])
            loops[label] = {"param": param, "steps": steps, "default_steps": default, "per_step_s": per}
            if per is not None:
                fig["full_seconds"] += per * (default - steps)
        if loops:
            fig["loops"] = loops
        out[stage] = fig
        log.info("  %-16s %7.1f s  %7.0f MB", stage, r["seconds"], r["peak_mb"])
    return out


def points(results: dict, axis: str) -> list[dict]:
    """The measured scenes of ``axis`` in size order: [{"value", "size", "stages"}]."""
    return sorted(results["axes"][axis], key=lambda p: p["value"])


def exponents(results: dict) -> dict:
    """{axis: {stage: {"time": k, "full_time": k, "memory": k, "per_step": {loop: k}}}}, plus a "total" stage."""
    out = {}
    for axis in results["axes"]:
        pts = points(results, axis)
        sizes = [p["size"] for p in pts]
        ks = {}
        for stage in results["stages"]:
            fig = [p["stages"][stage] for p in pts]
            k = {
                "time": fit_exponent(sizes, [f["seconds"] for f in fig]),
                "full_time": fit_exponent(sizes, [f["full_seconds"] for f in fig]),
                "memory": fit_exponent(sizes, [f["peak_mb"] for f in fig]),
            }
            if "loops" in fig[0]:
                k["per_step"] = {
                    label: fit_exponent(sizes, [f["loops"][label]["per_step_s"] for f in fig])
                    for label in fig[0]["loops"]
                }
            ks[stage] = k
        ks["total"] = {
            "time": fit_exponent(sizes, [total(p, "seconds") for p in pts]),
            "full_time": fit_exponent(sizes, [total(p, "full_seconds") for p in pts]),
            "memory": fit_exponent(sizes, [peak(p) for p in pts]),
        }
        out[axis] = ks
    return out


def total(point: dict, key: str) -> float:
    return float(sum(f[key] for f in point["stages"].values()))


def peak(point: dict) -> float:
    return float(max(f["peak_mb"] for f in point["stages"].values()))


def predict(results: dict, res: int, frames: int, views: int) -> dict | None:
    """Full default-length seconds per stage and the peak memory at (res, frames, views) from the separable power
    law fitted per axis around the centre scene: value(centre) × Π_axis (size / centre size)^k. None without the
    centre scene, or without a fitted exponent on an axis the target differs on (never a centre figure relabelled)."""
    center, ks = results["center"], results["exponents"]
    want = {"res": res, "frames": frames, "views": views}
    base = None
    for axis in results["axes"]:
        for p in results["axes"][axis]:
            if p["value"] == center[axis]:
                base = p
    if base is None:
        return None
    for axis in AXES:
        if want[axis] != center[axis]:
            fitted = ks.get(axis, {})
            kinds = ("full_time", "memory")
            if any(fitted.get(st, {}).get(kind) is None for st in results["stages"] for kind in kinds):
                return None

    def scaled(value, stage, kind):
        for axis in AXES:
            k = ks.get(axis, {}).get(stage, {}).get(kind)
            if k is not None and want[axis] != center[axis]:
                value *= (axis_size(axis, want[axis]) / axis_size(axis, center[axis])) ** k
        return value

    seconds = {s: scaled(base["stages"][s]["full_seconds"], s, "full_time") for s in results["stages"]}
    peak_mb = {s: scaled(base["stages"][s]["peak_mb"], s, "memory") for s in results["stages"]}
    return {
        "res": res,
        "frames": frames,
        "views": views,
        "full_seconds": seconds,
        "total_full_seconds": sum(seconds.values()),
        "peak_mb": peak_mb,
        "max_peak_mb": max(peak_mb.values()),
    }


def _fmt_k(k):
    return "–" if k is None else f"{k:.2f}"


def format_tables(results: dict) -> str:
    """Markdown: per axis, stage × size (measured s, full-length s, peak MB) and the fitted exponents; then the
    per-step costs of the iterative loops."""
    lines = []
    ks = results["exponents"]
    for axis in results["axes"]:
        pts = points(results, axis)
        head = ["stage"]
        for p in pts:
            lab = size_label(axis, p["value"])
            head += [f"{lab} s", f"{lab} full s", f"{lab} MB"]
        head += ["k time (full)", "k mem"]
        lines += [f"**{AXIS_LABEL[axis]}** (k: time ∝ sizeᵏ, size = {AXIS_LABEL[axis]})", ""]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for stage in list(results["stages"]) + ["total"]:
            row = [stage if stage != "total" else "**total** (s: sum, MB: max)"]
            for p in pts:
                if stage == "total":
                    row += [f"{total(p, 'seconds'):.1f}", f"{total(p, 'full_seconds'):.0f}", f"{peak(p):.0f}"]
                else:
                    f = p["stages"][stage]
                    full = f"{f['full_seconds']:.1f}" if "loops" in f else "="
                    row += [f"{f['seconds']:.1f}", full, f"{f['peak_mb']:.0f}"]
            k = ks[axis][stage]
            row += [_fmt_k(k["full_time"]), _fmt_k(k["memory"])]
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
    lines += ["**per-step cost of the iterative loops** (ms per step; k: per-step cost ∝ sizeᵏ)", ""]
    head = ["axis", "loop", "steps run / default"]
    first = next(iter(results["axes"]))
    head += [f"size {i + 1}" for i in range(len(points(results, first)))] + ["k"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for axis in results["axes"]:
        pts = points(results, axis)
        for stage, loops in LOOPS.items():
            if stage not in results["stages"]:
                continue
            for label in loops:
                lp = [p["stages"][stage]["loops"][label] for p in pts]
                cells = [
                    f"{size_label(axis, p['value'])}: "
                    + ("–" if q["per_step_s"] is None else f"{1000 * q['per_step_s']:.1f}")
                    for p, q in zip(pts, lp)
                ]
                cells += [""] * (len(head) - 4 - len(cells))
                k = ks[axis][stage]["per_step"][label]
                lines.append(
                    f"| {axis} | {stage}: {label} | {lp[0]['steps']} / {lp[0]['default_steps']} | "
                    + " | ".join(cells)
                    + f" | {_fmt_k(k)} |"
                )
    lines.append("")
    lines.append(f"baseline (interpreter + torch + drops_core.pipeline imports): {results['baseline_mb']:.0f} MB")
    return "\n".join(lines)


def plot(results: dict, path: Path) -> None:
    """Log-log: full default-length time (top) and peak memory (bottom) against size, per stage, per axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import ticker

    axes = list(results["axes"])
    fig, grid = plt.subplots(2, len(axes), figsize=(4.6 * len(axes), 7.4), squeeze=False)
    colors = plt.get_cmap("tab10")
    for j, axis in enumerate(axes):
        pts = points(results, axis)
        sizes = [p["value"] for p in pts]
        for i, stage in enumerate(list(results["stages"]) + ["total"]):
            style = {"color": "k", "lw": 2.2} if stage == "total" else {"color": colors(i % 10), "lw": 1.3}
            if stage == "total":
                t = [total(p, "full_seconds") for p in pts]
                m = [peak(p) for p in pts]
            else:
                t = [p["stages"][stage]["full_seconds"] for p in pts]
                m = [p["stages"][stage]["peak_mb"] for p in pts]
            k = results["exponents"][axis][stage]
            grid[0][j].loglog(sizes, t, "o-", label=f"{stage} (k={_fmt_k(k['full_time'])})", ms=3, **style)
            grid[1][j].loglog(sizes, m, "o-", label=f"{stage} (k={_fmt_k(k['memory'])})", ms=3, **style)
        for r, what in enumerate(("seconds (default-length fits)", "peak RSS (MB)")):
            ax = grid[r][j]
            ax.set_xscale("log", base=2)
            ax.set_xticks(sizes, [size_label(axis, v) for v in sizes])
            ax.minorticks_off()
            ax.set_xlabel(AXIS_LABEL[axis].replace(" (res²)", ""))
            ax.set_ylabel(what)
            if r == 1:  # memory spans a narrow range: plain numbers at linear steps on the log axis
                ax.yaxis.set_major_locator(ticker.MaxNLocator(6))
                ax.yaxis.set_major_formatter(ticker.ScalarFormatter())
                ax.yaxis.set_minor_formatter(ticker.NullFormatter())
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=6, loc="best", framealpha=0.6)
    c = results["center"]
    fig.suptitle(
        f"drops cost per stage (cpu profile, {results['threads']} threads); each axis with the others at "
        f"{c['res']}², {c['frames']} frames, {c['views']} views\nk = log-log slope (resolution: per pixel); "
        "seconds of iterative stages: measured short fit + per-step cost × the remaining default steps",
        fontsize=9,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_order(sizes: dict[str, list[int]], center: dict) -> list[tuple[str, int]]:
    """(axis, value) pairs, the most telling first, so a cut-short run (its JSON is written after every scene)
    still fits every axis: the centre, then each axis's largest size, then the rest, largest first."""
    first = [(a, center[a]) for a in sizes if center[a] in sizes[a]]
    first += [(a, max(vs)) for a, vs in sizes.items() if max(vs) != center[a]]
    rest = [(a, v) for a, vs in sizes.items() for v in vs if (a, v) not in first]
    return first + sorted(rest, key=lambda p: -p[1] / center[p[0]])


def parse_sizes(items, axes) -> dict[str, list[int]]:
    sizes = {a: list(SIZES[a]) for a in axes}
    for it in items or ():
        axis, _, vals = it.partition("=")
        if axis not in AXES or not vals:
            raise SystemExit(f"--sizes expects axis=v1,v2,... with axis one of {', '.join(AXES)}, got {it!r}")
        sizes[axis] = sorted({int(v) for v in vals.split(",")})
    return {a: sizes[a] for a in axes}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--axes", nargs="+", choices=AXES, default=list(AXES))
    ap.add_argument("--sizes", nargs="+", default=None, help="per axis: res=64,128,256 frames=15,30,60 views=32,64,128")
    ap.add_argument("--center", nargs=3, type=int, metavar=("RES", "FRAMES", "VIEWS"), default=None)
    ap.add_argument("--scale", type=float, default=0.1, help="the miniature schedule: step-valued params × this")
    ap.add_argument("--quick", action="store_true", help="tiny scenes and iteration counts (a test)")
    ap.add_argument("--profile", default="cpu")
    ap.add_argument("--set", dest="sets", action="append", default=[], help="extra stage.param=value overrides")
    ap.add_argument("--work", type=Path, default=None, help="store + scenes + outputs (default: a temporary folder)")
    ap.add_argument("--json", type=Path, default=None, help="default: outputs/bench/scaling/scaling.json")
    ap.add_argument("--plot", type=Path, default=None, help="default: next to the JSON, .png")
    ap.add_argument("--replot", type=Path, default=None, help="re-fit, print and draw an earlier --json (no runs)")
    ap.add_argument("--zygote", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.zygote:
        return zygote_main()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.replot:
        results = json.loads(args.replot.read_text())
        report(results, args.json, args.plot or (args.json or args.replot).with_suffix(".png"))
        return 0

    from drops_core.pipeline import load_pipeline

    if args.quick:
        center = dict(QUICK_CENTER)
        sizes = {a: list(QUICK_SIZES[a]) for a in args.axes}
    else:
        center = dict(CENTER)
        sizes = parse_sizes(args.sizes, args.axes)
    if args.center:
        center = dict(zip(AXES, args.center))
    defaults = load_pipeline(profile=args.profile)
    default_steps = {s: copy.deepcopy(defaults.stages[s].params) for s in SCHEDULE}
    sets = (QUICK_SETS if args.quick else scaled_schedule(default_steps, args.scale)) + list(args.sets)
    json_path = args.json or Path("outputs/bench/scaling/scaling.json")
    plot_path = args.plot or json_path.with_suffix(".png")

    temp = args.work is None
    work = Path(tempfile.mkdtemp(prefix="drops-scaling-")) if temp else args.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    store, scenes = work / "store", work / "scenes"
    # the bench's own store, scenes and outputs, never the main ones (children inherit these)
    os.environ.update(DROPS_ARTIFACTS=str(store), DROPS_SCENES=str(scenes), DROPS_OUTPUTS=str(work / "outputs"))
    import torch

    results = {
        "profile": args.profile,
        "sets": sets,
        "scale": None if args.quick else args.scale,
        "quick": args.quick,
        "center": center,
        "threads": torch.get_num_threads(),
        "cpus": os.cpu_count(),
        "load_before": os.getloadavg(),
        "stages": list(defaults.stages),
        "axes": {a: [] for a in sizes},
    }
    zygote = Zygote(work)
    try:
        results["baseline_mb"] = zygote.baseline_mb
        measured: dict[tuple, dict] = {}
        for axis, v in run_order(sizes, center):
            dims = dict(center, **{axis: v})
            key = (dims["res"], dims["frames"], dims["views"])
            if key not in measured:
                scene, gen_s = ensure_scene(scenes, *key)
                load = os.getloadavg()
                log.info(
                    "scene %s (generated in %.0f s), load %.2f %s",
                    scene.name,
                    gen_s,
                    load[0],
                    time.strftime("%H:%M:%S"),
                )
                try:
                    figures = measure_scene(scene, sets, args.profile, store, zygote, default_steps)
                except RuntimeError as e:  # a stage failed on this scene: say so, measure the others
                    log.error("scene %s: %s", scene.name, e)
                    results.setdefault("failed", {})[scene.name] = str(e)
                    measured[key] = None
                else:
                    measured[key] = {"scene": scene.name, "generate_seconds": gen_s, "load_at_start": load}
                    measured[key]["stages"] = figures
            if measured[key] is None:
                continue
            results["axes"][axis].append({"value": v, "size": axis_size(axis, v), **measured[key]})
            json_path.parent.mkdir(parents=True, exist_ok=True)
            json_path.write_text(json.dumps(results, indent=1))  # so far (--replot draws a part)
        results["load_after"] = os.getloadavg()
    finally:
        zygote.close()
        if temp:
            shutil.rmtree(work, ignore_errors=True)
    report(results, json_path, plot_path)
    return 0


def report(results: dict, json_path: Path | None, plot_path: Path) -> None:
    """Fit the exponents and the 256², 60-frame prediction, print the tables, write the JSON and the figure."""
    results["axes"] = {a: pts for a, pts in results["axes"].items() if pts}
    results["exponents"] = exponents(results)
    results["prediction_256_60"] = predict(results, 256, 60, results["center"]["views"])
    print(format_tables(results))
    pred = results["prediction_256_60"]
    if pred is not None:
        print(
            f"\nextrapolated (separable power law, full default-length fits): 256², 60 frames, {pred['views']} views: "
            f"{pred['total_full_seconds'] / 60:.1f} min, peak {pred['max_peak_mb'] / 1024:.2f} GB"
        )
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(results, indent=1))
    plot(results, plot_path)
    for name, err in (results.get("failed") or {}).items():
        print(f"FAILED: scene {name}: {err}")
    print(f"wrote {json_path or '(no JSON)'} and {plot_path}")


if __name__ == "__main__":
    sys.exit(main())

"""The CUDA check's driver (run by bench/gpu_check.sh after its install step; runnable alone):

    python bench/gpu_check.py --out DIR [--dry-run] [--deadline EPOCH] [--parts env,cuda_tests,...]

Parts, each in its own process with its own timeout (a failure or time-out in one does not stop the others):
  env         torch / CUDA / card / gsplat / nvcc versions and the gsplat build record of gpu_check.sh
  cuda_tests  pytest -m cuda, then tests/render/test_gsplat_backend.py
  compare     gsplat (CUDA) against the C++ CPU kernel on the same float32 Gaussians: forward colour / depth / alpha
              and gradients, random and edge cases (drops_core/render/compare.py); without CUDA the same harness
              runs the CPU backends against the dense float64 reference, so the harness itself is exercised
  timings     forward and forward+backward, 20k @ 128², 100k @ 256², 1M @ 512², gsplat and cpp (bench/rasterizer.py)
  demo        drops run demo --profile paper with the budget overrides below: per-stage times, test PSNR / EPE
Everything lands in DIR/gpu_check.json and DIR/gpu_check.md (write_report, below), rewritten after every part (a
killed run keeps what finished). Without CUDA (or with --dry-run) the gsplat parts say "no CUDA device" and the demo
runs a tiny budget.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PARTS = ("env", "cuda_tests", "compare", "timings", "demo")
PART_TIMEOUT = {"env": 60, "cuda_tests": 90, "compare": 90, "timings": 90, "demo": 300}
TIMING_SIZES = "20000:128,100000:256,1000000:512"
# The paper profile at a budget that fits the device check (the Appendix's 30k / 5k / 50k iterations do not);
# virtual_stereo's FoundationStereo needs a checkpoint drops cannot download: the render provider stands in.
DEMO_SET = [
    "dmp_fit.iterations=2000",
    "prescan_3dgs.iterations=2500",
    "canonical_refine.iterations=1000",
    "virtual_stereo.provider=render",
]
DEMO_SET_DRY = [
    "dmp_fit.iterations=5",
    "dmp_fit.warm_iterations=5",
    "prescan_3dgs.iterations=20",
    "prescan_3dgs.init_points=20000",
    "canonical_refine.iterations=5",
    "virtual_stereo.provider=render",
    "virtual_stereo.resolution=128",
]
NO_CUDA = "no CUDA device"


def say(msg: str) -> None:
    print(f"[gpu_check {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def cuda_ready() -> bool:
    import torch

    return torch.cuda.is_available()


def gsplat_broken(args) -> str | None:
    """Why gsplat cannot run here (dry run, or gpu_check.sh's build record says it failed), else None: a part that
    called it anyway would start the minutes-long JIT build again and run into its timeout."""
    if args.dry_run:
        return NO_CUDA
    build = Path(args.out) / "gsplat_build.json"
    rec = json.loads(build.read_text()) if build.is_file() else {"ok": True}
    return None if rec.get("ok") else f"gsplat CUDA build failed: {rec.get('message')}"


class Recorder:
    """A part's result dict, rewritten to ``path`` on every ``set`` so a killed part leaves what it had."""

    def __init__(self, path: Path):
        self.path, self.data = path, {}

    def set(self, key, value):
        self.data[key] = value
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.data, indent=1, default=str))
        tmp.replace(self.path)


# ------------------------------------------------------------------------------------------------ parts
def part_env(args, rec: Recorder) -> None:
    import platform

    import torch

    from drops_core.render import gsplat_backend

    rec.set("python", platform.python_version())
    rec.set("torch", torch.__version__)
    rec.set("torch_cuda", torch.version.cuda)
    rec.set("cuda_available", torch.cuda.is_available())
    rec.set("cpu_threads", torch.get_num_threads())
    if torch.cuda.is_available():
        p = torch.cuda.get_device_properties(0)
        rec.set("device", f"{p.name}, {p.total_memory / 2**30:.0f} GiB, sm_{p.major}{p.minor}")
    else:
        rec.set("device", NO_CUDA)
        say(f"{NO_CUDA}: the gsplat parts are skipped, the CPU-side parts run")
    gs = gsplat_backend._load()
    rec.set("gsplat", getattr(gs, "__version__", None) if gs else f"not importable ({gsplat_backend._import_error})")
    rec.set("nvcc", _output_line(["nvcc", "--version"], "release"))
    build = Path(args.out) / "gsplat_build.json"
    rec.set("gsplat_build", json.loads(build.read_text()) if build.is_file() else "not run (dry run or no CUDA)")


def _output_line(cmd, word: str):
    """The first line of ``cmd``'s output containing ``word`` (None if it fails or has none)."""
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=20).stdout.splitlines()
    except (OSError, subprocess.SubprocessError):
        return None
    return next((line.strip() for line in out if word in line), None)


def part_cuda_tests(args, rec: Recorder) -> None:
    broken = gsplat_broken(args)
    if broken and broken != NO_CUDA:
        rec.set("skipped", broken)
        return
    gsplat = "tests/render/test_gsplat_backend.py"
    runs = {"pytest -m cuda": ["-m", "cuda"], gsplat: [gsplat]}
    for name, extra in runs.items():
        cmd = [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-rs",
            "-p",
            "no:cacheprovider",
            "--continue-on-collection-errors",
            *extra,
        ]
        say(f"cuda_tests: {' '.join(cmd[2:])}")
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        lines = proc.stdout.strip().splitlines()
        print("\n".join(lines[-15:]), flush=True)
        rec.set(
            name, {"rc": proc.returncode, "summary": lines[-1] if lines else proc.stderr[-300:], "tail": lines[-15:]}
        )
    bad = [n for n, r in rec.data.items() if r["rc"] not in (0, 5)]  # 5: nothing collected
    if bad:
        raise RuntimeError(f"tests failed: {', '.join(bad)}")


def _compare_pairs(broken: str | None):
    if not broken:
        return [("gsplat", "cuda", "cpp", "cpu")]
    return [("cpp", "cpu", "reference", "cpu"), ("torch", "cpu", "cpp", "cpu")]


def part_compare(args, rec: Recorder) -> None:
    import torch

    from drops_core.render import compare

    cases = [(c, 3) for c in compare.CASE_KINDS] + [("all", 70)]  # D=70: gsplat's channel chunks and padding
    bg = {3: torch.tensor([0.2, 0.5, 0.9])}
    rows = []
    broken = gsplat_broken(args)
    if broken:
        rec.set("note", f"{broken}: the harness runs the CPU backends against the dense float64 reference instead")
        say(rec.data["note"])
    for cand, cdev, base, bdev in _compare_pairs(broken):
        for case, d in cases:
            s = compare.case_scene(case, d=d, n=800 if d == 3 else 240)
            b = bg.get(d, torch.linspace(0.1, 0.9, d))
            ref = compare.render_with_grads(compare.renderer(base), s, b, device=bdev)
            got = compare.render_with_grads(compare.renderer(cand), s, b, device=cdev)
            err = compare.compare_renders(got, ref)
            bad = compare.failures(err)
            rows.append(
                {
                    "case": case,
                    "D": d,
                    "n": int(s["means"].shape[0]),
                    "candidate": f"{cand} ({cdev})",
                    "baseline": f"{base} ({bdev})",
                    "errors": err,
                    "failures": bad,
                }
            )
            worst = max(err["grads"].items(), key=lambda kv: kv[1]["rel_l2"])
            say(
                f"compare {cand} vs {base} {case} D={d}: colour max {err['features']['max_abs']:.2e}, "
                f"worst grad {worst[0]} {worst[1]['rel_l2']:.2e} -> {'ok' if not bad else '; '.join(bad)}"
            )
            rec.set("rows", rows)
    rec.set("tolerances", compare.TOLERANCES)
    n_bad = sum(1 for r in rows if r["failures"])
    if n_bad:
        raise RuntimeError(f"{n_bad} of {len(rows)} comparisons beyond tolerance (table above)")


def part_timings(args, rec: Recorder) -> None:
    broken = gsplat_broken(args)
    if broken:
        rec.set("note", f"{broken}: cpp only")
    sizes = [tuple(int(x) for x in item.split(":")) for item in args.timing_sizes.split(",")]
    rows = []
    for backend in ["cpp"] if broken else ["gsplat", "cpp"]:  # gsplat first: it is quick
        for n, size in sizes:
            reps = args.reps if backend == "gsplat" or n * size * size <= 1e11 else 1  # cpp at 1M @ 512²: 1
            cmd = [
                sys.executable,
                str(ROOT / "bench" / "rasterizer.py"),
                "--one",
                str(n),
                str(size),
                backend,
                "1",
                "--reps",
                str(reps),
            ]
            say(f"timings: {backend} N={n} {size}x{size} (reps {reps})")
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                row = {"n": n, "size": size, "backend": backend, "error": (proc.stderr.strip() or "failed")[-400:]}
            else:
                row = json.loads(proc.stdout.strip().splitlines()[-1]) | {"reps": reps}
            say(f"  -> {row.get('fwd', '-')} s fwd, {row.get('fwdbwd', '-')} s fwd+bwd, {row.get('error', '')}")
            rows.append(row)
            rec.set("rows", rows)


def part_demo(args, rec: Recorder) -> None:
    broken = gsplat_broken(args)
    if broken and broken != NO_CUDA:
        rec.set("skipped", f"{broken}: the paper profile renders with gsplat on CUDA")
        return
    overrides = args.demo_set or (DEMO_SET_DRY if args.dry_run else DEMO_SET)
    work = Path(args.work).resolve()
    env = dict(
        os.environ,
        DROPS_ARTIFACTS=str(work / "artifacts"),
        DROPS_OUTPUTS=str(work / "outputs"),
        PYTHONPATH=f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
    )
    scenes = Path(env.get("DROPS_SCENES", ROOT / "scenes"))
    env["DROPS_SCENES"] = str(scenes.resolve())
    drops = [sys.executable, "-m", "drops_core.cli"]
    if not (scenes / "demo" / "scene.json").is_file():
        say(f"demo: {scenes / 'demo'} missing -> drops prepare demo")
        _stream(drops + ["prepare", "demo", "--out", str(scenes / "demo")], env)
    until = [] if _importable("imageio_ffmpeg") else ["--until", "evaluate"]  # export writes MP4s through it
    cmd = drops + ["run", "demo", "--profile", "paper"] + [a for o in overrides for a in ("--set", o)] + until
    rec.set("command", " ".join(["drops"] + cmd[3:]))
    rec.set("dry_run_budget", bool(args.dry_run and not args.demo_set))
    t0 = time.time()
    stages, tail = {}, []
    rc = _stream(cmd, env, on_line=lambda line: _stage_time(line, stages, tail, rec))
    rec.set("rc", rc)
    rec.set("wall_s", time.time() - t0)
    metrics = work / "outputs" / "demo" / "metrics.json"
    if rc == 0 and metrics.is_file():
        m = json.loads(metrics.read_text())
        rec.set("metrics", {k: m.get(k) for k in ("psnr", "ssim", "psnr_full", "epe", "delta_0.05", "delta_0.1")})
        rec.set("ceilings", m.get("ceilings"))
    if rc != 0:
        raise RuntimeError(f"drops run exited {rc}; its last lines:\n" + "".join(tail[-12:]))


def _stage_time(line: str, stages: dict, tail: list, rec: Recorder) -> None:
    """Collect a stage's seconds from the run's output: "[stage] done in X s" as it runs, and the closing summary's
    cached stages (their seconds read from the artifact's manifest.json, marked "cached")."""
    tail.append(line)
    done = re.search(r"\[([a-z0-9_]+)\] done in ([0-9.]+) s", line)
    cached = re.match(r"\s+([a-z0-9_]+)\s+cached\s+(\S+)\s*$", line)
    if done:
        stages[done.group(1)] = float(done.group(2))
    elif cached:
        manifest = Path(cached.group(2)) / "manifest.json"
        sec = json.loads(manifest.read_text()).get("seconds") if manifest.is_file() else None
        stages[f"{cached.group(1)} (cached)"] = sec
    else:
        return
    rec.set("stage_seconds", dict(stages))


def _importable(name: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(name) is not None


def _stream(cmd, env, on_line=None) -> int:
    """Run ``cmd``, echoing its output line by line (progress); returns its exit code."""
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    for line in proc.stdout:
        print("   " + line.rstrip(), flush=True)
        if on_line:
            on_line(line)
    return proc.wait()


PART_FUNCS = {
    "env": part_env,
    "cuda_tests": part_cuda_tests,
    "compare": part_compare,
    "timings": part_timings,
    "demo": part_demo,
}


# ------------------------------------------------------------------------------------------------ orchestration
def run_part(name: str, args, timeout: float) -> dict:
    """Run one part in a child process (own timeout); returns {status, seconds, result, error?}."""
    result = Path(args.work) / f"part_{name}.json"
    result.unlink(missing_ok=True)
    cmd = [
        sys.executable,
        __file__,
        "--part",
        name,
        "--result",
        str(result),
        "--out",
        args.out,
        "--work",
        args.work,
        "--timing-sizes",
        args.timing_sizes,
        "--reps",
        str(args.reps),
    ] + (["--dry-run"] if args.dry_run else [])
    cmd += [a for o in (args.demo_set or []) for a in ("--demo-set", o)]
    say(f"part {name}: start (timeout {timeout:.0f} s)")
    t0 = time.time()
    proc = subprocess.Popen(cmd, cwd=ROOT, start_new_session=True)
    try:
        rc = proc.wait(timeout=max(timeout, 1))
        status = "ok" if rc == 0 else "failed"
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, 9)
        proc.wait()
        rc, status = None, "timeout"
    out = {"status": status, "rc": rc, "seconds": round(time.time() - t0, 1), "timeout_s": round(timeout)}
    out["result"] = json.loads(result.read_text()) if result.is_file() else {}
    err = out["result"].pop("_error", None)
    if err:
        out["error"] = err
    say(f"part {name}: {status} in {out['seconds']} s" + (f" ({err.splitlines()[-1]})" if err else ""))
    return out


def child(args) -> int:
    """``--part NAME``: run that part, recording into ``--result``; an exception is recorded, exit 1."""
    rec = Recorder(Path(args.result))
    try:
        PART_FUNCS[args.part](args, rec)
        return 0
    except Exception:  # noqa: BLE001 - the report says what broke; the other parts go on
        import traceback

        rec.set("_error", traceback.format_exc()[-2000:])
        return 1


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="outputs/gpu_check", help="report folder (gpu_check.json, gpu_check.md)")
    ap.add_argument("--work", default=None, help="scratch folder: the demo's artifact store (default OUT/work)")
    ap.add_argument("--dry-run", action="store_true", help="CPU only (automatic without CUDA)")
    ap.add_argument("--parts", default=",".join(PARTS))
    ap.add_argument("--deadline", type=float, default=None, help="epoch seconds by which every part must end")
    ap.add_argument("--timing-sizes", default=TIMING_SIZES, help="comma list of N:size")
    ap.add_argument("--reps", type=int, default=5, help="timed repetitions (after one warm-up)")
    ap.add_argument("--demo-set", action="append", default=None, help="replace the demo's --set overrides")
    ap.add_argument("--part", help=argparse.SUPPRESS)
    ap.add_argument("--result", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    args.work = args.work or str(Path(args.out) / "work")
    return args


# -- the report: gpu_check.json (everything measured) and gpu_check.md (the tables), from the dict main() builds:
# {"started", "finished", "dry_run", "parts": {name: {"status", "seconds", "result", ...}}}


def _f(v, fmt="{:.3g}") -> str:
    return "-" if v is None else (fmt.format(v) if isinstance(v, (int, float)) else str(v))


def _env_lines(env: dict) -> list[str]:
    keys = ("device", "torch", "torch_cuda", "gsplat", "nvcc", "python", "cpu_threads")
    lines = [f"- {k}: {_f(env.get(k), '{}')}" for k in keys if k in env]
    build = env.get("gsplat_build")
    if isinstance(build, dict):
        lines.append(
            f"- gsplat CUDA build: {'ok' if build.get('ok') else 'FAILED'} in {_f(build.get('seconds'))} s "
            f"(arch {build.get('arch', '-')}){'; ' + build['message'] if build.get('message') else ''}"
        )
    elif build:
        lines.append(f"- gsplat CUDA build: {build}")
    return lines


def _compare_lines(res: dict) -> list[str]:
    rows = res.get("rows") or []
    if not rows:
        return []
    out = [
        f"Tolerances: {json.dumps(res.get('tolerances', {}))}",
        "",
        "| case | D | N | candidate | baseline | colour max abs | alpha max abs | depth·α max abs | depth max abs "
        "| worst grad rel L2 | verdict |",
        "|" + "---|" * 11,
    ]
    for r in rows:
        e = r["errors"]
        name, g = max(e["grads"].items(), key=lambda kv: kv[1]["rel_l2"]) if e["grads"] else ("-", {})
        verdict = "ok" if not r["failures"] else "FAIL: " + "; ".join(r["failures"])
        out.append(
            f"| {r['case']} | {r['D']} | {r['n']} | {r['candidate']} | {r['baseline']} "
            f"| {_f(e['features']['max_abs'])} | {_f(e['alpha']['max_abs'])} "
            f"| {_f(e['depth_x_alpha']['max_abs'])} | {_f(e['depth']['max_abs'])} "
            f"| {_f(g.get('rel_l2'))} ({name}) | {verdict} |"
        )
    return out


def _timing_lines(res: dict) -> list[str]:
    rows = res.get("rows") or []
    if not rows:
        return []
    out = ["| N | H×W | backend | fwd s (median) | fwd+bwd s (median) | reps | peak MiB |", "|" + "---|" * 7]
    for r in rows:
        if "error" in r:
            out.append(f"| {r['n']} | {r['size']}² | {r['backend']} | error: {r['error'].splitlines()[-1]} | | | |")
            continue
        out.append(
            f"| {r['n']} | {r['size']}² | {r['backend']} | {_f(r.get('fwd'), '{:.4f}')} "
            f"| {_f(r.get('fwdbwd'), '{:.4f}')} | {r.get('reps', '-')} | {_f(r.get('peak_mib'), '{:.0f}')} |"
        )
    return out


def _demo_lines(res: dict) -> list[str]:
    out = (
        [f"`{res['command']}`" + (" (dry-run budget)" if res.get("dry_run_budget") else ""), ""]
        if res.get("command")
        else []
    )
    stages = res.get("stage_seconds") or {}
    if stages:
        out += ["| stage | seconds |", "|---|---|"] + [f"| {k} | {_f(v, '{:.1f}')} |" for k, v in stages.items()]
        out += [f"| total (stages) | {sum(v for v in stages.values() if v is not None):.1f} |", ""]
    m = res.get("metrics") or {}
    if m:
        out.append("Test metrics: " + ", ".join(f"{k} {_f(v, '{:.4g}')}" for k, v in m.items()))
    return out


def _tests_lines(res: dict) -> list[str]:
    return [f"- `{name}`: {r.get('summary')} (exit {r.get('rc')})" for name, r in res.items() if isinstance(r, dict)]


SECTIONS = {
    "env": ("Environment", _env_lines),
    "cuda_tests": ("cuda tests", _tests_lines),
    "compare": ("gsplat against the CPU kernel", _compare_lines),
    "timings": ("Rasteriser timings", _timing_lines),
    "demo": ("Paper profile, demo scene", _demo_lines),
}


def report_markdown(report: dict) -> str:
    parts = report.get("parts", {})
    lines = [
        "# drops GPU check",
        "",
        f"Started {report.get('started', '-')}, finished {report.get('finished', '-')}"
        + ("; DRY RUN (no CUDA device: install skipped, CPU-side parts only)" if report.get("dry_run") else ""),
        "",
        "| part | status | seconds |",
        "|---|---|---|",
    ]
    lines += [f"| {n} | {p.get('status')} | {_f(p.get('seconds'), '{}')} |" for n, p in parts.items()]
    for name, p in parts.items():
        title, fmt = SECTIONS.get(name, (name, lambda r: []))
        res = p.get("result") or {}
        lines += ["", f"## {title}", ""] + [f"{k.capitalize()}: {res[k]}" for k in ("skipped", "note") if k in res]
        lines += fmt(res)
        if p.get("error"):
            lines += ["", "Error:", "```", p["error"].strip()[-1500:], "```"]
    return "\n".join(lines) + "\n"


def write_report(report: dict, out_dir) -> tuple[Path, Path]:
    """Write ``gpu_check.json`` and ``gpu_check.md`` into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    js, md = out / "gpu_check.json", out / "gpu_check.md"
    js.write_text(json.dumps(report, indent=1, default=str))
    md.write_text(report_markdown(report))
    return js, md


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.part:
        return child(args)
    Path(args.work).mkdir(parents=True, exist_ok=True)
    if not args.dry_run and not cuda_ready():
        say(f"{NO_CUDA}: dry run (CPU-side parts only)")
        args.dry_run = True
    report = {
        "started": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "dry_run": args.dry_run,
        "parts": {},
    }
    deadline = args.deadline or (time.time() + sum(PART_TIMEOUT.values()))
    for name in [p for p in args.parts.split(",") if p]:
        left = deadline - time.time()
        if left < 5:
            report["parts"][name] = {"status": "skipped", "error": "no time left before the deadline"}
            say(f"part {name}: skipped (deadline)")
            continue
        report["parts"][name] = run_part(name, args, min(PART_TIMEOUT[name], left))
        report["finished"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        write_report(report, args.out)  # after every part: a killed run keeps what finished
    js, md = write_report(report, args.out)
    say(f"report: {js} and {md}")
    return 0 if all(p["status"] == "ok" for p in report["parts"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())

"""The CUDA check's report: gpu_check.json (everything measured) and gpu_check.md (the tables), from the dict that
bench/gpu_check.py builds: {"started", "finished", "dry_run", "parts": {name: {"status", "seconds", "result", ...}}}.
"""

from __future__ import annotations

import json
from pathlib import Path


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

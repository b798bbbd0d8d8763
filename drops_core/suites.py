"""Benchmarks: run scenes × variants through the Runner (cached runs reuse their artifacts), collect each run's
evaluate ``metrics.json`` and write ``results.parquet`` and ``results.md`` (the paper's table layout).

Suite YAML::

    name: ablations            # optional, default: the file's stem
    profile: cpu               # params profile of pipeline.yaml
    pipeline: null             # optional pipeline.yaml (relative to the suite file)
    until: evaluate            # the stage whose artifact holds metrics.json
    scenes: [demo]
    variants:                  # name: --set overrides (list of "STAGE.PARAM=VALUE", or a mapping)
      ours: []
      w/o DMP, w/ MLP: [dmp_fit.motion=mlp]

``time_s`` of a run is the compute time of its stages as recorded in their manifests (what the run cost, even when
this invocation reused it from the cache); ``wall_s`` is this invocation's wall-clock time.

``drops bench`` (:func:`run_suite_file`) and ``drops batch --executor inline`` (:mod:`drops_core.batch`) both run a
suite's scenes × variants in this process and measure each run the same way (:func:`measure_run`), but they are
different jobs. bench is the quick measurement: a scene another run holds is a failure (no queueing behind it), so
is a run whose ``until`` stage (default ``evaluate``) wrote no metrics.json, an error other than a DropsError stops
it, and the table is written once, at the end, into ``outputs/bench/<suite>/``. batch is the resumable job runner
(inline only for debugging its jobs): pairs whose stages are all cached are collected first, a job waits for a held
scene, any exception becomes a failed row with its traceback (``failures.log``), the results are rewritten after
every job with one line per job, into ``outputs/batch/<suite>/``, and ``until`` defaults to the pipeline's last
stage when it has no ``evaluate``.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import yaml

from drops_core.errors import DropsError, InputError
from drops_core.scene.spec import SAFE_NAME_RULE, is_safe_name

METRICS = ("psnr", "ssim", "lpips", "clip", "epe", "delta_0.05", "delta_0.1")
EXTRA_METRICS = ("psnr_full", "ssim_full", "epe_vis", "delta_0.05_vis", "delta_0.1_vis")
HEADERS = {
    "psnr": "PSNR ↑",
    "ssim": "SSIM ↑",
    "lpips": "LPIPS ↓",
    "clip": "CLIP ↑",
    "epe": "EPE ↓",
    "delta_0.05": "δ0.05 ↑",
    "delta_0.1": "δ0.1 ↑",
}
LOWER_IS_BETTER = {"lpips", "epe"}

RESULT_SCHEMA = pa.schema(
    [
        ("suite", pa.string()),
        ("scene", pa.string()),
        ("variant", pa.string()),
        ("overrides", pa.string()),
        ("profile", pa.string()),
    ]
    + [(m, pa.float64()) for m in METRICS + EXTRA_METRICS]
    + [
        ("time_s", pa.float64()),
        ("wall_s", pa.float64()),
        ("stages_ran", pa.int32()),
        ("evaluate_artifact", pa.string()),
        ("error", pa.string()),
    ]
)


@dataclass
class Suite:
    name: str
    scenes: list[str]
    variants: dict[str, list[str]]
    profile: str = "cpu"
    pipeline: Path | None = None
    until: str = "evaluate"


def _overrides(name, v) -> list[str]:
    if v is None:
        return []
    if isinstance(v, dict):
        return [f"{k}={json.dumps(x) if not isinstance(x, str) else x}" for k, x in v.items()]
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, list):
        raise InputError(f"variant '{name}': expected a list of STAGE.PARAM=VALUE overrides, got {v!r}")
    out = []
    for s in v:
        s = str(s).strip()
        s = s[len("--set") :].strip() if s.startswith("--set") else s
        out.append(s)
    return out


def load_suite(path) -> Suite:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"bench suite not found: {path}")
    try:
        d = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise InputError(f"bench suite {path} is not valid YAML: {e}") from e
    scenes = d.get("scenes")
    if not scenes or not isinstance(scenes, list):
        raise InputError(f"bench suite {path}: 'scenes' must be a non-empty list")
    variants = d.get("variants") or {"default": []}
    if not isinstance(variants, dict):
        raise InputError(f"bench suite {path}: 'variants' must be a mapping name -> overrides")
    pipe = d.get("pipeline")
    name = str(d.get("name") or path.stem)
    if not is_safe_name(name):  # it names the results folder: nothing may land outside outputs/
        raise InputError(f"bench suite {path}: name {ascii(name)} is not allowed: use {SAFE_NAME_RULE}")
    return Suite(
        name=name,
        scenes=[str(s) for s in scenes],
        variants={str(k): _overrides(k, v) for k, v in variants.items()},
        profile=str(d.get("profile", "cpu")),
        pipeline=None if pipe is None else (path.parent / pipe).resolve(),
        until=str(d.get("until", "evaluate")),
    )


def _num(v):
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def run_one(
    scene: str, variant: str, overrides: list[str], suite: Suite, store=None, show_progress=False, log=None
) -> dict:
    """Run one scene × variant up to ``suite.until``; returns a results row (errors are recorded, not raised)."""
    from drops_core.pipeline import Runner, load_pipeline

    row = {
        "suite": suite.name,
        "scene": scene,
        "variant": variant,
        "overrides": " ".join(overrides),
        "profile": suite.profile,
        "error": None,
        "evaluate_artifact": None,
        "stages_ran": 0,
    }
    t0 = time.time()
    try:
        cfg = load_pipeline(suite.pipeline, profile=suite.profile, overrides=overrides)
        r = Runner(cfg, scene, store=store, show_progress=show_progress)
        summary = r.run(until=suite.until)
        row.update(measure_run(r, summary, suite.until))
        art = r.artifact(suite.until)
        if not (art / "metrics.json").is_file():
            raise DropsError(f"stage '{suite.until}' wrote no metrics.json ({art})")
    except DropsError as e:
        row["error"] = str(e)
        if log:
            log.error("bench %s / %s failed: %s", scene, variant, e)
    row["wall_s"] = time.time() - t0
    return row


def measure_run(r, summary: dict, until: str | None) -> dict:
    """The measured columns of a results row (``drops bench`` and every ``drops batch`` job) for a finished run of
    runner ``r`` (``summary``: what :meth:`Runner.run` returned): ``stages_ran``, ``time_s`` (the stages' recorded
    compute seconds) and, for stage ``until``, ``evaluate_artifact`` and the metrics of its metrics.json (none
    without the file)."""
    out = {"stages_ran": sum(1 for v in summary.values() if not v["cached"]), "time_s": r.recorded_seconds(summary)}
    if until is None:
        return out
    art = r.artifact(until)
    out["evaluate_artifact"] = str(art)
    if (art / "metrics.json").is_file():
        metrics = json.loads((art / "metrics.json").read_text())
        out.update({k: _num(metrics.get(k)) for k in METRICS + EXTRA_METRICS})
    return out


def run_suite(suite: Suite, store=None, show_progress=False, log=None) -> list[dict]:
    rows = []
    for scene in suite.scenes:
        for variant, ov in suite.variants.items():
            if log:
                log.info("bench %s: scene %s, variant %s %s", suite.name, scene, variant, ov)
            rows.append(run_one(scene, variant, ov, suite, store, show_progress, log))
    return rows


def _cell(v, k=None):
    if v is None:
        return "n/a"
    return f"{v:.2f}" if k == "psnr" else (f"{v:.1f}" if k == "time_s" else f"{v:.3f}")


def _table(rows: list[dict], label_key: str = "variant") -> list[str]:
    cols = list(METRICS) + ["time_s"]
    best = {}
    for k in METRICS:
        vals = [r.get(k) for r in rows if r.get(k) is not None]
        if len(vals) >= 2:
            best[k] = min(vals) if k in LOWER_IS_BETTER else max(vals)
    out = ["| Method | " + " | ".join(HEADERS.get(c, "time (s)") for c in cols) + " |", "|" + "---|" * (len(cols) + 1)]
    for r in rows:
        cells = []
        for c in cols:
            s = _cell(r.get(c), c)
            if c in best and r.get(c) == best[c]:
                s = f"**{s}**"
            cells.append(s)
        name = r[label_key] + (" (failed)" if r.get("error") else "")
        out.append(f"| {name} | " + " | ".join(cells) + " |")
    return out


def results_markdown(rows: list[dict], suite_name: str) -> str:
    lines = [
        f"# Bench: {suite_name}",
        "",
        "PSNR/SSIM/LPIPS masked with GT masks (foreground), CLIP on full images; EPE in metres and δ over all "
        "frames (occluded included). n/a = not computed (no checkpoint / no GT). time = stage compute seconds.",
        "",
    ]
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    for s in scenes:
        lines += [f"## {s}", ""] + _table([r for r in rows if r["scene"] == s]) + [""]
    if len(scenes) > 1:
        mean_rows = []
        for v in dict.fromkeys(r["variant"] for r in rows):
            rs = [r for r in rows if r["variant"] == v]
            m = {"variant": v, "error": any(r.get("error") for r in rs) or None}
            for k in list(METRICS) + ["time_s"]:
                vals = [r.get(k) for r in rs]
                m[k] = None if any(x is None for x in vals) else sum(vals) / len(vals)
            mean_rows.append(m)
        lines += ["## Mean over scenes", ""] + _table(mean_rows) + [""]
    errs = [r for r in rows if r.get("error")]
    if errs:
        lines += ["## Failures", ""] + [f"- {r['scene']} / {r['variant']}: {r['error']}" for r in errs] + [""]
    return "\n".join(lines)


def write_results(
    rows: list[dict], out_dir, suite_name: str, schema: pa.Schema = RESULT_SCHEMA, markdown=results_markdown
) -> tuple[Path, Path]:
    """``results.parquet`` (the ``schema`` columns of ``rows``; missing values null) and ``results.md``
    (``markdown(rows, suite_name)``) in ``out_dir``."""
    from drops_core.io import write_table
    from drops_core.io.publish import publish_text, publishing

    out = Path(out_dir)
    cols = {f.name: [r.get(f.name) for r in rows] for f in schema}
    pq, md = out / "results.parquet", out / "results.md"
    with publishing(pq, out) as tmp:
        write_table(tmp, cols, schema)
    publish_text(md, markdown(rows, suite_name), out)
    return pq, md


def default_out_dir(suite: Suite) -> Path:
    from drops_core.pipeline.runner import outputs_root

    return outputs_root() / "bench" / suite.name


def run_suite_file(path, out_dir=None, log=None) -> tuple[list[dict], Path, Path]:
    """``drops bench``: the suite at ``path`` run in this process (:func:`run_suite`), its results written into
    ``out_dir`` (default ``outputs/bench/<suite name>/``). Returns the rows and the paths of results.parquet and
    results.md."""
    suite = load_suite(path)
    rows = run_suite(suite, log=log)
    pq, md = write_results(rows, Path(out_dir) if out_dir else default_out_dir(suite), suite.name)
    return rows, pq, md

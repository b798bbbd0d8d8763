"""The motion fit on several scenes against their references: one table row per scene, mean and worst.

For each scene (a name under $DROPS_SCENES or a path) it reads the cached `dmp_fit` and `evaluate` artifacts of the
current pipeline (run them first: `drops run SCENE`, or pass --run), so the figures are those `drops run` gives:
test masked PSNR, its motion-oracle and static references and the gap to the oracle, EPE (cm) against its
references, δ0.05, the mean PSNR of the last third of the frames against the oracle's there, the frame-0 shift
against one grid footprint, the first / last total loss, and the fit time.

Usage: .venv/bin/python bench/motion_scenes.py SCENE... [--set stage.param=value]... [--run]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from drops_core.pipeline import Runner, load_pipeline

HEAD = (
    "| scene | PSNR | oracle | static | gap to oracle (dB) | EPE (cm) | oracle EPE | static EPE | δ0.05 | "
    "last third: PSNR / oracle | frame-0 shift / footprint (mm) | loss first → last | fit s |"
)


def last_third(evaluate_dir: Path) -> tuple[float, float | None]:
    """Mean test masked PSNR of the fit and of the motion oracle over the last third of the frames (per_view)."""
    import numpy as np

    from drops_core.io import read_table

    pv = read_table(evaluate_dir / "per_view.parquet").to_pydict()
    frame = np.asarray(pv["frame"])
    late = frame >= (2 * (frame.max() + 1)) // 3
    oracle = pv.get("psnr_motion_oracle")
    return float(np.nanmean(np.asarray(pv["psnr"], float)[late])), (
        None if oracle is None else float(np.nanmean(np.asarray(oracle, float)[late]))
    )


def scene_row(scene: str, overrides: list[str], run: bool) -> dict:
    r = Runner(load_pipeline(profile="cpu", overrides=overrides), scene, show_progress=False)
    if run:
        r.run(until="evaluate")
    for stage in ("dmp_fit", "evaluate"):
        if not (r.artifact(stage) / "manifest.json").is_file():
            raise SystemExit(
                f"{scene}: no {stage} artifact for the current pipeline ({r.artifact(stage)}); run "
                f"`drops run {scene}` first or pass --run"
            )
    m = json.loads((r.artifact("evaluate") / "metrics.json").read_text())
    fit = json.loads((r.artifact("dmp_fit") / "fit.json").read_text())
    refs = m.get("ceilings", {})
    late, late_oracle = last_third(r.artifact("evaluate"))
    oracle, static = refs.get("motion_oracle", {}), refs.get("static", {})
    return {
        "scene": r.scene.name,
        "psnr": m["psnr"],
        "oracle_psnr": oracle.get("psnr"),
        "static_psnr": static.get("psnr"),
        "epe": m["epe"],
        "oracle_epe": oracle.get("epe"),
        "static_epe": static.get("epe"),
        "delta_0.05": m["delta_0.05"],
        "late": late,
        "late_oracle": late_oracle,
        "shift": fit["frame0_shift_median"],
        "footprint": fit["grid_footprint_median"],
        "loss_first": fit["loss_first"],
        "loss_last": fit["loss_last"],
        "diverged": fit["diverged"],
        "fit_seconds": fit["fit_seconds"] + (fit.get("warm_start_seconds") or 0.0),
    }


def _f(v, fmt):
    return "n/a" if v is None or isinstance(v, str) else format(v, fmt)


def markdown(rows: list[dict]) -> str:
    lines = [HEAD, "| " + " | ".join(["---"] * (HEAD.count("|") - 1)) + " |"]
    for r in rows:
        gap = None if r["oracle_psnr"] is None else r["oracle_psnr"] - r["psnr"]
        lines.append(
            f"| {r['scene']} | {_f(r['psnr'], '.2f')} | {_f(r['oracle_psnr'], '.2f')} | {_f(r['static_psnr'], '.2f')} "
            f"| {_f(gap, '.2f')} | {_f(100 * r['epe'], '.2f')} | {_f(r['oracle_epe'] and 100 * r['oracle_epe'], '.2f')}"
            f" | {_f(r['static_epe'] and 100 * r['static_epe'], '.2f')} | {_f(r['delta_0.05'], '.3f')} "
            f"| {_f(r['late'], '.2f')} / {_f(r['late_oracle'], '.2f')} "
            f"| {1000 * r['shift']:.1f} / {1000 * r['footprint']:.1f} | {r['loss_first']:.3g} → {r['loss_last']:.3g} "
            f"| {r['fit_seconds']:.0f} |"
        )
    return "\n".join(lines)


def summary(rows: list[dict]) -> str:
    """Mean and worst of PSNR, gap to the oracle, EPE and δ0.05 over the rows."""
    import numpy as np

    gaps = [r["oracle_psnr"] - r["psnr"] for r in rows if r["oracle_psnr"] is not None]
    psnr, epe, delta = ([r[k] for r in rows] for k in ("psnr", "epe", "delta_0.05"))
    return (
        f"mean / worst: PSNR {np.mean(psnr):.2f} / {min(psnr):.2f} dB, gap to oracle {np.mean(gaps):.2f} / "
        f"{max(gaps):.2f} dB, EPE {100 * np.mean(epe):.2f} / {100 * max(epe):.2f} cm, δ0.05 {np.mean(delta):.3f} "
        f"/ {min(delta):.3f}; diverged: {sum(r['diverged'] for r in rows)} of {len(rows)}"
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--run", action="store_true", help="run the pipeline up to evaluate first (cached stages reused)")
    a = ap.parse_args(argv)
    rows = [scene_row(s, a.overrides, a.run) for s in a.scenes]
    print(markdown(rows))
    print()
    print(summary(rows))


if __name__ == "__main__":
    main()

"""The canonical grid model against the pre-scan 3DGS it comes from, on several scenes: one row per scene.

For each scene it reads the cached `canonical_refine` artifact of the current pipeline (or runs it with --run), so
the figures are those `drops run SCENE --until canonical_refine` gives: held-out masked and full-image PSNR of the
3DGS and of the refined grids (de-duplication set 0, the model as exported) and the gap between them, the grids'
overhang past the silhouette (out-of-mask pixels with α > 0.5 per mask pixel) against the 3DGS's, the geometry
median (% of the box diagonal), coverage of the GT surface, the worst de-duplication overlap, and the refine time.
`--set` overrides go to every scene (e.g. `--set canonical_refine.lr_scale=0` for the paper's fixed splats).

Usage: .venv/bin/python bench/canonical_scenes.py SCENE... [--set stage.param=value]... [--run]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from drops_core.pipeline import Runner, load_pipeline

HEAD = (
    "| scene | masked 3DGS | masked grids | gap (dB) | full 3DGS | full grids | gap (dB) | overhang 3DGS / grids "
    "| geometry (% diag) | coverage | max dedup overlap | refine s |"
)


def stage_artifact(scene: str, overrides: list[str], run: bool, stage: str) -> tuple[Runner, Path]:
    """(runner, artifact folder) of ``stage`` for ``scene`` with the cpu profile and ``overrides``; with ``run`` the
    pipeline runs up to ``stage`` first (cached stages reused). Exits naming the command when it is not cached."""
    r = Runner(load_pipeline(profile="cpu", overrides=overrides), scene, show_progress=False)
    if run:
        r.run(until=stage)
    folder = r.artifact(stage)
    if not (folder / "manifest.json").is_file():
        raise SystemExit(
            f"{scene}: no {stage} artifact for {overrides or 'the defaults'} ({folder}); run `drops run "
            f"{scene} --until {stage}` with them first, or pass --run"
        )
    return r, folder


def scene_row(scene: str, overrides: list[str], run: bool) -> dict:
    r, folder = stage_artifact(scene, overrides, run, "canonical_refine")
    m = json.loads((folder / "metrics.json").read_text())
    pm, pf, over = m["psnr_masked"], m["psnr_full"], m.get("overhang", {})
    return {
        "scene": r.scene.name,
        "masked_3dgs": pm["prescan_3dgs"],
        "masked": pm["grids_after"],
        "full_3dgs": pf["prescan_3dgs"],
        "full": pf["grids_after"],
        "overhang_3dgs": over.get("prescan_3dgs"),
        "overhang": over.get("grids_after"),
        "geometry": m.get("geometry_after", {}).get("median_dist_rel"),
        "coverage": m.get("geometry_after", {}).get("coverage"),
        "overlap": m["dedup"]["max_overlap"],
        "seconds": m["refine_seconds"],
    }


def _f(v, fmt):
    return "n/a" if v is None else format(v, fmt)


def markdown(rows: list[dict]) -> str:
    lines = [HEAD, "| " + " | ".join(["---"] * (HEAD.count("|") - 1)) + " |"]
    for r in rows:
        lines.append(
            f"| {r['scene']} | {r['masked_3dgs']:.2f} | {r['masked']:.2f} | {r['masked_3dgs'] - r['masked']:.2f} "
            f"| {r['full_3dgs']:.2f} | {r['full']:.2f} | {r['full_3dgs'] - r['full']:.2f} "
            f"| {_f(r['overhang_3dgs'], '.3f')} / {_f(r['overhang'], '.3f')} "
            f"| {_f(r['geometry'] and 100 * r['geometry'], '.2f')} | {_f(r['coverage'], '.3f')} "
            f"| {100 * r['overlap']:.2f} % | {r['seconds']:.0f} |"
        )
    return "\n".join(lines)


def summary(rows: list[dict]) -> str:
    """Mean and worst of the two gaps to the 3DGS."""
    masked = [r["masked_3dgs"] - r["masked"] for r in rows]
    full = [r["full_3dgs"] - r["full"] for r in rows]
    return (
        f"gap to the 3DGS, mean / worst: masked {np.mean(masked):.2f} / {max(masked):.2f} dB, full image "
        f"{np.mean(full):.2f} / {max(full):.2f} dB"
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--run", action="store_true", help="run the pipeline up to canonical_refine first (cached reused)")
    a = ap.parse_args(argv)
    rows = [scene_row(s, a.overrides, a.run) for s in a.scenes]
    print(markdown(rows))
    print(summary(rows))


if __name__ == "__main__":
    main()

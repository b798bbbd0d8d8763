"""Held-out pre-scan views of one scene: GT | pre-scan 3DGS | grids with one setting | grids with another, one row
per view, written as a PNG (docs/figures/canonical_compare.png is this script's output for the demo).

Each grid model is the `canonical_refine` artifact the current pipeline gives with the `--a` / `--b` overrides
(run them first, or pass --run), rendered as exported (de-duplication set 0) on the scene background.

Usage: .venv/bin/python bench/canonical_figure.py SCENE --out FIG.png [--a stage.param=value]... [--b ...]... \
       [--views 10 30 50] [--run]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from drops_core.canonical.grids import to_gaussian_set
from drops_core.canonical.render import render
from drops_core.formats.grids import load_canonical
from drops_core.gaussians import GaussianSet
from drops_core.io import write_png
from drops_core.pipeline import Runner, load_pipeline


def artifact(scene: str, overrides: list[str], run: bool, stage: str) -> Path:
    """The artifact folder of ``stage`` for ``scene`` with the cpu profile and ``overrides``; with ``run`` the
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
    return folder


def splat(gaussians: GaussianSet, camera, background) -> np.ndarray:
    g = gaussians
    return render(g.means, g.quats, g.scales, g.opacities, g.colors, [camera], background=background)[0][0].numpy()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene")
    ap.add_argument("--out", required=True)
    ap.add_argument("--a", action="append", default=[], help="overrides of the first grid model")
    ap.add_argument("--b", action="append", default=[], help="overrides of the second grid model")
    ap.add_argument("--views", type=int, nargs="+", default=[10, 30, 50], help="indices into the sorted pre-scan")
    ap.add_argument("--run", action="store_true")
    a = ap.parse_args(argv)
    runner = Runner(load_pipeline(profile="cpu"), a.scene, show_progress=False)
    prescan = runner.scene.split("prescan")
    bg = torch.as_tensor(runner.scene.background or (0.0, 0.0, 0.0), dtype=torch.float32)
    gs = GaussianSet.load(artifact(a.scene, [], a.run, "prescan_3dgs") / "gaussians.parquet")
    models = []
    for overrides in (a.a, a.b):
        grids, _ = load_canonical(artifact(a.scene, overrides, a.run, "canonical_refine"))
        models.append(to_gaussian_set(grids, None if grids.dedup_masks is None else grids.dedup_masks[0]))
    rows = []
    for i in a.views:
        view = prescan[i]
        tiles = [view.load_image_float(), splat(gs, view.camera, bg)] + [splat(m, view.camera, bg) for m in models]
        rows.append(np.concatenate(tiles, 1))
    image = np.clip(np.concatenate(rows, 0), 0, 1)
    write_png(Path(a.out), np.repeat(np.repeat(image, 2, 0), 2, 1))
    print(f"wrote {a.out}: columns GT | pre-scan 3DGS | grids {a.a or 'defaults'} | grids {a.b or 'defaults'}")


if __name__ == "__main__":
    main()

"""Mesh-prescan alignment benchmark (issue 9, Done means): 10 seeded random similarity perturbations (uniform
random rotation, translation within ±1 object extent per axis, scale 0.5–2× log-uniform) of the GT frame-0 demo
mesh, each aligned to the demo's video with ``drops prepare mesh-prescan``'s library entry point.

Errors against the truth ``S_true = perturbation⁻¹`` (mesh → world): rotation angle of ``R_est R_trueᵀ`` (°);
translation = distance between the estimated and true world positions of the perturbed mesh's bounding-box centre,
in % of the object extent (the longest side of the GT mesh's bounding box); scale = |s_est / s_true − 1| (%).
A run succeeds when it writes a scene and rot ≤ 2°, trans ≤ 2 %, scale ≤ 2 %; a raised alignment failure is
reported as a failure. Perturbation k uses ``np.random.default_rng(1000 + k)``.

``prescan PSNR``: the aligned mesh rendered from the *captured* pre-scan cameras vs the captured pre-scan images
(mean over views, full image, dB) — how close the mesh pre-scan is to the one it replaces (the GT mesh gives the
renderer-parity ceiling, printed first).

    .venv/bin/python bench/mesh_prescan.py [--scene scenes/demo] [--seeds 10] [--out DIR] [--keep]
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from drops_core.errors import InputError
from drops_core.inthewild.demo_mesh import demo_frame0_parts, export_parts, random_similarity, transformed_parts
from drops_core.inthewild.prescan import prepare_mesh_prescan
from drops_core.inthewild.render_mesh import (
    MeshRenderer,
    decompose_similarity,
    load_mesh_parts,
    parts_bounds,
)
from drops_core.scene import load_scene
from drops_core.scene.validate import validate_scene

LIMITS = {"rot_deg": 2.0, "trans_pct": 2.0, "scale_pct": 2.0}


def errors(S_est: np.ndarray, perturbation: np.ndarray, centre_gt: np.ndarray, extent: float) -> dict:
    """Rotation (°), translation (% extent) and scale (%) errors of an estimated mesh → world similarity."""
    S_true = np.linalg.inv(perturbation)
    Re, _, se = decompose_similarity(S_est)
    Rt, _, st = decompose_similarity(S_true)
    rot = np.degrees(np.arccos(np.clip((np.trace(Re @ Rt.T) - 1) / 2, -1, 1)))
    c = perturbation[:3, :3] @ centre_gt + perturbation[:3, 3]  # perturbed mesh's centre
    trans = np.linalg.norm((S_est[:3, :3] @ c + S_est[:3, 3]) - centre_gt) / extent * 100
    return {"rot_deg": float(rot), "trans_pct": float(trans), "scale_pct": float(abs(se / st - 1) * 100)}


def prescan_psnr(parts, S: np.ndarray, scene) -> float:
    """Mean PSNR (dB) of ``parts`` placed by ``S`` rendered from the scene's pre-scan cameras vs its images."""
    vals = []
    with MeshRenderer(parts) as r:
        for v in scene.split("prescan"):
            rgb, _, _ = r.render(v.camera, S)
            mse = np.mean((rgb.astype(np.float64) - v.load_image()) ** 2)
            vals.append(10 * np.log10(255.0**2 / max(mse, 1e-12)))
    return float(np.mean(vals))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="scenes/demo")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--views", type=int, default=64)
    ap.add_argument("--out", default=None, help="keep the written scenes and meshes here (default: temporary)")
    ap.add_argument("--json", default=None, help="also write the rows as JSON here")
    args = ap.parse_args(argv)

    scene_dir = Path(args.scene)
    if not (scene_dir / "scene.json").is_file():
        from drops_core.scene.demo import generate_demo

        print(f"{scene_dir} missing: generating it (drops prepare demo)")
        generate_demo(scene_dir)
    sc = load_scene(scene_dir)
    seed = int(sc.meta.get("generator", {}).get("seed", 0))
    gt = demo_frame0_parts(seed)
    centre, _ = parts_bounds(gt)
    extent = float(np.ptp(np.concatenate([m.vertices for m in gt]), axis=0).max())
    work = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="mesh_prescan_bench_"))
    rows = []
    print(f"scene {scene_dir} ({sc.video_frame(0).camera.width} px), object extent {extent:.3f} m, work {work}")
    print(f"GT mesh from the captured pre-scan cameras: {prescan_psnr(gt, np.eye(4), sc):.2f} dB (renderer parity)")
    print(
        f"{'seed':>4} | {'rot err °':>9} | {'trans err % ext':>15} | {'scale err %':>11} | {'inliers':>7} | "
        f"{'reproj px':>9} | {'prescan PSNR':>12} | {'time s':>6} | ok"
    )
    for k in range(args.first_seed, args.first_seed + args.seeds):
        P = random_similarity(np.random.default_rng(1000 + k), extent)
        mesh = export_parts(transformed_parts(gt, P), work / f"seed{k}" / "mesh.glb")
        t0 = time.time()
        row = {"seed": k, "scale_true": float(np.cbrt(np.linalg.det(P[:3, :3])) ** -1)}
        try:
            out, al = prepare_mesh_prescan(mesh, scene_dir, work / f"seed{k}" / "scene", views=args.views)
            row.update(
                errors(al.mesh_to_world, P, centre, extent),
                inliers=al.report["inliers"],
                reproj_px=al.report["reprojection_rms_px"],
                valid=not validate_scene(out),
            )
            row["ok"] = row["valid"] and all(row[key] <= lim for key, lim in LIMITS.items())
            t1 = time.time()
            row["prescan_psnr"] = prescan_psnr(load_mesh_parts(mesh), al.mesh_to_world, sc)
            t0 += time.time() - t1  # not part of the alignment time
        except InputError as e:
            rep = getattr(e, "report", {})
            row.update(ok=False, failure=str(e), inliers=rep.get("inliers"), reproj_px=rep.get("reprojection_rms_px"))
        row["time_s"] = time.time() - t0
        rows.append(row)
        f = lambda key, fmt, row=row: format(row[key], fmt) if row.get(key) is not None else "—"  # noqa: E731
        print(
            f"{k:>4} | {f('rot_deg', '9.3f')} | {f('trans_pct', '15.3f')} | {f('scale_pct', '11.3f')} | "
            f"{f('inliers', '>7')} | {f('reproj_px', '9.3f')} | {f('prescan_psnr', '12.2f')} | {row['time_s']:6.1f} | "
            f"{'yes' if row['ok'] else 'NO: ' + row.get('failure', 'error above limit')}",
            flush=True,
        )
    n_ok = sum(r["ok"] for r in rows)
    print(
        f"succeeded {n_ok}/{len(rows)} (limits: rot ≤ {LIMITS['rot_deg']}°, trans ≤ {LIMITS['trans_pct']}% of "
        f"extent, scale ≤ {LIMITS['scale_pct']}%)"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    if not args.out:
        shutil.rmtree(work, ignore_errors=True)
    return 0 if n_ok >= int(np.ceil(0.9 * len(rows))) else 1


if __name__ == "__main__":
    raise SystemExit(main())

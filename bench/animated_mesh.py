"""Accuracy of the animated mesh (export's animated.glb / animated.usdc) on scenes that know their GT surface.

For each scene it reads the cached ``dmp_fit`` and ``evaluate`` artifacts of the current pipeline (run them first:
`drops run SCENE`, or pass --run) and prints:

* skinning: the held-out error of each ``export.mesh_skinning`` method (10 % of the foreground Gaussians held out,
  their canonical centres moved by the rest, against their fitted trajectories; mm) — which follows the Gaussians
  better;
* the extracted frame-0 mesh against the GT surface at frame 0: Chamfer distance (mean of the two directions'
  mean nearest-surface distances, 50k samples each) in % of the GT box diagonal (goal ≤ 1 %), and each direction;
* per frame: the animated mesh's vertex error and the foreground Gaussians' centre error against the GT surface,
  both measured the same way — each point's nearest GT surface point at frame 0, moved with its GT part to frame t
  (a dense GT track per point), mean distance (cm); beside the evaluate stage's EPE on the scene's GT tracks; the
  ratio mesh / Gaussians (goal ≤ 1.2); and the error of the Gaussians each vertex follows (its ``skin_neighbours``
  nearest foreground Gaussians, mean over vertices) with the ratio mesh / those — the mesh samples the surface
  evenly while the Gaussians crowd where the fit densified, so the first ratio also compares two samplings of the
  surface, the second the mesh with the Gaussians that drive it;
* the time the mesh export takes (extraction + skinning) and the file sizes.

GT surfaces: the built-in demo (its part meshes moved by pybullet forward kinematics, drops_core.scene.demo) and
``drops prepare urdf`` scenes (the URDF's visual meshes posed by its motion spec, drops_core.datasets.urdf).

Usage: .venv/bin/python bench/animated_mesh.py SCENE... [--set stage.param=value]... [--run]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from drops_core.pipeline import Runner, load_pipeline

SAMPLES = 50_000


def gt_surface(scene):
    """(part meshes in their link frames [P], link → world poses [T, P, 4, 4]) of a scene that knows them."""
    gen = scene.meta.get("generator") or {}
    if gen.get("tool") == "drops prepare demo":
        from drops_core.scene.demo import demo_part_meshes, demo_part_poses

        return demo_part_meshes(), demo_part_poses(int(gen["seed"]), scene.num_frames)
    if gen.get("tool") == "drops prepare urdf":
        return urdf_surface(Path(gen["source"]), Path(gen["motion"]), scene.num_frames, scene.fps)
    raise SystemExit(f"{scene.name}: no GT surface known for this scene (the demo's and drops prepare urdf's only)")


def urdf_surface(urdf: Path, motion: Path, frames: int, fps: float):
    """A URDF scene's visual meshes (link frames) and their link poses per frame, as ``drops prepare urdf`` moved
    them (its motion spec; run from the folder it was prepared in, where its relative paths hold)."""
    from drops_core.datasets.urdf import Articulation, joint_value, load_motion
    from drops_core.scene._pybullet import TinyRenderer

    spec = load_motion(motion)
    r = TinyRenderer()
    try:
        art = Articulation(r.client, urdf)
        meshes, links = art.visual_meshes()
        poses = []
        for t in range(frames):
            art.set(
                {
                    j: joint_value(s, t / fps, art.joints[j][1] == art.p.JOINT_REVOLUTE)
                    for j, s in spec["joints"].items()
                }
            )
            lp = art.link_poses()
            poses.append([lp[li] for li in links])
    finally:
        r.close()
    return meshes, np.asarray(poses)


class GTSurface:
    """Dense samples of the GT surface with their part, in link frames: posed per frame, and nearest at frame 0."""

    def __init__(self, meshes, poses):
        import trimesh

        merged = trimesh.util.concatenate(meshes)
        part_of_face = np.concatenate([np.full(len(m.faces), i) for i, m in enumerate(meshes)])
        pts, face = trimesh.sample.sample_surface(merged, SAMPLES, seed=0)
        self.local, self.part, self.poses = np.asarray(pts, np.float64), part_of_face[face], poses

    def at(self, t: int) -> np.ndarray:
        """[S, 3] the samples at frame t, world."""
        P = self.poses[t][self.part]  # [S, 4, 4]
        return np.einsum("sij,sj->si", P[:, :3, :3], self.local) + P[:, :3, 3]

    def tracks(self, points0: np.ndarray) -> np.ndarray:
        """[T, n, 3]: each point's nearest sample at frame 0, moved with its part through every frame."""
        from scipy.spatial import cKDTree

        _, i = cKDTree(self.at(0)).query(points0)
        return np.stack([self.at(t)[i] for t in range(len(self.poses))])


def chamfer(mesh_v, mesh_f, gt_points: np.ndarray) -> tuple[float, float]:
    """(mesh → GT, GT → mesh) mean nearest distances, m, between ``SAMPLES`` mesh samples and ``gt_points``."""
    import trimesh
    from scipy.spatial import cKDTree

    pts, _ = trimesh.sample.sample_surface(trimesh.Trimesh(mesh_v, mesh_f, process=False), SAMPLES, seed=1)
    return float(cKDTree(gt_points).query(pts)[0].mean()), float(cKDTree(pts).query(gt_points)[0].mean())


def scene_report(scene: str, overrides: list[str], run: bool) -> list[str]:
    from dataclasses import replace

    from drops_core.dynamic import DynamicModel
    from drops_core.io import read_table
    from drops_core.mesh.animated import animate_mesh, export_animated
    from drops_core.mesh.skinning import holdout_error

    pipe = load_pipeline(profile="cpu", overrides=overrides)
    r = Runner(pipe, scene, show_progress=False)
    if run:
        r.run(until="evaluate")
    for stage in ("dmp_fit", "evaluate"):
        if not (r.artifact(stage) / "manifest.json").is_file():
            raise SystemExit(f"{scene}: no {stage} artifact ({r.artifact(stage)}); `drops run {scene}` or --run")
    cfg = pipe.stages["export"].typed_params()
    model = DynamicModel.load(r.artifact("dmp_fit"))
    lines = [f"## {r.scene.name}", ""]
    for method in ("lbs", "bones"):
        e = holdout_error(model, method, cfg.skin_neighbours, cfg.track_fg_threshold, cfg.bone_fraction, cfg.min_bones)
        lines.append(f"- skinning `{method}`: held-out Gaussian error {1000 * e:.3f} mm")
    t0 = time.perf_counter()
    anim = animate_mesh(model, r.scene, cfg)
    seconds = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        written, _ = export_animated(model, r.scene, Path(tmp), replace(cfg), None)
        seconds_files = time.perf_counter() - t0
        sizes = ", ".join(f"{p.name} {p.stat().st_size / 1e6:.1f} MB" for p in written)
    gt = GTSurface(*gt_surface(r.scene))
    g0 = gt.at(0)
    diag = float(np.linalg.norm(g0.max(0) - g0.min(0)))
    acc, comp = chamfer(anim.frames[0], anim.mesh.faces, g0)
    lines += [
        f"- mesh: {anim.mesh.source}, {len(anim.mesh.vertices)} vertices, {len(anim.mesh.faces)} faces; "
        f"mesh + skinning {seconds:.1f} s, with both files {seconds_files:.1f} s ({sizes})",
        f"- frame-0 Chamfer to the GT surface: {100 * (acc + comp) / 2 / diag:.2f} % of the box diagonal "
        f"({diag:.3f} m; mesh → GT {1000 * acc:.1f} mm, GT → mesh {1000 * comp:.1f} mm)",
    ]
    tracking = read_table(r.artifact("evaluate") / "per_frame_tracking.parquet").to_pydict()
    lines += per_frame_table(model, anim, gt, cfg.track_fg_threshold, tracking, cfg.skin_neighbours)
    return lines


def per_frame_table(model, anim, gt: GTSurface, fg_threshold: float, tracking: dict, k: int = 8) -> list[str]:
    """Mesh vertices vs foreground Gaussians (all; those each vertex follows: its ``k`` nearest) against dense GT
    surface tracks, per frame (cm), beside the EPE."""
    from scipy.spatial import cKDTree

    fg = model.canonical.fg.numpy() >= fg_threshold
    gauss = model.means.numpy().astype(np.float64)[:, fg]
    err_mesh = np.linalg.norm(anim.frames - gt.tracks(anim.frames[0]), axis=-1).mean(1)  # [T]
    per_gauss = np.linalg.norm(gauss - gt.tracks(gauss[0]), axis=-1)  # [T, N]
    err_gauss = per_gauss.mean(1)
    _, near = cKDTree(gauss[0]).query(anim.frames[0], k=min(k, gauss.shape[1]))
    err_follow = per_gauss[:, np.asarray(near).reshape(len(anim.frames[0]), -1)].mean(axis=(1, 2))
    epe = dict(zip(tracking.get("frame", []), tracking.get("epe_all", [])))
    out = ["", "| frame | mesh vertices (cm) | fg Gaussians (cm) | mesh / Gaussians | Gaussians followed (cm) | "
           "mesh / followed | EPE, GT tracks (cm) |", "| --- | --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    for t in range(len(err_mesh)):
        e = epe.get(t)
        out.append(
            f"| {t} | {100 * err_mesh[t]:.2f} | {100 * err_gauss[t]:.2f} | {err_mesh[t] / err_gauss[t]:.2f} | "
            f"{100 * err_follow[t]:.2f} | {err_mesh[t] / err_follow[t]:.2f} | "
            f"{'n/a' if e is None else f'{100 * e:.2f}'} |"
        )
    epe_mean = np.nanmean([np.nan if v is None else v for v in epe.values()] or [np.nan])
    out.append(
        f"| mean | {100 * err_mesh.mean():.2f} | {100 * err_gauss.mean():.2f} | "
        f"{err_mesh.mean() / err_gauss.mean():.2f} | {100 * err_follow.mean():.2f} | "
        f"{err_mesh.mean() / err_follow.mean():.2f} | {100 * epe_mean:.2f} |"
    )
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="STAGE.PARAM=VALUE")
    ap.add_argument("--run", action="store_true", help="run the pipeline up to evaluate first")
    a = ap.parse_args(argv)
    for s in a.scenes:
        print("\n".join(scene_report(s, a.overrides, a.run)) + "\n")


if __name__ == "__main__":
    main()

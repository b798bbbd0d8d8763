"""A toy fitted model for evaluation/export tests: Gaussians on a textured sphere moving rigidly (translation +
rotation about z), and a scene-format folder whose images are that model's own renders (so metrics are exact)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from drops_core.cameras import Camera, intrinsics_matrix, look_at
from drops_core.dynamic import DynamicModel
from drops_core.gaussians import GaussianSet
from drops_core.io import write_exr, write_png
from drops_core.scene import write_scene

BG = (1.0, 1.0, 1.0)


def toy_model(n=400, frames=4, radius=0.3, seed=0) -> DynamicModel:
    g = torch.Generator().manual_seed(seed)
    d = torch.randn(n, 3, generator=g, dtype=torch.float64)
    d = d / d.norm(dim=1, keepdim=True)
    means0 = (radius * d).float()
    colors = (
        torch.stack([0.5 + 0.5 * torch.sin(6 * d[:, 0]), 0.5 + 0.5 * torch.cos(5 * d[:, 1]), 0.5 + 0.4 * d[:, 2]], 1)
        .float()
        .clamp(0, 1)
    )
    quats = torch.zeros(n, 4)
    quats[:, 0] = 1
    canonical = GaussianSet(means0, quats, torch.full((n, 3), 0.05), torch.full((n,), 0.9), colors, torch.ones(n))
    ms, qs = [], []
    for t in range(frames):
        a = 0.15 * t
        R = torch.tensor([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
        ms.append(means0 @ R.T + torch.tensor([0.05 * t, 0.0, 0.0]))
        q = torch.tensor([math.cos(a / 2), 0, 0, math.sin(a / 2)])
        qs.append(q.expand(n, 4).clone())
    return DynamicModel(canonical, torch.stack(ms), torch.stack(qs))


def toy_camera(angle, size=40, dist=1.5, elev=0.3) -> Camera:
    eye = [dist * math.cos(angle), dist * math.sin(angle), elev]
    w2c = look_at(eye, [0, 0, 0])
    f = 1.2 * size
    K = intrinsics_matrix(f, f, size / 2 - 0.5, size / 2 - 0.5)
    return Camera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], w2c, size, size)


def make_toy_scene(root, model: DynamicModel, size=40, name="toy", test_views=2, tracks=True):
    """Scene folder: 2 prescan views, one video view per frame, ``test_views`` test views per frame; images are the
    model's renders over a white background, masks = alpha > 0.5, GT tracks = 20 Gaussians' own trajectories."""
    from drops_core.novel_view import render_model

    T = model.num_frames
    specs = (
        [("prescan", 0, v, 0.7 * v) for v in range(2)]
        + [("video", t, 0, 0.1 * t) for t in range(T)]
        + [("test", t, v, 2.0 + 1.5 * v) for t in range(T) for v in range(test_views)]
    )
    rows = []
    for split, frame, view, ang in specs:
        cam = toy_camera(ang, size)
        r = render_model(model, cam, frame, background=BG)
        stem = f"{split}/{frame:04d}_{view:02d}"
        write_png(root / f"{stem}.png", r.rgb)
        write_png(root / f"{stem}_mask.png", r.alpha > 0.5)
        write_exr(root / f"{stem}_depth.exr", np.where(r.alpha > 0.5, r.depth, 0).astype(np.float32))
        rows.append(
            dict(
                split=split,
                frame=frame,
                view=view,
                image=f"{stem}.png",
                mask=f"{stem}_mask.png",
                depth=f"{stem}_depth.exr",
                width=size,
                height=size,
                fx=cam.fx,
                fy=cam.fy,
                cx=cam.cx,
                cy=cam.cy,
                w2c=cam.w2c,
            )
        )
    gt = None
    if tracks:
        m = model.means.numpy().astype(np.float64)
        ks = np.arange(0, model.means.shape[1], model.means.shape[1] // 20)[:20]
        gt = {"track": [], "frame": [], "x": [], "y": [], "z": [], "visible": []}
        for k in ks:
            for t in range(T):
                gt["track"].append(int(k))
                gt["frame"].append(t)  # noqa: E702
                gt["x"].append(m[t, k, 0])
                gt["y"].append(m[t, k, 1])
                gt["z"].append(m[t, k, 2])  # noqa: E702
                gt["visible"].append(bool((t + k) % 3))
    write_scene(root, name=name, fps=10.0, num_frames=T, background=list(BG), rows=rows, gt_tracks=gt)
    return root


STUB_DMP_FIT = '''
"""Stub dmp_fit for tests: the toy model itself (plus an optional constant offset to make a worse variant)."""
import torch
from tests.helpers.toy_dynamic import toy_model
from drops_core.io import write_table

def run(ctx):
    m = toy_model(frames=ctx.scene.num_frames)
    m.means = m.means + torch.tensor([float(ctx.params["offset"]), 0.0, 0.0])
    m.save(ctx.out)
    write_table(ctx.out / "losses.parquet", {"iteration": [0, 1, 2], "rgb": [1.0, 0.5, 0.2], "track": [2.0, 1.0, 0.9]})
    ctx.record(provider="stub")
'''

PIPELINE_YAML = """
version: 1
profiles:
  cpu: {device: cpu, params: {}}
stages:
  dmp_fit: {module: toy_stub_stages.dmp_fit, needs: [], params: {offset: 0.0},
            outs: [canonical_gaussians.parquet, trajectories.parquet]}
  evaluate:
    module: stages.evaluate
    needs: [dmp_fit]
    params: {split: test, lpips_checkpoint: null, clip_checkpoint: null, track_fg_threshold: 0.5, num_previews: 3,
             backend: auto}
    outs: [metrics.json, per_view.parquet, per_frame_tracking.parquet]
    publish: []
  export:
    module: stages.export
    needs: [dmp_fit, evaluate]
    params: {per_frame_ply: true, orbit_frames: 8, fps: null, num_tracks: 30, track_upscale: 2, track_tail: null,
             num_previews: 3, backend: auto, mesh_resolution: 40, mesh_views: 12, mesh_view_size: 64,
             mesh_faces: 3000}
    outs: [canonical.ply, trajectories.parquet, orbit.mp4, tracks.png, tracks.mp4, metrics.json, report.html]
    publish: [canonical.ply, trajectories.parquet, frames, orbit.mp4, tracks.png, tracks.mp4, metrics.json,
              report.html, per_frame.png, cameras.parquet, scene_info.json, gt_tracks.parquet, viewer.html,
              animated.glb, animated.usdc]
"""


def make_toy_project(root, monkeypatch):
    """A pipeline (stub dmp_fit → the real evaluate and export stages) on the toy scene, artifacts and outputs
    under ``root``. Returns (pipeline.yaml path, scene folder)."""
    import sys

    root = Path(root)
    pkg = root / "proj" / "toy_stub_stages"
    pkg.mkdir(parents=True, exist_ok=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "dmp_fit.py").write_text(STUB_DMP_FIT)
    (root / "proj" / "pipeline.yaml").write_text(PIPELINE_YAML)
    monkeypatch.syspath_prepend(str(root / "proj"))
    for m in [k for k in sys.modules if k.startswith("toy_stub_stages")]:
        del sys.modules[m]
    monkeypatch.setenv("DROPS_ARTIFACTS", str(root / "artifacts"))
    monkeypatch.setenv("DROPS_OUTPUTS", str(root / "outputs"))
    scene = root / "scenes" / "toy"
    if not (scene / "scene.json").is_file():
        make_toy_scene(scene, toy_model())
    return root / "proj" / "pipeline.yaml", scene

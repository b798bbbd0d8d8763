"""In Blender itself (``make test-blender``): the toy's animated.glb and animated.usdc imported headless by Blender's
own importers, the mesh evaluated at frames 0, T/2 and T − 1 equal to the exported motion within 1 mm (and the USD
point cloud to the Gaussians), and one Cycles CPU render covering the object's pixels
(tests/helpers/blender_check.py runs inside Blender's Python). Skips with the reason when that Python
(``DROPS_BLENDER_PYTHON``, default .venv-blender/bin/python) has no ``bpy``."""

from __future__ import annotations

import json
import logging
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from drops_core.mesh import axes
from drops_core.mesh.animated import export_animated
from drops_core.pipeline.config import stage_config
from tests.helpers.toy_dynamic import toy_model

pytestmark = pytest.mark.blender
ROOT = Path(__file__).resolve().parents[2]
TOL = 1e-3  # m


class _Scene:
    name, fps, meta, views = "toy", 10.0, {}, []

    def split(self, name):
        return []


def blender_python() -> str:
    py = os.environ.get("DROPS_BLENDER_PYTHON") or str(ROOT / ".venv-blender" / "bin" / "python")
    if not Path(py).is_file():
        pytest.skip(f"no Blender Python at {py} (`make test-blender` installs bpy; see .venv-blender.log)")
    r = subprocess.run([py, "-c", "import bpy"], capture_output=True, text=True, timeout=300)
    if r.returncode != 0:
        pytest.skip(f"bpy does not import with {py}: {r.stderr.strip().splitlines()[-1:]} (see .venv-blender.log)")
    return py


def test_blender_imports_plays_and_renders(tmp_path):
    py = blender_python()
    model = toy_model(frames=8)
    cfg = stage_config("export", mesh_resolution=40, mesh_views=12, mesh_view_size=64, mesh_faces=3000)
    written, anim = export_animated(model, _Scene(), tmp_path, cfg, logging.getLogger("drops"))
    assert [p.name for p in written] == ["animated.glb", "animated.usdc"]
    R = axes.to_y_up(axes.up_axis(cfg.world_up, _Scene()))
    T = model.num_frames
    np.savez(
        tmp_path / "ref.npz",
        glb=str(tmp_path / "animated.glb"),
        usd=str(tmp_path / "animated.usdc"),
        frames=axes.convert(anim.frames, R),  # the exported motion (drops' own, not read back from the file)
        points=axes.convert(model.means.numpy(), R),
        fps=_Scene.fps,
        check=[0, T // 2, T - 1],
    )
    png = Path(os.environ.get("DROPS_BLENDER_PNG") or tmp_path / "blender.png")
    r = subprocess.run([py, str(ROOT / "tests" / "helpers" / "blender_check.py"), str(tmp_path / "ref.npz"), str(png)],
                       capture_output=True, text=True, timeout=600)  # fmt: skip
    line = [x for x in r.stdout.splitlines() if x.startswith("BLENDER_CHECK ")]
    assert r.returncode == 0 and line, r.stdout[-3000:] + r.stderr[-3000:]
    out = json.loads(line[0].split(" ", 1)[1])
    V = len(anim.mesh.vertices)
    for key in ("glb", "usd_mesh", "usd_points"):
        n = V if key != "usd_points" else len(model.canonical)
        assert out[key]["vertices"] == out[key]["unique"] == n, out[key]
        assert sorted(map(int, out[key]["max_error_m"])) == [0, T // 2, T - 1]
        assert max(out[key]["max_error_m"].values()) < TOL, out[key]
    rend = out["render"]
    assert Path(rend["png"]).is_file() and rend["object_pixels"] > 0.02 * 128 * 128
    assert rend["vertices_covered"] > 0.9 and rend["inside_box"] > 0.99, rend

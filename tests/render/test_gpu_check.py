"""The CUDA check's harness on CPU tensors: render comparison (drops_core/render/compare.py), the report writer
and the driver's part isolation (both bench/gpu_check.py)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch

from drops_core.render import _cpu_ext
from drops_core.render.compare import TOLERANCES, case_scene, compare_renders, failures, render_with_grads, renderer

BENCH = Path(__file__).resolve().parents[2] / "bench"
CPU = "cpp" if _cpu_ext.available() else "torch"


def _load(name):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def renders(one_torch_thread):
    s = case_scene("all", n=160, width=24, height=16, cameras=2)
    bg = torch.tensor([0.2, 0.5, 0.9])
    return render_with_grads(renderer(CPU), s, bg), render_with_grads(renderer("reference"), s, bg)


def test_cpu_kernel_within_tolerance_of_reference(renders):
    got, ref = renders
    err = compare_renders(got, ref)
    assert failures(err) == []
    assert set(err["grads"]) == {"means", "quats", "scales", "opacities", "features", "background"}
    assert err["features"]["max_abs"] > 0 and err["depth"]["values"] > 0  # float32 vs float64: not identical


def test_comparison_flags_wrong_outputs_and_gradients(renders):
    got, ref = renders
    shifted = dict(got, features=got["features"] + 0.01)  # every pixel off by 10 x abs tolerance
    assert any(f.startswith("features") for f in failures(compare_renders(shifted, ref)))
    grads = dict(got["grads"], opacities=got["grads"]["opacities"] * 1.1)
    bad = failures(compare_renders(dict(got, grads=grads), ref))
    assert bad == [b for b in bad if b.startswith("grad opacities")] and bad
    one = got["alpha"].clone()
    one.view(-1)[0] += 3 * TOLERANCES["abs"]  # a single flipped pixel is tolerated
    assert failures(compare_renders(dict(got, alpha=one), ref)) == []


def test_edge_cases_hold_their_kinds():
    for case in ("behind_camera", "huge", "tiny"):
        s = case_scene(case, n=80)
        assert s["means"].shape[0] == 20 and s["means"].dtype == torch.float32
    z = case_scene("behind_camera", n=80)["means"][:, 2]
    assert (z <= 0.01).any() and (z > 1).any()
    with pytest.raises(ValueError, match="unknown case"):
        case_scene("sideways")


def test_report_json_and_markdown(tmp_path, renders):
    got, ref = renders
    err = compare_renders(got, ref)
    report = {
        "started": "t0",
        "finished": "t1",
        "dry_run": True,
        "parts": {
            "env": {"status": "ok", "seconds": 1.0, "result": {"device": "no CUDA device", "torch": torch.__version__}},
            "compare": {
                "status": "ok",
                "seconds": 2.0,
                "result": {
                    "tolerances": TOLERANCES,
                    "rows": [
                        {
                            "case": "all",
                            "D": 3,
                            "n": 160,
                            "candidate": f"{CPU} (cpu)",
                            "baseline": "reference (cpu)",
                            "errors": err,
                            "failures": failures(err),
                        }
                    ],
                },
            },
            "timings": {
                "status": "ok",
                "seconds": 3.0,
                "result": {
                    "rows": [
                        {
                            "n": 20000,
                            "size": 128,
                            "backend": "cpp",
                            "fwd": 0.01,
                            "fwdbwd": 0.03,
                            "reps": 5,
                            "peak_mib": 12.0,
                        },
                        {"n": 1000000, "size": 512, "backend": "gsplat", "error": "RuntimeError: boom"},
                    ]
                },
            },
            "demo": {
                "status": "timeout",
                "seconds": 300.0,
                "error": "Traceback\nKeyError: x",
                "result": {
                    "command": "drops run demo --profile paper",
                    "stage_seconds": {"cameras": 0.5, "prescan_3dgs": 40.0},
                    "metrics": {"psnr": 14.2, "epe": 0.05},
                },
            },
        },
    }
    js, md = _load("gpu_check").write_report(report, tmp_path / "r")
    assert json.loads(js.read_text())["parts"]["compare"]["result"]["rows"][0]["case"] == "all"
    text = md.read_text()
    assert "DRY RUN" in text and "| demo | timeout | 300.0 |" in text
    assert f"| all | 3 | 160 | {CPU} (cpu) | reference (cpu) |" in text and "| ok |" in text
    assert "| 20000 | 128² | cpp | 0.0100 | 0.0300 | 5 | 12 |" in text and "error: RuntimeError: boom" in text
    assert "| prescan_3dgs | 40.0 |" in text and "| total (stages) | 40.5 |" in text and "psnr 14.2" in text
    assert "KeyError: x" in text


def test_failing_part_does_not_stop_the_others(tmp_path):
    """A part that raises is recorded as failed (with its traceback); the next part still runs."""
    drv = _load("gpu_check")
    out = tmp_path / "out"
    rc = drv.main(["--dry-run", "--parts", "timings,env", "--timing-sizes", "not-a-size", "--out", str(out)])
    rep = json.loads((out / "gpu_check.json").read_text())
    assert rc == 1
    assert rep["parts"]["timings"]["status"] == "failed" and "ValueError" in rep["parts"]["timings"]["error"]
    assert rep["parts"]["env"]["status"] == "ok"
    env = rep["parts"]["env"]["result"]
    assert env["torch"] == torch.__version__ and env["cuda_available"] == torch.cuda.is_available()
    assert (out / "gpu_check.md").read_text().count("## ") == 2

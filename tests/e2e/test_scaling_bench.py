"""bench/scaling.py (issue 29): the cost model's arithmetic on made-up figures (fast), and its quick mode end to end
on tiny scenes, every stage in a child process of its own (slow: `make test-slow`)."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "bench" / "scaling.py"


@pytest.fixture(scope="module")
def scaling():
    spec = importlib.util.spec_from_file_location("bench_scaling", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_fit_exponent_recovers_a_power_law(scaling):
    sizes = [64**2, 128**2, 256**2]
    assert scaling.fit_exponent(sizes, [3.0 * s**1.25 for s in sizes]) == pytest.approx(1.25)
    assert scaling.fit_exponent([15, 30, 60], [7.0, 7.0, 7.0]) == pytest.approx(0.0, abs=1e-12)
    assert scaling.fit_exponent([30], [2.0]) is None  # one point: no slope
    assert scaling.fit_exponent([15, 30], [None, 2.0]) is None


def test_per_step_seconds_leaves_the_first_step_out(scaling):
    # stamps at the end of steps 1..5: step 1 took 10 s (warm-up), every later one 0.5 s
    stamps = [[1, 10.0], [2, 10.5], [3, 11.0], [4, 11.5], [5, 12.0]]
    assert scaling.per_step_seconds(stamps) == pytest.approx(0.5)
    assert scaling.per_step_seconds([[1, 3.0]]) is None
    assert scaling.per_step_seconds([]) is None


def test_the_miniature_schedule_scales_every_step_param(scaling):
    from drops_core.pipeline import load_pipeline

    cfg = load_pipeline(profile="cpu")
    defaults = {s: cfg.stages[s].params for s in scaling.SCHEDULE}
    sets = dict(item.split("=") for item in scaling.scaled_schedule(defaults, 0.1))
    assert sets["dmp_fit.iterations"] == str(round(defaults["dmp_fit"]["iterations"] * 0.1))
    assert sets["prescan_3dgs.densify_until"] == str(round(defaults["prescan_3dgs"]["densify_until"] * 0.1))
    tiny = dict(item.split("=") for item in scaling.scaled_schedule(defaults, 1e-6))
    assert tiny["canonical_refine.iterations"] == "1" and tiny["prescan_3dgs.densify_every"] == "1"
    # the overrides are valid --set items of the pipeline
    load_pipeline(profile="cpu", overrides=scaling.scaled_schedule(defaults, 0.1))


def _made_up_results(scaling):
    """Two stages along two axes with exact power laws: one-shot 'a' (time ∝ frames¹), iterative 'b'."""
    stages = ["a", "b"]
    axes = {}
    for axis, values, kt in (("res", [64, 128], 1.0), ("frames", [15, 30], 0.5)):
        pts = []
        for v in values:
            size = scaling.axis_size(axis, v)
            center = scaling.axis_size(axis, scaling.CENTER[axis])
            r = (size / center) ** kt
            per = 0.2 * r
            loops = {"b": {"param": "iterations", "steps": 10, "default_steps": 100, "per_step_s": per}}
            figs = {
                "a": {"seconds": 4.0 * r, "full_seconds": 4.0 * r, "peak_mb": 500.0, "wall_s": 5.0},
                "b": {"seconds": 10 * per + 1, "full_seconds": 100 * per + 1, "peak_mb": 800.0 * r, "wall_s": 9.0},
            }
            figs["b"]["loops"] = loops
            pts.append({"value": v, "size": size, "scene": f"s{v}", "generate_seconds": 0.0, "stages": figs})
        axes[axis] = pts
    res = {"stages": stages, "axes": axes, "center": dict(scaling.CENTER), "baseline_mb": 300.0, "threads": 2}
    res["exponents"] = scaling.exponents(res)
    return res


def test_exponents_table_figure_and_prediction_of_made_up_figures(scaling, monkeypatch, tmp_path):
    monkeypatch.setitem(scaling.LOOPS, "b", {"b": "iterations"})
    res = _made_up_results(scaling)
    ks = res["exponents"]
    assert ks["frames"]["a"]["time"] == pytest.approx(0.5) and ks["res"]["a"]["time"] == pytest.approx(1.0)
    assert ks["res"]["b"]["memory"] == pytest.approx(1.0) and ks["res"]["a"]["memory"] == pytest.approx(0.0)
    assert ks["frames"]["b"]["per_step"]["b"] == pytest.approx(0.5)
    table = scaling.format_tables(res)
    for text in ("| a |", "| b |", "**total**", "k time (full)", "64²", "30 fr", "frames | b: b | 10 / 100"):
        assert text in table, text
    pred = scaling.predict(res, 256, 60, scaling.CENTER["views"])
    # 'a' at the centre: 4 s; × (256²/128²)^1 × (60/30)^0.5
    assert pred["full_seconds"]["a"] == pytest.approx(4.0 * 4.0 * math.sqrt(2.0))
    assert pred["max_peak_mb"] == pytest.approx(800.0 * 4.0 * math.sqrt(2.0))
    assert pred["total_full_seconds"] == pytest.approx(sum(pred["full_seconds"].values()))
    assert scaling.predict(res, 256, 60, scaling.CENTER["views"] * 2) is None  # no views axis: no extrapolation
    scaling.plot(res, tmp_path / "fig.png")
    assert (tmp_path / "fig.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.slow
def test_quick_mode_measures_every_stage(tmp_path):
    """`bench/scaling.py --quick` on tiny scenes (one axis): every stage of pipeline.yaml has positive finite
    seconds and peak memory at every size, the iterative loops a per-step cost, the table names every stage,
    the figure is written, and nothing lands in the main store."""
    from drops_core.pipeline import load_pipeline

    out = tmp_path / "scaling.json"
    res = subprocess.run(
        [
            sys.executable,
            str(SCRIPT),
            "--quick",
            "--axes",
            "frames",
            "--work",
            str(tmp_path / "work"),
            "--json",
            str(out),
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads(out.read_text())
    stages = list(load_pipeline().stages)
    assert data["stages"] == stages and data["quick"] is True
    pts = data["axes"]["frames"]
    assert [p["value"] for p in pts] == [3, 4]
    for p in pts:
        assert set(p["stages"]) == set(stages)
        for name, f in p["stages"].items():
            for key in ("seconds", "full_seconds", "peak_mb", "wall_s"):
                assert math.isfinite(f[key]) and f[key] > 0, (name, key, f[key])
        for name, loops in (("prescan_3dgs", 1), ("canonical_refine", 1), ("dmp_fit", 2)):
            got = p["stages"][name]["loops"]
            assert len(got) == loops
            for loop in got.values():
                assert math.isfinite(loop["per_step_s"]) and loop["per_step_s"] > 0
                assert loop["default_steps"] > loop["steps"]
            assert p["stages"][name]["full_seconds"] > p["stages"][name]["seconds"]
    ks = data["exponents"]["frames"]
    assert set(ks) == set(stages) | {"total"}
    assert all(math.isfinite(k["full_time"]) and math.isfinite(k["memory"]) for k in ks.values())
    for name in stages:
        assert f"| {name} |" in res.stdout
    assert (tmp_path / "scaling.png").stat().st_size > 0
    assert data["baseline_mb"] > 0
    assert not (tmp_path / "artifacts").exists() and not (tmp_path / "outputs" / "scale_r32_f3_v10").exists()

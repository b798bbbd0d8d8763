"""The whole pipeline, every stage, on a tiny demo scene (fast, in the default suite), and on the real demo with
the cpu profile (slow: `make test-slow`)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from drops_core.pipeline import ArtifactStore, Runner, load_pipeline
from drops_core.scene.demo import generate_demo

# Small enough for CI: every stage runs for real, only the iteration counts and resolutions shrink.
TINY = [
    "prescan_3dgs.iterations=60",
    "prescan_3dgs.densify_from=20",
    "prescan_3dgs.densify_until=50",
    "prescan_3dgs.densify_every=20",
    "prescan_3dgs.init_points=1500",
    "virtual_stereo.resolution=32",
    "canonical_refine.iterations=10",
    "tracks.num_queries=64",
    "dmp_fit.iterations=6",
    "dmp_fit.warm_iterations=10",
    "dmp_fit.checkpoint_every=2",
    "dmp_fit.reference_refresh=2",
    "dmp_fit.dense_k=8",
    "export.orbit_frames=6",
    "export.num_tracks=20",
    "evaluate.num_previews=2",
    "export.num_previews=2",
]


@pytest.fixture(scope="module")
def tiny_demo(tmp_path_factory):
    root = tmp_path_factory.mktemp("e2e")
    return generate_demo(root / "tinydemo", res=48, frames=4, prescan_views=12, progress=False), root


def test_every_stage_runs_and_the_results_are_published(tiny_demo, monkeypatch):
    scene, root = tiny_demo
    monkeypatch.setenv("DROPS_OUTPUTS", str(root / "outputs"))
    store = ArtifactStore(root / "store")
    cfg = load_pipeline(overrides=TINY)
    summary = Runner(cfg, scene, store=store, show_progress=False).run()
    assert set(summary) == set(cfg.stages) and not any(v["cached"] for v in summary.values())
    out = root / "outputs" / "tinydemo"
    for name in ("canonical.ply", "trajectories.parquet", "metrics.json", "report.html", "orbit.mp4"):
        assert (out / name).is_file(), name
    metrics = json.loads((out / "metrics.json").read_text())
    assert np.isfinite(metrics["psnr"]) and metrics["psnr"] > 10.0  # a real render of the object, not noise
    assert np.isfinite(metrics["epe"])
    assert metrics["lpips"] == "unavailable" and metrics["clip"] == "unavailable"
    # a second run is a no-op
    again = Runner(load_pipeline(overrides=TINY), scene, store=store, show_progress=False).run()
    assert all(v["cached"] for v in again.values())


def test_the_motion_fit_stays_on_the_canonical_model_and_its_loss_falls(tiny_demo, monkeypatch):
    """No divergence (issue 14): frame 0 within one grid footprint of the canonical model (median), the total loss
    of the last steps below that of the first; fit.json says so and reports the warm start."""
    scene, root = tiny_demo
    monkeypatch.setenv("DROPS_OUTPUTS", str(root / "outputs-health"))
    runner = Runner(
        load_pipeline(overrides=TINY + ["dmp_fit.iterations=40", "dmp_fit.warm_iterations=60"]),
        scene,
        store=ArtifactStore(root / "store"),
        show_progress=False,
    )
    runner.run(until="dmp_fit")
    fit = json.loads((runner.artifact("dmp_fit") / "fit.json").read_text())
    assert fit["warm_start"] == "tracks" and fit["warm_start_steps"] == 60
    assert fit["frame0_shift_median"] < fit["grid_footprint_median"]
    assert fit["loss_last"] < fit["loss_first"]
    assert fit["diverged"] is False


@pytest.mark.slow
def test_demo_cpu_profile_end_to_end(tmp_path, monkeypatch):
    """The built-in demo with the default cpu profile: the numbers users see from `make run SEQ=demo`."""
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "outputs"))
    scene = generate_demo(tmp_path / "demo", progress=False)
    Runner(load_pipeline(), scene, store=ArtifactStore(tmp_path / "store"), show_progress=False).run()
    metrics = json.loads((tmp_path / "outputs" / "demo" / "metrics.json").read_text())
    # `make run SEQ=demo` at 4085598: masked PSNR 14.87 dB, EPE 0.0480 m (docs/results.md; 4150d9a, before the warm
    # start: 12.68 dB, 0.0580 m); the bounds catch regressions
    assert metrics["psnr"] > 13.5
    assert metrics["epe"] < 0.06
    assert metrics["ceilings"]["motion_oracle"]["psnr"] > metrics["psnr"] > metrics["ceilings"]["static"]["psnr"]

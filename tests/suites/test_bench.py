"""`drops bench`: scenes × variants through the Runner, results.parquet + results.md in the paper's layout; a second
invocation reuses every cached run."""

from __future__ import annotations

import textwrap

from click.testing import CliRunner

from drops_core.cli import cli
from drops_core.io import read_table
from drops_core.suites import load_suite
from tests.helpers.toy_dynamic import make_toy_project


def test_bench_suite(tmp_path, monkeypatch):
    pipe, scene = make_toy_project(tmp_path, monkeypatch)
    suite = tmp_path / "ablation.yaml"
    suite.write_text(
        textwrap.dedent(f"""
        profile: cpu
        pipeline: {pipe}
        scenes: [{scene}]
        variants:
          ours: []
          offset: ["--set dmp_fit.offset=0.08"]
          broken: [nosuchstage.x=1]
    """)
    )
    s = load_suite(suite)
    assert s.name == "ablation" and s.variants["offset"] == ["dmp_fit.offset=0.08"]
    res = CliRunner().invoke(cli, ["bench", str(suite)])
    assert res.exit_code == 1  # one variant fails; the others are still reported
    out = tmp_path / "outputs" / "bench" / "ablation"
    t = read_table(out / "results.parquet").to_pydict()
    assert t["variant"] == ["ours", "offset", "broken"]
    ours, off, broken = ({k: v[i] for k, v in t.items()} for i in range(3))
    assert ours["psnr"] > off["psnr"] and ours["epe"] < off["epe"]
    assert ours["lpips"] is None and ours["clip"] is None  # unavailable → null, never a number
    assert broken["error"] and "nosuchstage" in broken["error"]
    assert ours["time_s"] > 0 and ours["stages_ran"] == 2
    md = (out / "results.md").read_text()
    assert "| Method | PSNR ↑ | SSIM ↑ | LPIPS ↓ | CLIP ↑ | EPE ↓ | δ0.05 ↑ | δ0.1 ↑ | time (s) |" in md
    assert "| ours | **" in md and "n/a" in md and "broken (failed)" in md

    res = CliRunner().invoke(cli, ["bench", str(suite), "--out", str(tmp_path / "b2")])
    t2 = read_table(tmp_path / "b2" / "results.parquet").to_pydict()
    assert t2["stages_ran"][:2] == [0, 0] and t2["psnr"][:2] == t["psnr"][:2]
    assert t2["time_s"][0] == t["time_s"][0]


def test_ablation_bench_rewrites_only_its_block(tmp_path):
    """bench/ablation.py replaces the marked table block of docs/results.md and keeps the hand-written rest."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "bench" / "ablation.py"
    spec = importlib.util.spec_from_file_location("bench_ablation", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    doc = tmp_path / "results.md"
    doc.write_text("# Results\n\nintro\n")
    mod.write_marked_block(doc, "table v1\n")
    doc.write_text(doc.read_text() + "\n## In-the-wild\nkept\n")
    mod.write_marked_block(doc, "table v2\n")
    text = doc.read_text()
    assert "table v2" in text and "table v1" not in text
    assert text.startswith("# Results\n\nintro\n") and text.rstrip().endswith("kept")
    assert text.count(mod.BEGIN) == text.count(mod.END) == 1

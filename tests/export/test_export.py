"""Exports parse: PLYs read back by plyfile and trimesh, MP4s decode with the expected frame counts, report.html
references only files that exist (or data URIs); `drops run` publishes them into outputs/<scene>/ and
`drops export --out` writes the same set."""

from __future__ import annotations

import json
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from drops_core.cli import cli
from drops_core.formats.trajectories import read_trajectories
from drops_core.gaussians import GaussianSet
from tests.helpers.toy_dynamic import make_toy_project, toy_model

FILES = [
    "canonical.ply",
    "trajectories.parquet",
    "orbit.mp4",
    "tracks.png",
    "tracks.mp4",
    "metrics.json",
    "report.html",
    "per_frame.png",
    "cameras.parquet",
    "scene_info.json",
    "gt_tracks.parquet",
    "viewer.html",
    "animated.glb",
    "animated.usdc",
]


class _Refs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs = []

    def handle_starttag(self, tag, attrs):
        self.refs += [v for k, v in attrs if k in ("src", "href") and v is not None]


def report_refs(path: Path) -> list[str]:
    p = _Refs()
    p.feed(path.read_text(encoding="utf-8"))
    return p.refs


@pytest.fixture
def ran(tmp_path, monkeypatch):
    pipe, scene = make_toy_project(tmp_path, monkeypatch)
    res = CliRunner().invoke(cli, ["run", str(scene), "--pipeline", str(pipe)])
    assert res.exit_code == 0, res.output
    return pipe, scene, tmp_path / "outputs" / "toy"


def _check_exports(out: Path, frames: int, orbit_frames: int, per_frame: bool):
    import trimesh
    from plyfile import PlyData

    from drops_core.viz.video import count_frames

    for f in FILES:
        assert (out / f).is_file(), f
    model = toy_model()
    ply = PlyData.read(str(out / "canonical.ply"))["vertex"]
    assert ply.count == len(model.canonical)
    assert {"x", "f_dc_0", "opacity", "scale_0", "rot_0"} <= set(ply.data.dtype.names)
    mesh = trimesh.load(str(out / "canonical.ply"))
    np.testing.assert_allclose(np.asarray(mesh.vertices), model.canonical.means.numpy(), atol=1e-6)
    g = GaussianSet.load_ply(out / "canonical.ply")
    np.testing.assert_allclose(g.colors.numpy(), model.canonical.colors.numpy(), atol=1e-5)
    means, _ = read_trajectories(out / "trajectories.parquet")
    np.testing.assert_allclose(means.numpy(), model.means.numpy(), atol=1e-6)
    plys = sorted((out / "frames").glob("frame_*.ply")) if (out / "frames").exists() else []
    assert len(plys) == (frames if per_frame else 0)
    if per_frame:
        v = PlyData.read(str(plys[-1]))["vertex"]
        np.testing.assert_allclose(np.stack([v["x"], v["y"], v["z"]], 1), model.means[-1].numpy(), atol=1e-6)
    assert count_frames(out / "orbit.mp4") == orbit_frames
    assert count_frames(out / "tracks.mp4") == frames
    refs = report_refs(out / "report.html")
    assert any(r.startswith("data:image/png;base64,") for r in refs)
    assert "orbit.mp4" in refs and "tracks.mp4" in refs and "viewer.html" in refs  # the 4D recording
    for r in refs:
        assert r.startswith("data:") or (out / r).is_file(), r
    html = (out / "report.html").read_text()
    assert "Loss curves" in html and "3D tracks" in html and "render | ground truth" in html
    assert "Per-frame quality" in html and "alt='per-frame quality'" in html
    assert "alt='animated mesh'" in html and "animated.glb" in refs and "animated.usdc" in refs


def test_drops_run_publishes_exports(ran):
    pipe, scene, out = ran
    _check_exports(out, frames=4, orbit_frames=8, per_frame=True)
    m = json.loads((out / "metrics.json").read_text())
    assert m["psnr"] > 40 and m["lpips"] == "unavailable" and m["epe"] == pytest.approx(0.0, abs=1e-6)
    assert "PSNR (masked)" in (out / "report.html").read_text()
    # the references: the toy's fit is its GT motion, so the motion oracle matches it and the static model does not
    assert set(m["ceilings"]) == {"static", "motion_oracle"}
    assert m["ceilings"]["motion_oracle"]["psnr"] > 30 > m["ceilings"]["static"]["psnr"]
    assert m["ceilings"]["static"]["epe"] > 10 * m["ceilings"]["motion_oracle"]["epe"]
    assert "Against the references" in (out / "report.html").read_text()


def test_drops_export_cli(ran, tmp_path):
    pipe, scene, _ = ran
    out = tmp_path / "exported"
    res = CliRunner().invoke(
        cli,
        [
            "export",
            str(scene),
            "--out",
            str(out),
            "--pipeline",
            str(pipe),
            "--no-per-frame-ply",
            "--set",
            "export.orbit_frames=6",
        ],
    )
    assert res.exit_code == 0, res.output
    # the flag overrides the pipeline's per_frame_ply (true in the toy pipeline) and --set reaches the export params;
    # both change export params only: dmp_fit and evaluate are still cached, so metrics are in the report
    _check_exports(out, frames=4, orbit_frames=6, per_frame=False)
    assert json.loads((out / "metrics.json").read_text())["num_views"] == 8


def test_report_without_metrics_and_missing_videos(tmp_path):
    from drops_core.viz.report import write_report

    p = write_report(
        tmp_path / "r" / "report.html",
        "t",
        None,
        previews=[("v", np.zeros((12, 12, 3)), np.ones((12, 12, 3)))],
        videos={"orbit": "orbit.mp4"},
    )
    assert "Not evaluated" in p.read_text()
    assert all(r.startswith("data:") for r in report_refs(p))  # the absent orbit.mp4 is not referenced


def _per_view(psnr, frames=(0, 0, 1, 1, 2, 2), views=(0, 1, 0, 1, 0, 1)):
    n = len(frames)
    return {
        "split": ["test"] * n,
        "view": list(views),
        "frame": list(frames),
        "psnr": list(psnr),
        "psnr_full": [20.0 + 0.5 * i for i in range(n)],
    }


def _png_size(path):
    from drops_core.io import read_image

    return read_image(path).shape[:2]


def test_plot_per_frame_two_panels_and_references(tmp_path):
    from drops_core.viz.per_frame import frame_means, plot_per_frame

    tracking = {"frame": [0, 1, 2], "epe_all": [0.01, 0.02, None], "epe_vis": [0.005, 0.01, 0.02], "n_all": [5] * 3}
    refs = {"static": {"psnr": 18.0, "epe": 0.05}, "motion oracle": {"psnr": [30.0, 28.0], "psnr_frame": [0, 2]}}
    p = plot_per_frame(
        _per_view([25.0, 26.0, None, 27.0, 28.0, 28.5]), tracking, tmp_path / "a" / "pf.png", "t", references=refs
    )
    one = plot_per_frame(_per_view([25.0, 26.0, None, 27.0, 28.0, 28.5]), {"frame": []}, tmp_path / "one.png")
    assert p.is_file() and _png_size(p) == (520, 700)  # PSNR over EPE
    assert _png_size(one) == (280, 700)  # an empty tracking table (no GT tracks): the PSNR panel only
    f, m = frame_means(np.array([0, 0, 1, 1]), np.array([25.0, 26.0, np.nan, 27.0]))
    np.testing.assert_array_equal(f, [0, 1])
    np.testing.assert_allclose(m, [25.5, 27.0])


def test_plot_per_frame_without_masks_tracks_or_views(tmp_path):
    from drops_core.viz.per_frame import _psnr_key, plot_per_frame

    no_masks = _per_view([None] * 6)
    assert _psnr_key(no_masks) == "psnr_full"  # no masked PSNR anywhere: the full-image PSNR is plotted
    assert _png_size(plot_per_frame(no_masks, None, tmp_path / "a.png")) == (280, 700)
    empty = {"split": [], "view": [], "frame": [], "psnr": [], "psnr_full": []}
    assert _psnr_key(empty) is None
    assert plot_per_frame(empty, None, tmp_path / "b.png", references={"static": {"epe": 0.1}}).is_file()


def test_per_frame_figure_from_eval_tables_and_in_report(tmp_path):
    from drops_core.export import _per_frame_figure
    from drops_core.io import write_table
    from drops_core.viz.report import write_report

    ev = tmp_path / "evaluate"
    write_table(ev / "per_view.parquet", _per_view([25.0, None, 26.0, 27.0, None, 28.0]))
    write_table(ev / "per_frame_tracking.parquet", {"frame": np.zeros(0, np.int32)})  # the scene has no GT tracks
    assert _per_frame_figure(None, tmp_path, "t") is None
    p = _per_frame_figure(ev, tmp_path / "out", "t")
    assert p == tmp_path / "out" / "per_frame.png" and _png_size(p) == (280, 700)
    r = write_report(tmp_path / "out" / "report.html", "t", {"psnr": 26.5}, per_frame=p)
    assert "Per-frame quality" in r.read_text() and all(x.startswith("data:image/png") for x in report_refs(r))


def test_mp4_odd_size_is_padded(tmp_path):

    from drops_core.viz.video import count_frames, write_mp4

    frames = [np.full((15, 21, 3), i / 5.0) for i in range(5)]
    p = write_mp4(tmp_path / "v.mp4", frames, fps=5)
    assert count_frames(p) == 5
    import imageio_ffmpeg

    meta = next(imageio_ffmpeg.read_frames(str(p)))
    assert tuple(meta["size"]) == (22, 16) and "h264" in meta["codec"]

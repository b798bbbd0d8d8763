"""The 4D viewer's scene building on a tiny fitted result (the toy sphere's published files): splat count,
positions at frame t equal to trajectories.parquet, track polylines, camera frustums; the viser scene it builds;
the offline recording; and the CLI's errors (no fitted model, port in use)."""

from __future__ import annotations

import json
import socket

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from drops_core.cli import cli
from drops_core.errors import InputError, MissingArtifactError
from drops_core.export import per_frame_ply_wanted, write_viewer_inputs
from drops_core.quaternion import quat_to_matrix_numpy
from drops_core.scene import load_scene
from drops_core.viewer import geometry as geo
from drops_core.viewer.data import load_results, resolve_results
from drops_core.viewer.recording import recording_subset, write_recording
from tests.helpers.toy_dynamic import make_toy_scene, toy_model


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """A results folder as export publishes it: canonical.ply, trajectories.parquet and the viewer's inputs."""
    from drops_core.formats.trajectories import write_trajectories

    root = tmp_path_factory.mktemp("viewer")
    model = toy_model()
    scene = load_scene(make_toy_scene(root / "scene", model, size=24))
    out = root / "outputs" / "toy"
    model.canonical.save_ply(out / "canonical.ply")
    write_trajectories(out / "trajectories.parquet", model.means, model.quats)
    write_viewer_inputs(model, scene, out)
    return out, scene, model


def _rows_at(path, frame):
    t = pq.read_table(path).to_pydict()
    f = np.asarray(t["frame"])
    order = np.argsort(np.asarray(t["gaussian"])[f == frame])
    return np.stack([np.asarray(t[k])[f == frame][order] for k in "xyz"], 1)


def test_load_results_reads_the_published_files(results):
    out, scene, model = results
    d = load_results(out)
    assert d.num_gaussians == len(model.canonical) == 400 and d.num_frames == 4
    assert d.fps == scene.fps == 10.0 and d.name == "toy" and d.notes == []
    assert sorted({c.split for c in d.cameras}) == ["prescan", "test", "video"]
    assert len(d.cameras) == len(scene.views)
    assert d.gt_tracks.shape == (4, 20, 3)
    np.testing.assert_allclose(d.gt_tracks[2], model.means[2].numpy()[np.arange(0, 400, 20)], atol=1e-6)


@pytest.mark.parametrize("frame", [0, 3])
def test_splats_at_frame_are_the_trajectories(results, frame):
    out, _, model = results
    d = load_results(out)
    s = geo.splats(d.model, frame)
    assert s["centers"].shape == (400, 3) and s["covariances"].shape == (400, 3, 3)
    assert s["rgbs"].shape == (400, 3) and s["opacities"].shape == (400, 1)
    np.testing.assert_allclose(s["centers"], _rows_at(out / "trajectories.parquet", frame), atol=1e-6)
    # covariance = R diag(s²) Rᵀ: symmetric, eigenvalues the squared scales, and R's axes as eigenvectors
    R = quat_to_matrix_numpy(d.model.quats[frame].numpy())
    sc = d.model.canonical.scales.numpy().astype(np.float64)
    np.testing.assert_allclose(s["covariances"], np.transpose(s["covariances"], (0, 2, 1)), atol=1e-9)
    np.testing.assert_allclose(
        np.einsum("nji,njk,nkl->nil", R, s["covariances"], R), np.einsum("ni,ij->nij", sc**2, np.eye(3)), atol=1e-6
    )


def test_canonical_splats_are_the_canonical_ply(results):
    out, _, model = results
    s = geo.splats(load_results(out).model, None)
    np.testing.assert_allclose(s["centers"], model.canonical.means.numpy(), atol=1e-6)
    np.testing.assert_allclose(s["opacities"][:, 0], model.canonical.opacities.numpy(), atol=1e-5)


def test_quat_to_matrix_rotates_about_z():
    a = 0.7
    R = quat_to_matrix_numpy(np.array([np.cos(a / 2), 0, 0, np.sin(a / 2)]))
    np.testing.assert_allclose(R @ [1, 0, 0], [np.cos(a), np.sin(a), 0], atol=1e-12)


def test_track_polylines_with_tail():
    paths = np.arange(5 * 2 * 3, dtype=float).reshape(5, 2, 3)  # T=5, M=2
    colours = np.array([[255, 0, 0], [0, 0, 255]], np.uint8)
    seg, col = geo.tail_segments(paths, colours, frame=4, tail=2)
    assert seg.shape == (4, 2, 3) and col.shape == (4, 2, 3)  # frames 2→3, 3→4 for both tracks
    np.testing.assert_allclose(seg[:, 0], paths[2:4].reshape(-1, 3))
    np.testing.assert_allclose(seg[:, 1], paths[3:5].reshape(-1, 3))
    np.testing.assert_array_equal(col[:, 0], np.tile(colours, (2, 1)))
    assert len(geo.tail_segments(paths, colours, frame=0, tail=5)[0]) == 0
    assert len(geo.tail_segments(paths, colours, frame=3, tail=0)[0]) == 0
    assert len(geo.tail_segments(paths, colours, frame=4, tail=99)[0]) == 8  # the whole history
    paths[3, 1] = np.nan  # a GT track missing a frame: its two segments through it are left out
    assert len(geo.tail_segments(paths, colours, frame=4, tail=4)[0]) == 8 - 2


def test_fitted_tracks_follow_the_gaussians(results):
    out, _, model = results
    d = load_results(out)
    paths, colours = geo.track_paths(d.model, 30)
    assert paths.shape == (4, 30, 3) and colours.shape == (30, 3)
    m = model.means.numpy()
    idx = [int(np.argmin(np.linalg.norm(m[0] - p, axis=1))) for p in paths[0]]
    np.testing.assert_allclose(paths, m[:, idx], atol=1e-6)
    assert len(set(idx)) == 30


def test_frustum_is_the_camera(results):
    out, scene, _ = results
    d = load_results(out)
    row = geo.cameras_at(d.cameras, "video", 2)[0]
    assert row.frame == 2
    cam = scene.video_frame(2).camera
    f = geo.frustum(row.camera)
    np.testing.assert_allclose(f["position"], cam.center, atol=1e-9)
    R = quat_to_matrix_numpy(np.asarray(f["wxyz"]))
    np.testing.assert_allclose(R, cam.c2w[:3, :3], atol=1e-6)  # OpenCV axes: +z = viewing direction
    assert f["fov"] == pytest.approx(2 * np.arctan(cam.height / 2 / cam.fy)) and f["aspect"] == 1.0
    assert len(geo.cameras_at(d.cameras, "test", 3)) == 2
    assert [r.frame for r in geo.cameras_at(d.cameras, "prescan", 3)] == [0, 0]  # pre-scan: frame 0 only


def test_four_d_scene_on_a_viser_server(results):
    import viser

    from drops_core.viewer.scene import FourDScene, SceneOptions

    out, scene, _ = results
    d = load_results(out)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        s = FourDScene(server.scene, d, SceneOptions(num_tracks=25, tail=2))
        np.testing.assert_allclose(s.nodes["deformed"].centers, _rows_at(out / "trajectories.parquet", 0), atol=1e-6)
        assert not s.nodes["tracks"].visible  # frame 0: no history yet
        assert len(s.nodes["test"]) == 2 and len(s.nodes["prescan"]) == 2
        s.set_frame(3)
        np.testing.assert_allclose(s.nodes["deformed"].centers, _rows_at(out / "trajectories.parquet", 3), atol=1e-6)
        assert s.nodes["tracks"].visible and s.nodes["tracks"].points.shape == (2 * 25, 2, 3)
        assert s.nodes["gt_tracks"].points.shape == (2 * 20, 2, 3)
        np.testing.assert_allclose(s.nodes["video"].position, scene.video_frame(3).camera.center, atol=1e-6)
        s.set_tail(1)
        assert s.nodes["tracks"].points.shape == (25, 2, 3)
        s.set_num_tracks(7)
        assert s.nodes["tracks"].points.shape == (7, 2, 3)
        s.set_visible("tracks", False)
        assert not s.nodes["tracks"].visible
        s.set_visible("canonical", True)
        assert s.nodes["canonical"].visible
    finally:
        server.stop()


def test_recording_is_a_self_contained_page(results, tmp_path):
    out, _, _ = results
    path, kept = write_recording(load_results(out), tmp_path / "viewer.html", max_mb=64.0)
    html = path.read_text()
    assert kept == 400 and "window.__VISER_EMBED_DATA__=" in html and "<script src=" not in html
    assert recording_subset(1000, 10, max_mb=1000 * 10 * 32 / 1e6).tolist() == list(range(1000))
    sub = recording_subset(1000, 10, max_mb=100 * 10 * 32 / 1e6)
    assert len(sub) == 100 and sub[0] == 0 and sub[-1] == 999


def test_per_frame_ply_auto_has_a_size_limit():
    m = toy_model()  # 400 Gaussians x 4 frames x 68 bytes = 0.1 MB
    assert per_frame_ply_wanted("auto", 1, m)
    assert not per_frame_ply_wanted("auto", 0.05, m)
    assert per_frame_ply_wanted(True, 0, m)
    assert not per_frame_ply_wanted(False, 1e9, m)


def test_missing_model_names_the_command(tmp_path):
    (tmp_path / "toy").mkdir()
    with pytest.raises(MissingArtifactError, match=r"drops run toy"):
        load_results(tmp_path / "toy")
    res = CliRunner().invoke(cli, ["view", str(tmp_path / "toy")])
    assert res.exit_code == 2 and "no fitted model" in res.output and "drops run" in res.output
    assert "Traceback" not in res.output


def test_mismatched_files_are_an_error(results, tmp_path):
    import shutil

    from drops_core.formats.trajectories import write_trajectories

    out, _, model = results
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    write_trajectories(bad / "trajectories.parquet", model.means[:, :10], model.quats[:, :10])
    with pytest.raises(InputError, match="different runs"):
        load_results(bad)


def test_older_export_without_cameras_still_opens(results, tmp_path):
    import shutil

    out, _, _ = results
    old = tmp_path / "old"
    shutil.copytree(out, old)
    for f in ("cameras.parquet", "scene_info.json", "gt_tracks.parquet"):
        (old / f).unlink()
    d = load_results(old)
    assert d.cameras == [] and d.gt_tracks is None and d.fps == 30.0 and len(d.notes) == 2


def test_port_in_use_is_a_clear_error(results):
    out, _, _ = results
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        res = CliRunner().invoke(cli, ["view", str(out), "--port", str(port)])
    assert res.exit_code == 2 and f"port {port} on 127.0.0.1 is in use" in res.output and "--port" in res.output


def test_resolve_results(results, tmp_path, monkeypatch):
    out, scene, _ = results
    monkeypatch.setenv("DROPS_OUTPUTS", str(out.parent))
    assert resolve_results(str(out)) == out  # a results folder as it is
    assert resolve_results(str(scene.root)) == out  # a scene folder: outputs/<its scene.json name>
    assert resolve_results("toy") == out
    assert json.loads((out / "scene_info.json").read_text())["fps"] == 10.0

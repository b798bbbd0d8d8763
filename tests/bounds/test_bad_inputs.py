"""Issue 30, part B: every bad input is one line. Absurd numbers (NaN, inf, 1e±300, negative counts), malformed
``--set`` YAML and pipeline.yaml, a non-object ``generator``, over-long names and scene files symlinked out of the
scene are refused by the real commands (click's CliRunner) with exit 2, one line naming the file or value and the
fix, no traceback and nothing written; legitimate inputs (real cameras, mm-scale coordinates, 4K images, long
clips, every profile's params) still pass. The bounds are those of drops_core.bounds, used by every layer."""

from __future__ import annotations

import dataclasses
import json
import shutil
import typing

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml
from click.testing import CliRunner

from drops_core import bounds
from drops_core.cli import cli
from drops_core.pipeline.config import DEFAULT_PIPELINE, load_pipeline
from drops_core.pipeline.params import bounds_of, is_params_class
from drops_core.scene.validate import validate_scene
from tests.conftest import make_tiny_scene


@pytest.fixture
def env(tmp_path, monkeypatch):
    """Store and outputs in tmp (both must stay absent after a refused command)."""
    monkeypatch.setenv("DROPS_ARTIFACTS", str(tmp_path / "store"))
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "outputs"))
    return tmp_path


@pytest.fixture
def scene(tmp_path):
    """A valid tiny scene (16 × 16 images, 3 frames) with GT tracks."""
    root = make_tiny_scene(tmp_path / "scene")
    k = np.repeat(np.arange(5, dtype=np.int32), 3)
    f = np.tile(np.arange(3, dtype=np.int32), 5)
    xyz = np.random.default_rng(0).normal(size=(15, 3)) * 0.1
    cols = {"track": k, "frame": f, "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], "visible": np.ones(15, bool)}
    pq.write_table(pa.table(cols), root / "gt_tracks.parquet")
    assert validate_scene(root) == []
    return root


def _invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def _one_line(res, *fragments):
    """Exit 2, exactly one output line (``error: ...``) holding every fragment, no traceback."""
    lines = res.output.strip().splitlines()
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output and len(lines) == 1 and lines[0].startswith("error: "), res.output
    for frag in fragments:
        assert frag in lines[0], (frag, lines[0])


def _one_problem(res, *fragments):
    """``drops validate``: exit 2, its header and exactly one problem line holding every fragment."""
    lines = res.output.strip().splitlines()
    assert res.exit_code == 2 and "Traceback" not in res.output, res.output
    problems = [line for line in lines[1:] if line.startswith("  - ")]
    assert len(problems) == 1 == len(lines) - 1, res.output
    for frag in fragments:
        assert frag in problems[0], (frag, problems[0])


def _nothing_written(env):
    assert not (env / "store").exists() and not (env / "outputs").exists()


# ------------------------------------------------------------------------------------------------- --set / params


@pytest.mark.parametrize(
    "item, fragments",
    [
        ("dmp_fit.iterations=-5", ["dmp_fit.iterations is -5", "an integer in 1..10000000", "--set"]),
        ("dmp_fit.lr=.nan", ["dmp_fit.lr is nan", "NaN and inf are refused", "--set"]),
        ("dmp_fit.lr=.inf", ["dmp_fit.lr is inf"]),
        ("dmp_fit.weights.track=-1", ["dmp_fit.weights.track is -1.0", ">= 0"]),
        ("tracks.num_queries=0", ["tracks.num_queries is 0", "1..100000000"]),
        ("masks.first_box=[0, 0, .nan, 5]", ["masks.first_box is nan"]),
        ("dmp_fit.lr=[1", ["--set dmp_fit.lr='[1'", "not valid YAML", "quote a string"]),
        ("dmp_fit.lr=!!python/object/apply:os.system [touch PWNED]", ["not valid YAML", "python/object/apply"]),
    ],
)
def test_bad_set_is_one_line_before_anything_runs(env, scene, item, fragments, monkeypatch):
    monkeypatch.chdir(env)
    _one_line(_invoke("run", scene, "--set", item), *fragments)
    _nothing_written(env)
    assert not (env / "PWNED").exists()


def test_bad_set_in_params_command(env):
    _one_line(_invoke("params", "dmp_fit", "--set", "dmp_fit.iterations=-5"), "iterations is -5")


def _pipeline_copy(tmp_path, edit) -> str:
    doc = yaml.safe_load(DEFAULT_PIPELINE.read_text())
    edit(doc)
    path = tmp_path / "pipeline.yaml"
    path.write_text(yaml.safe_dump(doc))
    return str(path)


def test_out_of_bounds_profile_value_names_the_profile(env, tmp_path):
    path = _pipeline_copy(tmp_path, lambda d: d["profiles"]["paper"]["params"]["dmp_fit"].update(iterations=-1))
    res = _invoke("params", "dmp_fit", "--profile", "paper", "--pipeline", path)
    _one_line(res, "dmp_fit.iterations is -1", f"fix the value in profile 'paper' of {path}")
    _one_line(_invoke("params", "dmp_fit", "--pipeline", _pipeline_copy(tmp_path, _nan_lr)), "lr is nan")


def _nan_lr(doc):
    doc["stages"]["dmp_fit"]["params"]["lr"] = float("nan")


@pytest.mark.parametrize(
    "text, fragments",
    [
        ("stages: !!python/object/apply:os.system [touch PWNED]\n", ["not valid YAML", "!!python/... are refused"]),
        ("stages: [cameras, masks]\nprofiles: {cpu: {}}\n", ["'stages' must be a mapping", "got a list"]),
        ("- a\n- b\n", ["expected a mapping with 'stages:'"]),
        ("stages: {a: {module: stages.cameras, needs: cameras}}\nprofiles: {cpu: {}}\n", ["'needs' must be a list"]),
        ("stages: {a: [1]}\nprofiles: {cpu: {}}\n", ["stage 'a' must be a mapping"]),
        ("stages: {a: {module: x}}\nprofiles: {cpu: {params: [1]}}\n", ["'params' must be a mapping"]),
        ("stages: {a: {module: x\n", ["not valid YAML", "line"]),
    ],
)
def test_malformed_pipeline_yaml_is_one_line(env, scene, tmp_path, text, fragments, monkeypatch):
    monkeypatch.chdir(env)
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    _one_line(_invoke("run", scene, "--pipeline", path), str(path), *fragments)
    _nothing_written(env)
    assert not (env / "PWNED").exists()


def test_every_profile_resolves_within_the_bounds():
    for profile in ("cpu", "paper"):
        cfg = load_pipeline(profile=profile)
        assert cfg.stages["dmp_fit"].params["iterations"] >= 1


def _numeric_fields(cls, prefix=""):
    """(dotted name, hint) of every int / float field of a Params class and its groups."""
    for f in dataclasses.fields(cls):
        hint = typing.get_type_hints(cls)[f.name]
        if is_params_class(hint):
            yield from _numeric_fields(hint, f"{prefix}{f.name}.")
        elif any(t in (int, float) for t in (hint, *typing.get_args(hint))):
            yield prefix + f.name, cls, f.name


def test_every_numeric_param_declares_its_bounds():
    """A field that is a number (or a number or None) names its Range beside it (drops_core.bounds)."""
    unbounded = []
    for name, spec in load_pipeline().stages.items():
        for dotted, cls, field in _numeric_fields(spec.params_class):
            if bounds_of(cls)[field] is None:
                unbounded.append(f"{name}.{dotted}")
    assert unbounded == []


# ----------------------------------------------------------------------------------------------------- scene files


def _edit_table(path, **cells):
    t = pq.read_table(path)
    cols = t.to_pydict()
    for col, value in cells.items():
        cols[col][0] = value
    pq.write_table(pa.table(cols, schema=t.schema), path)


def _edit_json(root, **changes):
    meta = json.loads((root / "scene.json").read_text())
    meta.update(changes)
    (root / "scene.json").write_text(json.dumps(meta))


def _w2c_with_translation(root, t):
    m = list(pq.read_table(root / "cameras.parquet").column("w2c")[0].as_py())
    m[3] = t
    return m


@pytest.mark.parametrize(
    "edit, fragments",
    [
        (lambda r: _edit_table(r / "cameras.parquet", fx=1e-300), ["row 0", "fx is 1e-300", "field of view"]),
        (lambda r: _edit_table(r / "cameras.parquet", fy=5e6), ["fy is 5000000.0", "in mm must be converted"]),
        (lambda r: _edit_table(r / "cameras.parquet", cx=1e300), ["cx is 1e+300", "100 image sizes"]),
        (lambda r: _edit_table(r / "cameras.parquet", w2c=_w2c_with_translation(r, 1e300)), ["translation", "1e+300"]),
        (lambda r: _edit_json(r, fps=1e308), ["'fps' is 1e+308", "<= 1000"]),
        (lambda r: _edit_json(r, generator="demo"), ["'generator' is 'demo'", "expected an object"]),
        (lambda r: _edit_json(r, generator={"scale": 0}), ["'generator.scale' is 0", ">= 1e-06"]),
        (lambda r: _edit_table(r / "gt_tracks.parquet", x=1e300), ["column 'x'", "beyond ±1e+06", "1e+300"]),
        (lambda r: _edit_table(r / "cameras.parquet", image="a" * 300 + "/x.png"), ["300-byte name", "rename"]),
    ],
)
def test_absurd_scene_values_are_one_problem(scene, edit, fragments):
    edit(scene)
    _one_problem(_invoke("validate", scene), *fragments)


def test_absurd_scene_value_stops_run_before_anything_is_written(env, scene, monkeypatch):
    monkeypatch.chdir(env)
    _edit_json(scene, generator="demo")
    res = _invoke("run", scene)
    assert res.exit_code == 2 and "Traceback" not in res.output and "'generator' is 'demo'" in res.output
    _nothing_written(env)


@pytest.mark.parametrize("name", ["scene.json", "cameras.parquet", "gt_tracks.parquet"])
def test_scene_file_symlinked_out_of_the_scene_is_refused(scene, tmp_path, name):
    outside = tmp_path / f"elsewhere_{name}"
    shutil.move(scene / name, outside)
    (scene / name).symlink_to(outside)
    _one_problem(_invoke("validate", scene), name, "outside the scene folder", "copy the file into the scene")


def test_scene_file_symlink_loop_is_one_problem(scene):
    (scene / "cameras.parquet").unlink()
    (scene / "cameras.parquet").symlink_to(scene / "cameras.parquet")
    res = _invoke("validate", scene)
    assert res.exit_code == 2 and "Traceback" not in res.output and "cameras.parquet" in res.output, res.output


@pytest.mark.parametrize("name", ["scene.json", "cameras.parquet", "gt_tracks.parquet"])
def test_scene_file_symlinked_inside_the_scene_is_read(scene, name):
    (scene / "meta").mkdir()
    shutil.move(scene / name, scene / "meta" / name)
    (scene / name).symlink_to(scene / "meta" / name)
    assert validate_scene(scene) == []


def test_gt_tracks_beyond_the_row_bound_are_refused_without_reading_them(scene, monkeypatch):
    monkeypatch.setattr(bounds, "MAX_GT_TRACK_ROWS", 10)
    _one_problem(_invoke("validate", scene), "gt_tracks.parquet: has 15 rows", "keep a subset")


def test_gt_tracks_beyond_the_cell_bound_are_refused(scene, monkeypatch):
    from drops_core.errors import InputError
    from drops_core.scene.format import read_gt_tracks

    monkeypatch.setattr(bounds, "MAX_GT_TRACK_CELLS", 14)
    _one_problem(_invoke("validate", scene), "5 distinct tracks × 3 frames")
    monkeypatch.setattr("drops_core.scene.format.MAX_GT_TRACK_CELLS", 14)
    with pytest.raises(InputError, match="5 tracks × 3 frames"):
        read_gt_tracks(scene / "gt_tracks.parquet", 3)


def test_gt_tracks_read_column_by_column_match_the_table(scene):
    from drops_core.scene import load_scene

    xyz, vis, ids = load_scene(scene).load_gt_tracks()
    t = pq.read_table(scene / "gt_tracks.parquet").to_pydict()
    assert xyz.shape == (3, 5, 3) and vis.all() and list(ids) == [0, 1, 2, 3, 4]
    for k, f, x in zip(t["track"], t["frame"], t["x"]):
        assert xyz[f, k, 0] == x


# --------------------------------------------------------------------------------------- legitimate captures pass

# (width, height, fx, cx, cy): real cameras and crops
REAL_CAMERAS = [
    (3840, 2160, 3000.0, 1919.5, 1079.5),  # phone 4K main camera (~65° horizontal)
    (3840, 2160, 1100.0, 1900.0, 1100.0),  # action camera, 120° wide, undistorted
    (7680, 4320, 60000.0, 3839.5, 2159.5),  # 8K behind a 600 mm lens (~7°)
    (1920, 1080, 180.0, 959.5, 539.5),  # 158° ultra-wide, undistorted
    (256, 256, 5000.0, 3000.0, -2000.0),  # a 256-pixel crop far from the sensor centre
    (16384, 16384, 12000.0, 8191.5, 8191.5),  # the largest image side
]


@pytest.mark.parametrize("w, h, f, cx, cy", REAL_CAMERAS)
def test_real_cameras_are_within_the_bounds(w, h, f, cx, cy):
    assert bounds.focal_problem(f, w, h) is None
    assert bounds.principal_point_problem(cx, w, max(w, h)) is None
    assert bounds.principal_point_problem(cy, h, max(w, h)) is None


def test_real_clips_and_units_are_within_the_bounds():
    for fps in (0.5, 23.976, 30, 60, 240, 1000):
        assert bounds.FPS.problem(fps) is None
    for frames in (1, 60, 300, 18_000, 100_000):  # 18 000: 10 minutes at 30 fps
        assert bounds.NUM_FRAMES.problem(frames) is None
    for coordinate in (1e-6, -2100.0, 250_000.0):  # micrometre detail, 2.1 m in mm, a 250 m site in mm
        assert bounds.COORDINATE.problem(coordinate) is None


def test_millimetre_scale_scene_still_validates(scene):
    """Coordinates 1000× larger (a tool writing millimetres): the bounds are loose enough."""
    t = pq.read_table(scene / "cameras.parquet")
    cols = t.to_pydict()
    for m in cols["w2c"]:
        m[3], m[7], m[11] = m[3] * 1000, m[7] * 1000, m[11] * 1000
    cols["depth"] = [None] * len(cols["depth"])  # (the depth EXRs are metres)
    pq.write_table(pa.table(cols, schema=t.schema), scene / "cameras.parquet")
    g = pq.read_table(scene / "gt_tracks.parquet").to_pydict()
    g.update({c: [v * 1000 for v in g[c]] for c in "xyz"})
    pq.write_table(pa.table(g), scene / "gt_tracks.parquet")
    assert validate_scene(scene) == []


# ------------------------------------------------------------------------------------------------------ importers


def _transforms(tmp_path, **frame_keys):
    """A one-image transforms.json (40 × 30 PNG) with ``frame_keys`` in its frame, and a one-frame video folder."""
    import cv2

    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((30, 40, 3), np.uint8))
    (tmp_path / "video").mkdir()
    cv2.imwrite(str(tmp_path / "video" / "00000.png"), np.zeros((30, 40, 3), np.uint8))
    frame = {"file_path": "a.png", "transform_matrix": np.eye(4).tolist(), "fl_x": 40.0, "w": 40, "h": 30}
    frame.update(frame_keys)
    path = tmp_path / "transforms.json"
    path.write_text(json.dumps({"frames": [frame]}))
    return path


@pytest.mark.parametrize(
    "keys, fragments",
    [
        ({"fl_x": "abc"}, ["frame 0: 'fl_x' is 'abc'", "expected a finite number"]),
        ({"fl_x": float("nan")}, ["'fl_x' is nan", "NaN and inf are refused"]),
        ({"fl_x": None, "camera_angle_x": 0}, ["'camera_angle_x' is 0", "0 < angle < π"]),
        ({"fl_x": 1e-300}, ["focal length fl_x is 1e-300", "field of view"]),
        ({"cx": 1e300}, ["'cx' is 1e+300"]),
        ({"w": "wide"}, ["'w' is 'wide'", "image size in pixels"]),
        ({"transform_matrix": "identity"}, ["transform_matrix must be a 4×4", "'identity'"]),
        ({"transform_matrix": [[1, 0, 0, 1e300], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}, ["beyond ±1e+06"]),
        ({"k1": "x"}, ["'k1' is 'x'"]),
    ],
)
def test_prepare_nerfstudio_bad_number_is_one_line(tmp_path, keys, fragments):
    path = _transforms(tmp_path, **keys)
    out = tmp_path / "out"
    res = _invoke("prepare", "nerfstudio", path, "--video", tmp_path / "video", "--out", out)
    _one_line(res, str(path), *fragments)
    assert not out.exists()


def test_nerfstudio_legitimate_intrinsics_read(tmp_path):
    from drops_core.datasets.nerfstudio import read_transforms

    (ref,) = read_transforms(_transforms(tmp_path, fl_x=None, camera_angle_x=1.2, cx=20.5))
    assert ref.camera.width == 40 and abs(ref.camera.fx - 20 / np.tan(0.6)) < 1e-9 and ref.camera.cx == 20.0


@pytest.mark.parametrize(
    "spec, flags, fragments",
    [
        ("frames: abc\n", [], ["'frames' is 'abc'", "an integer in 1..100000"]),
        ("fps: 0\n", [], ["'fps' is 0", ">= 0.001"]),
        ("frames: 1000000000\n", [], ["'frames' is 1000000000", "split a longer one"]),
        ('{"frames": 1e9, "joints": {"j": {"amplitude": 1, "period": 1}}}', [], ["'frames' is 1000000000"]),
        ("fps: .nan\n", [], ["'fps' is nan"]),
        ("", ["--frames", "1000000000"], ["--frames is 1000000000"]),
        ("", ["--fps", "nan"], ["--fps is nan"]),
        ("", ["--res", "0"], ["--res is 0"]),
        ("", ["--fov", "180"], ["--fov is 180.0", "under 180°"]),
        ("joints: {j: {amplitude: abc, period: 1}}\n", [], ["joint 'j' amplitude is 'abc'"]),
        ("joints: {j: {amplitude: 1, period: 0}}\n", [], ["joint 'j' period is 0", "seconds"]),
        ("joints: {j: {keyframes: [[0, .inf]]}}\n", [], ["keyframe [0, inf] is inf"]),
    ],
)
def test_prepare_urdf_bad_number_is_one_line(tmp_path, spec, flags, fragments):
    urdf = tmp_path / "robot.urdf"
    urdf.write_text('<robot name="r"><link name="base"/></robot>\n')
    motion = tmp_path / ("motion.json" if spec.startswith("{") else "motion.yaml")
    body = spec if spec.startswith("{") or "joints" in spec else spec + "joints: {j: {amplitude: 1, period: 1}}\n"
    motion.write_text(body)
    out = tmp_path / "out"
    res = _invoke("prepare", "urdf", urdf, "--motion", motion, "--out", out, *flags)
    _one_line(res, *fragments)
    assert not out.exists()


# --------------------------------------------------------------------------------------------------------- viewer


@pytest.fixture
def results(tmp_path):
    """A results folder as export publishes it (canonical.ply + trajectories.parquet of a toy model)."""
    from drops_core.formats.trajectories import write_trajectories
    from tests.helpers.toy_dynamic import toy_model

    model = toy_model(n=50, frames=3)
    out = tmp_path / "outputs" / "toy"
    model.canonical.save_ply(out / "canonical.ply")
    write_trajectories(out / "trajectories.parquet", model.means, model.quats)
    return out


def test_view_bad_ply_is_one_line(results):
    from drops_core.viewer.data import load_results

    assert load_results(results).num_frames == 3  # the legitimate folder loads
    (results / "canonical.ply").write_bytes(b"ply\nformat garbage\n")
    _one_line(_invoke("view", results), "canonical.ply", "not a readable PLY", "drops export")


def test_view_frame_count_of_a_billion_is_one_line(results):
    t = pq.read_table(results / "trajectories.parquet")
    cols = t.to_pydict()
    cols["frame"][-1] = 10**9
    pq.write_table(pa.table(cols, schema=t.schema), results / "trajectories.parquet")
    _one_line(_invoke("view", results), "trajectories.parquet", "outside 0..99999", "drops export")


def test_view_fps_out_of_bounds_is_one_line(results):
    (results / "scene_info.json").write_text(json.dumps({"fps": 1e308}))
    _one_line(_invoke("view", results), "scene_info.json: 'fps' is 1e+308")


def test_view_bad_scene_info_background_is_one_line(results):
    (results / "scene_info.json").write_text(json.dumps({"fps": 30, "background": "white"}))
    _one_line(_invoke("view", results), "scene_info.json", "background null or [r, g, b]")


def test_view_absurd_published_camera_is_one_line(results):
    t = pa.table(
        {
            "split": ["video"],
            "frame": [0],
            "view": [0],
            "width": [16],
            "height": [16],
            "fx": [1e-300],
            "fy": [16.0],
            "cx": [7.5],
            "cy": [7.5],
            "w2c": [np.eye(4).reshape(16).tolist()],
        }
    )
    pq.write_table(t, results / "cameras.parquet")
    _one_line(_invoke("view", results), "cameras.parquet row 0: fx is 1e-300", "drops export")


def test_prepare_demo_with_a_billion_frames_is_one_line(tmp_path):
    out = tmp_path / "demo"
    _one_line(_invoke("prepare", "demo", "--out", out, "--frames", 10**9), "demo --frames is 1000000000")
    assert not out.exists()

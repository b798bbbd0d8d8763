"""validate_scene: a valid scene passes; every broken input gives its own clear message naming file and row."""

from __future__ import annotations

import json
import os

import cv2
import numpy as np
import pyarrow as pa
import pytest

from drops_core.cameras import look_at
from drops_core.errors import SceneValidationError
from drops_core.io import read_table, write_exr, write_png, write_table
from drops_core.scene.format import CAMERA_SCHEMA, load_scene, write_scene
from drops_core.scene.validate import validate_scene

W, H = 8, 6
SPECS = [("prescan", 0, 0), ("video", 0, 0), ("video", 1, 0)]  # the 3 rows of the valid scene


def _write_valid_scene(root):
    """A valid 3-row scene (one prescan view, a 2-frame video) with images, masks, depth and GT tracks."""
    rng = np.random.default_rng(0)
    rows = []
    for i, (split, frame, view) in enumerate(SPECS):
        stem = f"{split}/f{frame}_v{view}"
        mask = np.zeros((H, W), bool)
        mask[1:5, 2:6] = True
        write_png(root / f"{stem}.png", rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
        write_png(root / f"{stem}_mask.png", mask)
        write_exr(root / f"{stem}_depth.exr", np.where(mask, 2.0, 0.0).astype(np.float32))
        rows.append(
            dict(
                split=split,
                frame=frame,
                view=view,
                image=f"{stem}.png",
                mask=f"{stem}_mask.png",
                depth=f"{stem}_depth.exr",
                width=W,
                height=H,
                fx=10.0,
                fy=10.0,
                cx=3.5,
                cy=2.5,
                w2c=look_at([2.0 * np.cos(i), 2.0 * np.sin(i), 0.5], [0, 0, 0]),
            )
        )
    tracks = {
        "track": [0, 0, 1, 1],
        "frame": [0, 1, 0, 1],
        "x": [0.0, 0.1, 0.2, 0.3],
        "y": [0.0] * 4,
        "z": [0.0] * 4,
        "visible": [True, False, True, True],
    }
    write_scene(root, name="t", fps=30.0, num_frames=2, background=[1, 1, 1], rows=rows, gt_tracks=tracks)
    return root


@pytest.fixture
def scene(tmp_path):
    return _write_valid_scene(tmp_path / "scene")


def _rows(root):
    return read_table(root / "cameras.parquet").to_pylist()


def _write_rows(root, rows, schema=CAMERA_SCHEMA):
    cols = {f.name: [r.get(f.name) for r in rows] for f in schema}
    write_table(root / "cameras.parquet", cols, schema)


def _edit_json(root, **changes):
    meta = json.loads((root / "scene.json").read_text())
    for k, v in changes.items():
        if v is _DELETE:
            del meta[k]
        else:
            meta[k] = v
    (root / "scene.json").write_text(json.dumps(meta))


_DELETE = object()


def _edit_row(root, i, **changes):
    rows = _rows(root)
    rows[i].update(changes)
    _write_rows(root, rows)


def _only(problems, *fragments):
    """Exactly one problem, containing every fragment."""
    assert len(problems) == 1, problems
    for frag in fragments:
        assert frag in problems[0], (frag, problems[0])
    return problems[0]


# ------------------------------------------------------------------------------------------------- valid scenes


def test_valid_scene_passes(scene):
    assert validate_scene(scene) == []
    assert validate_scene(scene, raise_on_error=True) == []
    loaded = load_scene(scene)
    assert len(loaded.views) == 3


def test_null_mask_and_depth_are_allowed(scene):
    _edit_row(scene, 1, mask=None, depth=None)
    assert validate_scene(scene) == []


def test_extra_scene_json_keys_are_allowed(scene):
    _edit_json(scene, generator={"seed": 3})
    assert validate_scene(scene) == []


def test_raise_on_error_lists_every_problem(scene):
    _edit_json(scene, units="feet", fps=-1)
    with pytest.raises(SceneValidationError) as exc:
        validate_scene(scene, raise_on_error=True)
    assert len(exc.value.problems) == 2
    assert "units" in str(exc.value) and "fps" in str(exc.value)


def test_load_scene_validates(scene):
    _edit_json(scene, version=2)
    with pytest.raises(SceneValidationError, match="version"):
        load_scene(scene)


def test_many_problems_reported_at_once(scene):
    _edit_json(scene, units="feet")
    _edit_row(scene, 2, fx=-1.0, frame=7)
    (scene / "prescan/f0_v0_mask.png").unlink()
    problems = validate_scene(scene)
    assert len(problems) == 4, problems


# ---------------------------------------------------------------------------------------------------- scene.json


def test_missing_folder(tmp_path):
    _only(validate_scene(tmp_path / "nope"), "scene folder does not exist")


def test_missing_scene_json(scene):
    (scene / "scene.json").unlink()
    _only(validate_scene(scene), "scene.json: missing")


def test_scene_json_not_json(scene):
    (scene / "scene.json").write_text("{not json")
    _only(validate_scene(scene), "scene.json: not valid JSON")


def test_scene_json_not_object(scene):
    (scene / "scene.json").write_text("[1, 2]")
    _only(validate_scene(scene), "scene.json: expected a JSON object")


@pytest.mark.parametrize("key", ["format", "version", "name", "fps", "units", "num_frames", "background"])
def test_scene_json_missing_key(scene, key):
    _edit_json(scene, **{key: _DELETE})
    problems = validate_scene(scene)
    assert f"scene.json: missing key '{key}'" in problems
    if key != "num_frames":  # without num_frames the frame range cannot be checked, nothing else breaks
        assert len(problems) == 1, problems


@pytest.mark.parametrize(
    "key, value, expected",
    [
        ("format", "colmap", "expected 'drops-scene'"),
        ("version", 2, "expected the integer 1"),
        ("version", "1", "expected the integer 1"),
        ("name", 5, "'name' is 5, expected a string"),
        ("units", "millimeters", "expected 'meters'"),
        ("fps", 0, "'fps' is 0, expected a finite number >= 0.001 and <= 1000"),
        ("fps", "30", "expected a finite number >= 0.001"),
        ("fps", 1e308, "expected a finite number >= 0.001 and <= 1000"),
        ("fps", float("nan"), "NaN and inf are refused"),
        ("num_frames", 0, "expected an integer in 1..100000"),
        ("num_frames", 2.0, "expected an integer in 1..100000"),
        ("num_frames", True, "expected an integer in 1..100000"),
        ("generator", "demo", "'generator' is 'demo', expected an object"),
        ("background", [1, 1], "expected null or [r, g, b]"),
        ("background", [0, 0, 255], "expected null or [r, g, b] with values in 0..1"),
        ("background", "white", "expected null or [r, g, b]"),
    ],
)
def test_scene_json_bad_value(scene, key, value, expected):
    _edit_json(scene, **{key: value})
    problems = validate_scene(scene)
    msg = next(p for p in problems if p.startswith("scene.json"))
    assert f"'{key}'" in msg and expected in msg, problems


def test_num_frames_too_small_for_rows(scene):
    _edit_json(scene, num_frames=1)
    problems = validate_scene(scene)
    assert problems == [
        "cameras.parquet row 2 (split=video, frame=1, view=0): frame 1 is outside 0..0 (scene.json num_frames)",
        "gt_tracks.parquet: 2 rows have a frame outside 0..0 (first: row 1, frame 1)",
    ]


# ---------------------------------------------------------------------------------------------- cameras.parquet


def test_missing_cameras(scene):
    (scene / "cameras.parquet").unlink()
    _only(validate_scene(scene), "cameras.parquet: missing")


def test_corrupt_cameras(scene):
    (scene / "cameras.parquet").write_bytes(b"not parquet at all")
    _only(validate_scene(scene), "cameras.parquet: cannot be read")


def test_missing_column(scene):
    schema = pa.schema([f for f in CAMERA_SCHEMA if f.name != "fx"])
    _write_rows(scene, _rows(scene), schema)
    _only(validate_scene(scene), "cameras.parquet: missing column 'fx'")


def test_wrong_column_kind(scene):
    schema = pa.schema([pa.field("frame", pa.string()) if f.name == "frame" else f for f in CAMERA_SCHEMA])
    rows = _rows(scene)
    for r in rows:
        r["frame"] = str(r["frame"])
    _write_rows(scene, rows, schema)
    _only(validate_scene(scene), "column 'frame' has type string, expected an integer")


def test_compatible_widths_accepted(scene):
    widths = {
        "frame": pa.int64(),
        "view": pa.int16(),
        "width": pa.int64(),
        "fx": pa.float32(),
        "cy": pa.int32(),
        "w2c": pa.list_(pa.float32()),
    }
    schema = pa.schema([pa.field(f.name, widths.get(f.name, f.type)) for f in CAMERA_SCHEMA])
    rows = _rows(scene)
    for r in rows:
        r["cy"] = int(r["cy"] + 0.5)
    _write_rows(scene, rows, schema)
    assert validate_scene(scene) == []


def test_mask_and_depth_columns_optional(scene):
    schema = pa.schema([f for f in CAMERA_SCHEMA if f.name not in ("mask", "depth")])
    _write_rows(scene, _rows(scene), schema)
    assert validate_scene(scene) == []


def test_empty_table(scene):
    _write_rows(scene, [])
    _only(validate_scene(scene), "cameras.parquet: has no rows")


def test_null_required_value(scene):
    _edit_row(scene, 1, image=None)
    _only(validate_scene(scene), "cameras.parquet row 1 (split=video, frame=0, view=0): 'image' is null")


def test_bad_split(scene):
    _edit_row(scene, 2, split="train")
    _only(validate_scene(scene), "row 2 (split=train, frame=1, view=0)", "split 'train' is not one of")


def test_prescan_frame_not_zero(scene):
    _edit_row(scene, 0, frame=1)
    _only(validate_scene(scene), "row 0 (split=prescan, frame=1, view=0)", "prescan rows must have frame 0")


def test_frame_out_of_range(scene):
    _edit_row(scene, 2, frame=5)
    _only(validate_scene(scene), "row 2 (split=video, frame=5, view=0)", "outside 0..1")


def test_negative_view(scene):
    _edit_row(scene, 2, view=-1)
    _only(validate_scene(scene), "row 2", "view -1 is negative")


def test_duplicate_rows(scene):
    _edit_row(scene, 2, frame=0)
    _only(validate_scene(scene), "row 2 (split=video, frame=0, view=0): duplicate of row 1")


def test_no_prescan_rows(scene):
    _edit_row(scene, 0, split="test")
    _only(validate_scene(scene), "no 'prescan' rows")


def test_no_video_rows(scene):
    rows = _rows(scene)
    for r in rows[1:]:
        r["split"] = "test"
    _write_rows(scene, rows)
    _only(validate_scene(scene), "no 'video' rows")


@pytest.mark.parametrize("col", ["fx", "fy"])
def test_nonpositive_focal(scene, col):
    _edit_row(scene, 1, **{col: 0.0})
    _only(validate_scene(scene), "row 1 (split=video, frame=0, view=0)", f"{col} is 0.0, expected > 0")


@pytest.mark.parametrize("col", ["fx", "cx", "cy"])
def test_nonfinite_intrinsics(scene, col):
    _edit_row(scene, 1, **{col: float("nan")})
    _only(validate_scene(scene), "row 1", f"{col} is nan, expected a finite number")


def test_nonpositive_size(scene):
    _edit_row(scene, 1, width=0)
    problems = validate_scene(scene)
    assert any("width 0 must be > 0" in p for p in problems), problems


def _w2c(scene, i):
    return np.asarray(_rows(scene)[i]["w2c"]).reshape(4, 4)


def test_w2c_wrong_length(scene):
    _edit_row(scene, 1, w2c=[1.0] * 12)
    _only(validate_scene(scene), "row 1", "w2c has 12 values, expected 16")


def test_w2c_nonfinite(scene):
    m = _w2c(scene, 1)
    m[0, 3] = np.inf
    _edit_row(scene, 1, w2c=m.reshape(-1).tolist())
    _only(validate_scene(scene), "row 1", "w2c contains NaN or inf")


def test_w2c_bad_last_row(scene):
    m = _w2c(scene, 1)
    m[3] = [0, 0, 1, 1]
    _edit_row(scene, 1, w2c=m.reshape(-1).tolist())
    _only(validate_scene(scene), "row 1", "last row is [0.0, 0.0, 1.0, 1.0], expected [0, 0, 0, 1]")


def test_w2c_not_orthonormal(scene):
    m = _w2c(scene, 1)
    m[:3, :3] *= 1.01
    _edit_row(scene, 1, w2c=m.reshape(-1).tolist())
    _only(validate_scene(scene), "row 1", "rotation is not orthonormal")


def test_w2c_reflection(scene):
    m = _w2c(scene, 1)
    m[0, :3] *= -1
    _edit_row(scene, 1, w2c=m.reshape(-1).tolist())
    _only(validate_scene(scene), "row 1", "determinant -1, expected +1")


def test_w2c_tiny_numerical_error_accepted(scene):
    m = _w2c(scene, 1)
    m[:3, :3] *= 1 + 1e-6
    _edit_row(scene, 1, w2c=m.reshape(-1).tolist())
    assert validate_scene(scene) == []


# ------------------------------------------------------------------------------------------------------- paths


def test_absolute_path(scene):
    _edit_row(scene, 1, image=str((scene / "video/f0_v0.png").resolve()))
    _only(validate_scene(scene), "row 1", "is an absolute path")


def test_dotdot_path(scene):
    (scene.parent / "outside.png").write_bytes((scene / "video/f0_v0.png").read_bytes())
    _edit_row(scene, 1, image="../outside.png")
    _only(validate_scene(scene), "row 1", "uses '..'")


def test_symlink_out_of_scene(scene):
    outside = scene.parent / "outside.png"
    outside.write_bytes((scene / "video/f0_v0.png").read_bytes())
    os.symlink(outside, scene / "link.png")
    _edit_row(scene, 1, image="link.png")
    _only(validate_scene(scene), "row 1", "outside the scene folder")


def test_symlink_inside_scene_accepted(scene):
    os.symlink(scene / "video/f0_v0.png", scene / "link.png")
    _edit_row(scene, 1, image="link.png")
    assert validate_scene(scene) == []


@pytest.mark.parametrize(
    "col, file", [("image", "video/f1_v0.png"), ("mask", "video/f1_v0_mask.png"), ("depth", "video/f1_v0_depth.exr")]
)
def test_missing_file(scene, col, file):
    (scene / file).unlink()
    _only(validate_scene(scene), f"cameras.parquet row 2 (split=video, frame=1, view=0): {col} '{file}' does not exist")


def test_check_files_false_skips_decoding(scene):
    (scene / "video/f1_v0.png").write_bytes(b"garbage")
    assert validate_scene(scene, check_files=False) == []
    assert validate_scene(scene) != []


# ------------------------------------------------------------------------------------------------------- files


def test_image_not_an_image(scene):
    (scene / "video/f1_v0.png").write_bytes(b"garbage")
    _only(validate_scene(scene), "row 2", "image 'video/f1_v0.png'", "cannot be decoded", "not a PNG or JPEG")


def test_image_truncated(scene):
    data = (scene / "video/f1_v0.png").read_bytes()
    (scene / "video/f1_v0.png").write_bytes(data[: len(data) // 2])
    _only(validate_scene(scene), "row 2", "truncated PNG")


def test_image_wrong_size(scene):
    write_png(scene / "video/f1_v0.png", np.zeros((H + 1, W, 3), np.uint8))
    _only(validate_scene(scene), "row 2", f"is {W}×{H + 1} pixels but the row says width={W}, height={H}")


def test_image_16_bit(scene):
    cv2.imwrite(str(scene / "video/f1_v0.png"), np.zeros((H, W, 3), np.uint16))
    _only(validate_scene(scene), "row 2", "16-bit channels")


def test_jpeg_image_accepted_and_size_checked(scene):
    cv2.imwrite(str(scene / "video/f1_v0.jpg"), np.zeros((H, W, 3), np.uint8))
    cv2.imwrite(str(scene / "video/f0_v0.jpg"), np.zeros((H, W + 2, 3), np.uint8))
    _edit_row(scene, 2, image="video/f1_v0.jpg")
    _edit_row(scene, 1, image="video/f0_v0.jpg")
    _only(validate_scene(scene), "row 1", f"is {W + 2}×{H} pixels")


def test_jpeg_truncated(scene):
    cv2.imwrite(str(scene / "video/f1_v0.jpg"), np.random.default_rng(0).integers(0, 255, (H, W, 3), np.uint8))
    data = (scene / "video/f1_v0.jpg").read_bytes()
    (scene / "video/f1_v0.jpg").write_bytes(data[:-40])  # header intact, end-of-image marker cut off
    _edit_row(scene, 2, image="video/f1_v0.jpg")
    _only(validate_scene(scene), "row 2", "truncated JPEG")


def test_image_other_format_named_png(scene):
    cv2.imwrite(str(scene / "video/f1_v0.tiff"), np.zeros((H, W, 3), np.uint8))
    (scene / "video/f1_v0.png").write_bytes((scene / "video/f1_v0.tiff").read_bytes())
    _only(validate_scene(scene), "row 2", "cannot be decoded", "not a PNG or JPEG file")


def test_png_with_a_corrupt_header(scene):
    data = bytearray((scene / "video/f1_v0.png").read_bytes())
    data[12:16] = b"XXXX"  # the IHDR chunk's type
    (scene / "video/f1_v0.png").write_bytes(bytes(data))
    problem = _only(validate_scene(scene), "row 2", "cannot be decoded", "corrupt PNG (")
    assert "\n" not in problem


def test_palette_and_grey_png_images_accepted(scene):
    from PIL import Image

    Image.fromarray(np.zeros((H, W), np.uint8)).convert("P").save(scene / "video/f1_v0.png")
    cv2.imwrite(str(scene / "video/f0_v0.png"), np.zeros((H, W), np.uint8))
    assert validate_scene(scene) == []


def test_mask_wrong_size(scene):
    write_png(scene / "video/f1_v0_mask.png", np.zeros((H, W + 1), bool))
    _only(validate_scene(scene), "row 2", "mask 'video/f1_v0_mask.png'", f"is {W + 1}×{H} pixels")


def test_mask_not_png(scene):
    (scene / "video/f1_v0_mask.png").write_text("hello")
    _only(validate_scene(scene), "row 2", "mask", "cannot be decoded as an 8-bit PNG mask")


def test_depth_wrong_size(scene):
    write_exr(scene / "video/f1_v0_depth.exr", np.ones((H, W + 3), np.float32))
    _only(validate_scene(scene), "row 2", "depth", f"is {W + 3}×{H} pixels")


def test_depth_not_exr(scene):
    (scene / "video/f1_v0_depth.exr").write_bytes(b"garbage")
    _only(validate_scene(scene), "row 2", "depth", "cannot be decoded as a float32 EXR")


def test_depth_png_instead_of_exr(scene):
    write_png(scene / "video/f1_v0_depth.exr.png", np.zeros((H, W), np.uint8))
    _edit_row(scene, 2, depth="video/f1_v0_depth.exr.png")
    problems = validate_scene(scene)
    assert problems and all("row 2" in p for p in problems), problems
    assert any("expected a float32 OpenEXR" in p or "expected float32" in p for p in problems), problems


def test_depth_nonfinite(scene):
    d = np.ones((H, W), np.float32)
    d[0, 0] = np.nan
    d[1, 1] = np.inf
    write_exr(scene / "video/f1_v0_depth.exr", d)
    _only(validate_scene(scene), "row 2", "2 non-finite values")


def test_depth_negative(scene):
    write_exr(scene / "video/f1_v0_depth.exr", -np.ones((H, W), np.float32))
    _only(validate_scene(scene), "row 2", f"{H * W} negative values")


def test_depth_multichannel(scene):
    write_exr(scene / "video/f1_v0_depth.exr", np.ones((H, W, 3), np.float32))
    _only(validate_scene(scene), "row 2", "has 3 channels, expected 1")


# ---------------------------------------------------------------------------------------------------- gt tracks


def _edit_tracks(scene, schema=None, **changes):
    tab = read_table(scene / "gt_tracks.parquet").to_pydict()
    for k, v in changes.items():
        if v is _DELETE:
            del tab[k]
        else:
            tab[k] = v
    write_table(scene / "gt_tracks.parquet", pa.table(tab, schema=schema) if schema else pa.table(tab))


def test_gt_tracks_optional(scene):
    (scene / "gt_tracks.parquet").unlink()
    assert validate_scene(scene) == []


def test_gt_tracks_without_visible(scene):
    _edit_tracks(scene, visible=_DELETE)
    assert validate_scene(scene) == []


def test_gt_tracks_corrupt(scene):
    (scene / "gt_tracks.parquet").write_bytes(b"zzz")
    _only(validate_scene(scene), "gt_tracks.parquet: cannot be read")


def test_gt_tracks_missing_column(scene):
    _edit_tracks(scene, z=_DELETE)
    _only(validate_scene(scene), "gt_tracks.parquet: missing column 'z'")


def test_gt_tracks_wrong_kind(scene):
    _edit_tracks(scene, x=["a", "b", "c", "d"])
    _only(validate_scene(scene), "gt_tracks.parquet: column 'x' has type string, expected a float")


def test_gt_tracks_visible_not_bool(scene):
    _edit_tracks(scene, visible=[1, 0, 1, 1])
    _only(validate_scene(scene), "gt_tracks.parquet: column 'visible' has type int64, expected bool")


def test_gt_tracks_nonfinite(scene):
    _edit_tracks(scene, y=[0.0, float("nan"), 0.0, 0.0])
    _only(validate_scene(scene), "gt_tracks.parquet: column 'y' has 1 non-finite values (first at row 1)")


def test_gt_tracks_frame_out_of_range(scene):
    _edit_tracks(scene, frame=[0, 1, 0, 2])
    _only(validate_scene(scene), "gt_tracks.parquet: 1 rows have a frame outside 0..1 (first: row 3, frame 2)")


def test_gt_tracks_duplicates(scene):
    _edit_tracks(scene, frame=[0, 0, 0, 1])
    _only(validate_scene(scene), "gt_tracks.parquet: 1 duplicate (track, frame) rows (first: track 0, frame 0)")


def test_gt_tracks_null_values(scene):
    _edit_tracks(scene, x=[0.0, None, 0.2, 0.3])
    _only(validate_scene(scene), "gt_tracks.parquet: column 'x' has 1 null values")

"""The built-in demo scene: valid v1, GT depth lies on the GT mesh, GT tracks are consistent, deterministic."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from drops_core.cameras import backproject_depth, project
from drops_core.errors import InputError
from drops_core.io import read_exr, read_image, read_mask, read_table
from drops_core.scene import demo as demo_module
from drops_core.scene._creature import PARTS, Motion
from drops_core.scene.demo import camera_layout, demo_part_meshes, demo_part_poses, generate_demo
from drops_core.scene.format import load_scene
from drops_core.scene.validate import validate_scene


@pytest.fixture(scope="module")
def demo128(tmp_path_factory):
    """128×128 (the default resolution), shortened to 8 frames and 16 pre-scan views to stay fast."""
    return generate_demo(
        tmp_path_factory.mktemp("demo") / "demo128", res=128, frames=8, prescan_views=16, seed=0, progress=False
    )


@pytest.fixture(scope="module")
def small_plain(tmp_path_factory):
    return generate_demo(
        tmp_path_factory.mktemp("demo") / "plain", res=64, frames=4, prescan_views=8, seed=1, progress=False
    )


@pytest.fixture(scope="module")
def small_textured(tmp_path_factory):
    return generate_demo(
        tmp_path_factory.mktemp("demo") / "textured",
        res=64,
        frames=4,
        prescan_views=8,
        seed=1,
        background="textured",
        progress=False,
    )


def closest_points_on_triangles(p, a, b, c):
    """Closest point to p on triangle (a, b, c), all [N, 3] (Ericson, Real-Time Collision Detection §5.1.5)."""
    ab, ac = b - a, c - a
    d1, d2 = np.einsum("ij,ij->i", ab, p - a), np.einsum("ij,ij->i", ac, p - a)
    d3, d4 = np.einsum("ij,ij->i", ab, p - b), np.einsum("ij,ij->i", ac, p - b)
    d5, d6 = np.einsum("ij,ij->i", ab, p - c), np.einsum("ij,ij->i", ac, p - c)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        out = a + ab * (vb / denom)[:, None] + ac * (vc / denom)[:, None]  # interior
        on_ab = a + ab * (d1 / (d1 - d3))[:, None]
        on_ac = a + ac * (d2 / (d2 - d6))[:, None]
        on_bc = b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)))[:, None]
    for cond, q in [
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), on_ab),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), on_ac),
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), on_bc),
        ((d1 <= 0) & (d2 <= 0), a),
        ((d3 >= 0) & (d4 <= d3), b),
        ((d6 >= 0) & (d5 <= d6), c),
    ]:
        out[cond] = q[cond]
    return out


def surface_distance(points, triangles, k=24, exact_above=1e-4):
    """Exact distance [N] of points [N, 3] to a triangle soup [F, 3, 3].

    Fast path: the k triangles with the nearest centroids. That can miss long thin (pole) triangles, so points
    whose fast-path distance exceeds ``exact_above`` metres are checked against every triangle."""

    def against(pts, tri_idx):  # pts [M, 3], tri_idx [M, k'] → [M]
        kk = tri_idx.shape[1]
        p = np.repeat(pts, kk, axis=0)
        t = triangles[tri_idx.reshape(-1)]
        q = closest_points_on_triangles(p, t[:, 0], t[:, 1], t[:, 2])
        return np.linalg.norm(q - p, axis=1).reshape(-1, kk).min(axis=1)

    _, idx = cKDTree(triangles.mean(axis=1)).query(points, k=k)
    dist = against(points, idx)
    every = np.arange(len(triangles))[None]
    for i in np.nonzero(dist > exact_above)[0]:
        dist[i] = against(points[i : i + 1], every)[0]
    return dist


def posed_triangles(poses_t):
    """World triangles [F, 3, 3] of every part at one frame (poses_t [P, 4, 4])."""
    return np.concatenate(
        [np.asarray(m.triangles) @ T[:3, :3].T + T[:3, 3] for m, T in zip(demo_part_meshes(), poses_t)]
    )


def test_demo_validates(demo128):
    assert validate_scene(demo128) == []
    scene = load_scene(demo128)
    assert len(scene.split("prescan")) == 16
    assert len(scene.split("video")) == 8
    assert len(scene.split("test")) == 4 * 8
    assert scene.background == (1.0, 1.0, 1.0)
    meta = json.loads((demo128 / "scene.json").read_text())
    assert {"format", "version", "name", "fps", "units", "num_frames", "background"} <= set(meta)


def test_object_stays_inside_every_image(demo128):
    for v in load_scene(demo128).views:
        mask = v.load_mask()
        assert mask.sum() > 200, (v.split, v.frame, v.view)
        assert not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any()), (
            v.split,
            v.frame,
            v.view,
        )


def test_depth_backprojects_onto_gt_surface(demo128):
    scene = load_scene(demo128)
    poses = demo_part_poses(0, scene.num_frames)
    errors = []
    for v in scene.views:
        depth, mask = v.load_depth(), v.load_mask()
        assert np.array_equal(depth > 0, mask), "depth must be > 0 exactly on the mask"
        points, _ = backproject_depth(depth, v.camera.K, v.camera.w2c, mask)
        errors.append(surface_distance(points, posed_triangles(poses[v.frame])))
    err = np.concatenate(errors)
    median, p95 = np.median(err), np.percentile(err, 95)
    print(
        f"\nback-projection error over {len(err)} pixels: median {median * 1e3:.4f} mm, "
        f"95th pct {p95 * 1e3:.4f} mm, max {err.max() * 1e3:.3f} mm"
    )
    assert median < 1e-3 and p95 < 1e-3


def test_half_pixel_principal_point_error_would_be_caught(demo128):
    """The 1 mm check discriminates: shifting cx by half a pixel breaks it."""
    scene = load_scene(demo128)
    poses = demo_part_poses(0, scene.num_frames)
    v = scene.split("video")[0]
    K = v.camera.K.copy()
    K[0, 2] += 0.5
    points, _ = backproject_depth(v.load_depth(), K, v.camera.w2c, v.load_mask())
    assert np.median(surface_distance(points, posed_triangles(poses[0]))) > 1e-3


def test_gt_tracks_on_surface_and_inside_masks_where_visible(demo128):
    scene = load_scene(demo128)
    xyz, visible, ids = scene.load_gt_tracks()  # [T, K, 3], [T, K]
    assert 300 <= len(ids) <= 1000 and not np.isnan(xyz).any()
    poses = demo_part_poses(0, scene.num_frames)
    for t in range(scene.num_frames):
        assert surface_distance(xyz[t], posed_triangles(poses[t])).max() < 1e-6
        v = scene.video_frame(t)
        mask, depth = v.load_mask(), v.load_depth()
        uv, z = project(xyz[t][visible[t]], v.camera.K, v.camera.w2c)
        col, row = np.round(uv).astype(int).T
        assert np.all((col >= 0) & (col < v.camera.width) & (row >= 0) & (row < v.camera.height))
        assert mask[row, col].all()
        assert np.all(np.abs(depth[row, col] - z) < 0.03)
        assert 0.2 < visible[t].mean() < 0.8  # roughly the camera-facing half of the surface
    moved = np.linalg.norm(xyz[-1] - xyz[0], axis=1)
    assert np.percentile(moved, 90) > 0.1, "the creature must articulate visibly over the clip"


def test_object_size_and_joint_ranges():
    poses = demo_part_poses(0, 30)
    tri = posed_triangles(poses[0]).reshape(-1, 3)
    extent = tri.max(axis=0) - tri.min(axis=0)
    assert 0.8 < extent.max() < 1.3, extent
    assert len(PARTS) >= 3
    motion = Motion.sample(np.random.default_rng(0))
    assert np.all(np.rad2deg(motion.amplitude) >= 30) and np.all(np.rad2deg(motion.amplitude) <= 60)


def test_default_camera_layout():
    layout = camera_layout(128, 30, 64, "plain")
    by_split = {s: [c for sp, _, _, c in layout if sp == s] for s in ("prescan", "video", "test")}
    assert [len(by_split[s]) for s in ("prescan", "video", "test")] == [64, 30, 120]
    centres = np.stack([c.center for c in by_split["prescan"]])
    assert centres[:, 2].min() < -2.0 and centres[:, 2].max() > 2.0  # both poles covered
    for c in by_split["prescan"] + by_split["video"]:
        assert np.allclose(c.w2c[:3, :3] @ c.w2c[:3, :3].T, np.eye(3), atol=1e-9)
        uv, z = project(np.zeros((1, 3)), c.K, c.w2c)
        assert z[0] > 0 and np.allclose(uv[0], [63.5, 63.5])  # looks at the object centre
    video = np.stack([c.center for c in by_split["video"]])
    az = np.rad2deg(np.unwrap(np.arctan2(video[:, 1], video[:, 0])))
    assert 90 <= abs(az[-1] - az[0]) <= 120
    assert np.all(np.diff(az) > 0), "the video camera moves monotonically"
    assert len({tuple(c.w2c.reshape(-1)) for c in by_split["test"]}) == 4


def _arrays(root):
    """Every decoded array of a scene, keyed by file."""
    out = {}
    for r in read_table(root / "cameras.parquet").to_pylist():
        out[r["image"]] = read_image(root / r["image"])
        out[r["mask"]] = read_mask(root / r["mask"])
        out[r["depth"]] = read_exr(root / r["depth"])
    out["cameras"] = read_table(root / "cameras.parquet").to_pydict()
    out["tracks"] = read_table(root / "gt_tracks.parquet").to_pydict()
    return out


def test_deterministic_for_a_seed(small_plain, tmp_path):
    again = generate_demo(tmp_path / "plain", res=64, frames=4, prescan_views=8, seed=1, progress=False)
    a, b = _arrays(small_plain), _arrays(again)
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], dict):
            assert a[k] == b[k], k
        else:
            assert np.array_equal(a[k], b[k]), k
    assert not np.allclose(demo_part_poses(1, 4), demo_part_poses(2, 4)), "another seed moves differently"


def test_plain_background_is_uniform(small_plain):
    """Exactly white away from the object; colour is anti-aliased, so the ring of pixels next to the silhouette
    may blend the object with the background."""
    import cv2

    scene = load_scene(small_plain)
    for v in scene.views:
        img, mask = v.load_image(), v.load_mask()
        near = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        assert np.all(img[~near] == 255)
        assert img[mask].mean() < 250  # the object itself is not washed out


def test_textured_variant_masks_cover_only_the_object(small_plain, small_textured):
    assert validate_scene(small_textured) == []
    textured, plain = load_scene(small_textured), load_scene(small_plain)
    assert textured.background is None
    # Same seed, same video/test cameras: the object's silhouette must not change with the room around it.
    for split in ("video", "test"):
        for vt, vp in zip(textured.split(split), plain.split(split)):
            assert (vt.frame, vt.view) == (vp.frame, vp.view)
            assert np.array_equal(vt.load_mask(), vp.load_mask())
            assert np.array_equal(vt.load_depth(), vp.load_depth())
            outside = vt.load_image()[~vt.load_mask()]
            assert outside.std() > 10, "the room is visible behind the object"
    # Pre-scan views stay above the floor.
    assert min(v.camera.center[2] for v in textured.split("prescan")) > demo_module.ROOM_FLOOR_Z


def test_interrupted_generation_leaves_nothing(tmp_path, monkeypatch):
    calls = []

    def failing_write_exr(*args, **kwargs):
        calls.append(1)
        if len(calls) > 3:
            raise KeyboardInterrupt
        return real_write_exr(*args, **kwargs)

    real_write_exr = demo_module.write_exr
    monkeypatch.setattr(demo_module, "write_exr", failing_write_exr)
    with pytest.raises(KeyboardInterrupt):
        generate_demo(tmp_path / "demo", res=32, frames=2, prescan_views=2, progress=False)
    assert list(tmp_path.iterdir()) == []


def test_regenerating_replaces_a_scene_but_not_other_folders(tmp_path):
    out = generate_demo(tmp_path / "demo", res=32, frames=2, prescan_views=2, progress=False)
    generate_demo(out, res=32, frames=3, prescan_views=2, progress=False)
    assert load_scene(out).num_frames == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]
    other = tmp_path / "mine"
    other.mkdir()
    (other / "precious.txt").write_text("keep")
    with pytest.raises(InputError, match="not a scene folder"):
        generate_demo(other, res=32, frames=2, prescan_views=2, progress=False)
    assert (other / "precious.txt").read_text() == "keep"

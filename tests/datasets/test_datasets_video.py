"""`drops prepare video`: a casual capture fabricated from the textured demo (96², 8 frames): its pre-scan images as
the walk-around folder, its video as a frame folder (and as a video file for the split-frame path).

COLMAP does not register these 96-pixel images reliably (too few SIFT features), so the default tests inject the
demo's GT cameras through ``camera_provider`` and check the plumbing (names, intrinsics, masks, validation); the
real-SfM round trip is ``@pytest.mark.slow``."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from drops_core.datasets.video import prepare_video, read_frames
from drops_core.errors import InputError
from drops_core.preprocess.masks import iou
from drops_core.scene import load_scene
from drops_core.scene.validate import validate_scene


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    from drops_core.scene.demo import generate_demo

    root = tmp_path_factory.mktemp("capture")
    demo = load_scene(generate_demo(root / "demo", res=96, frames=8, background="textured", progress=False))
    pre = demo.split("prescan")[::2]  # 32 walk-around views
    (root / "walk").mkdir()
    (root / "frames").mkdir()
    for i, v in enumerate(pre):
        cv2.imwrite(str(root / "walk" / f"img_{i}.png"), v.load_image()[:, :, ::-1])
    for t in range(demo.num_frames):
        cv2.imwrite(str(root / "frames" / f"{t:05d}.png"), demo.video_frame(t).load_image()[:, :, ::-1])
    m0 = demo.video_frame(0).load_mask()
    ys, xs = np.nonzero(m0)
    box = (max(0, xs.min() - 3), max(0, ys.min() - 3), min(95, xs.max() + 4), min(95, ys.max() + 4))
    gt = {f"prescan_{i:04d}": v.camera.w2c for i, v in enumerate(pre)}
    gt.update({f"video_{t:04d}": demo.video_frame(t).camera.w2c for t in range(demo.num_frames)})
    return {"root": root, "demo": demo, "pre": pre, "box": box, "gt": gt}


def test_video_plumbing_with_injected_cameras(capture, tmp_path):
    demo, gt = capture["demo"], capture["gt"]
    seen = {}

    def provider(images, intr, ignore):
        seen.update(images=sorted(images), intr=intr, ignore=ignore)
        return {k: w for k, w in gt.items() if k != "prescan_0003"}  # one walk-around image "not registered"

    f = demo.video_frame(0).camera.fx
    out = prepare_video(
        capture["root"] / "frames",
        tmp_path / "cap",
        prescan=capture["root"] / "walk",
        focal=f,
        box=capture["box"],
        fps=10,
        camera_provider=provider,
    )
    assert validate_scene(out) == []
    sc = load_scene(out)
    assert sc.num_frames == 8 and sc.fps == 10.0 and sc.background is None
    assert len(sc.split("prescan")) == 31 and len(sc.split("video")) == 8 and not sc.split("test")
    assert seen["intr"] == (f, f, 47.5, 47.5) and len(seen["images"]) == 40
    assert sorted(seen["ignore"]) == [f"video_{t:04d}" for t in range(8)]  # moving object masked out for SfM
    for t in range(8):  # cameras and images land on the right frames
        v, g = sc.video_frame(t), demo.video_frame(t)
        assert np.allclose(v.camera.w2c, g.camera.w2c) and np.array_equal(v.load_image(), g.load_image())
        assert np.array_equal(v.load_mask(), seen["ignore"][f"video_{t:04d}"])  # SfM ignored what is written
    # the first-frame box becomes a GrabCut mask; later frames are propagated by flow (their quality is the CPU
    # provider's: with 8 frames for the whole clip the motion per frame is large, so it is not asserted here)
    # (the limbed creature fills only ~1/3 of its box, so the box itself has IoU ~0.34; GrabCut must do clearly better)
    gt0 = demo.video_frame(0).load_mask()
    x0, y0, x1, y1 = capture["box"]
    box_iou = gt0.sum() / ((x1 - x0) * (y1 - y0))
    assert iou(sc.video_frame(0).load_mask(), gt0) > box_iou + 0.15
    p4 = sc.split("prescan")[3]  # walk-around image 4 (3 was dropped)
    assert np.allclose(p4.camera.w2c, capture["pre"][4].camera.w2c)
    assert np.array_equal(p4.load_image(), capture["pre"][4].load_image())
    assert sc.meta["generator"]["similarity"] == "unknown" and sc.meta["generator"]["prescan_dropped"] == 1


def test_video_file_split_frame_and_errors(capture, tmp_path):
    demo = capture["demo"]
    path = tmp_path / "cap.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (96, 96))
    frames = [v.load_image() for v in capture["pre"][:6]] + [demo.video_frame(t).load_image() for t in range(8)]
    for im in frames:
        w.write(im[:, :, ::-1])
    w.release()
    got, fps = read_frames(path)
    assert len(got) == 14 and fps == pytest.approx(15.0) and np.abs(got[7].astype(int) - frames[7]).mean() < 12
    names = {}

    def provider(images, intr, ignore):
        names.update(images)
        return {k: np.eye(4) for k in images}

    out = prepare_video(path, tmp_path / "s", split_frame=6, camera_provider=provider, scale=2.0)
    sc = load_scene(out)
    assert len(sc.split("prescan")) == 6 and sc.num_frames == 8 and sc.fps == pytest.approx(15.0)
    assert sc.video_frame(0).mask is None and sc.video_frame(0).camera.fx == pytest.approx(1.2 * 96)
    with pytest.raises(InputError, match="did not register video frame"):
        prepare_video(
            path,
            tmp_path / "x",
            split_frame=6,
            camera_provider=lambda im, k, ig: {n: np.eye(4) for n in im if n != "video_0005"},
        )
    with pytest.raises(InputError, match="--prescan DIR .* or --split-frame"):
        prepare_video(path, tmp_path / "x")
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_video_with_colmap(capture, tmp_path):
    """Real SfM on the fabricated capture (slow; 96-px images are at the edge of what SIFT can register — with the
    incremental mapper only video frames 0-4 of 8 registered; the global mapper with fixed intrinsics gets all)."""
    from drops_core.preprocess.metrics import camera_metrics

    demo = capture["demo"]
    out = prepare_video(
        capture["root"] / "frames",
        tmp_path / "cap",
        prescan=capture["root"] / "walk",
        focal=demo.video_frame(0).camera.fx,
        box=capture["box"],
        upsample=2,
    )
    assert validate_scene(out) == []
    sc = load_scene(out)
    est = {f"video_{v.frame:04d}": v.camera.w2c for v in sc.split("video")}
    m = camera_metrics(est, {k: w for k, w in capture["gt"].items() if k.startswith("video")})
    assert m["rot_err_median_deg"] < 2.0

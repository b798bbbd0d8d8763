"""Round trip of a scene's pre-scan through the "your own capture" adapters (issue 17).

The pre-scan of SCENE (default: the textured demo, whose video sees a static room to register against) is written
out as a COLMAP sparse model (pycolmap, binary) and as a nerfstudio transforms.json, its video as a folder of
frames, its GT masks as a masks folder; then `drops prepare colmap` and `drops prepare nerfstudio` bring each back
as a new scene. The video cameras they register are compared with the scene's own (centre error, rotation error).

With ``--graft`` the new scenes also get what a user capture does not have and the evaluation needs: the source's
test views, GT tracks and video depth (the adapters keep the model's world, which here is the source's world, so
these stay valid); ``--prescan-depth colmap nerfstudio`` also copies the source's pre-scan depth, which
prescan_3dgs initialises from (a reconstruction brings none back). Then `drops run` on each scene gives test PSNR
comparable with `drops run SCENE`; ``--compare`` prints the three metrics.json side by side.

    python bench/byo_roundtrip.py scenes/demo_textured --graft   # -> scenes/demo_textured_{colmap,nerfstudio}
    drops run demo_textured_colmap          # (and _nerfstudio, and demo_textured; one at a time)
    python bench/byo_roundtrip.py scenes/demo_textured --compare
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from drops_core.datasets.colmap import write_colmap_model
from drops_core.datasets.common import link_or_copy
from drops_core.datasets.nerfstudio import write_transforms
from drops_core.io import read_table
from drops_core.scene.format import load_scene, write_scene
from drops_core.scene.validate import validate_scene


def export_capture(scene, root: Path) -> dict:
    """The scene's pre-scan as COLMAP model + transforms.json, video frames and masks → paths."""
    pre = scene.split("prescan")
    names = [f"prescan_{i:03d}.png" for i in range(len(pre))]
    for sub in ("images", "video", "masks"):
        (root / sub).mkdir(parents=True)
    for n, v in zip(names, pre):
        link_or_copy(v.image, root / "images" / n)
        link_or_copy(v.mask, root / "masks" / n)
    for t in range(scene.num_frames):
        v = scene.video_frame(t)
        link_or_copy(v.image, root / "video" / f"{t:05d}.png")
        link_or_copy(v.mask, root / "masks" / f"{t:05d}.png")
    write_colmap_model(list(zip(names, [v.camera for v in pre])), root / "sparse" / "0")
    write_transforms(root / "transforms.json", [(f"images/{n}", v.camera) for n, v in zip(names, pre)])
    return {
        "sparse": root / "sparse" / "0",
        "images": root / "images",
        "video": root / "video",
        "masks": root / "masks",
        "transforms": root / "transforms.json",
    }


def camera_errors(src, new) -> dict:
    """Registered video cameras of ``new`` against ``src``'s: centre error (m) and rotation error (deg)."""
    dc, dr = [], []
    for t in range(src.num_frames):
        a, b = src.video_frame(t).camera, new.video_frame(t).camera
        dc.append(float(np.linalg.norm(a.center - b.center)))
        R = a.w2c[:3, :3] @ b.w2c[:3, :3].T
        dr.append(float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))))
    pre = max(
        float(np.abs(a.camera.w2c - b.camera.w2c).max()) for a, b in zip(src.split("prescan"), new.split("prescan"))
    )
    return {
        "centre_err_m_mean": float(np.mean(dc)),
        "centre_err_m_max": float(np.max(dc)),
        "rot_err_deg_mean": float(np.mean(dr)),
        "rot_err_deg_max": float(np.max(dr)),
        "prescan_w2c_max_abs_diff": pre,
    }


def graft(src, dst: Path) -> None:
    """Add ``src``'s test views, GT tracks and video depth to the scene at ``dst`` (same world)."""
    rows = read_table(dst / "cameras.parquet").to_pylist()
    for r in rows:
        if r["split"] == "video":
            v = src.video_frame(r["frame"])
            if v.depth is not None:
                r["depth"] = f"video/depth/f{r['frame']:04d}_v000.exr"
                link_or_copy(v.depth, dst / r["depth"])
    for v in src.split("test"):
        rel = {
            k: f"test/{k}/f{v.frame:04d}_v{v.view:03d}{p.suffix}"
            for k, p in (("rgb", v.image), ("mask", v.mask), ("depth", v.depth))
            if p is not None
        }
        for k, p in (("rgb", v.image), ("mask", v.mask), ("depth", v.depth)):
            if p is not None:
                link_or_copy(p, dst / rel[k])
        c = v.camera
        rows.append(
            dict(
                split="test",
                frame=v.frame,
                view=v.view,
                image=rel["rgb"],
                mask=rel.get("mask"),
                depth=rel.get("depth"),
                width=c.width,
                height=c.height,
                fx=c.fx,
                fy=c.fy,
                cx=c.cx,
                cy=c.cy,
                w2c=c.w2c,
            )
        )
    meta = json.loads((dst / "scene.json").read_text())
    meta["generator"]["grafted_from"] = str(src.root)
    gt = read_table(src.gt_tracks_path).to_pydict() if src.gt_tracks_path else None
    write_scene(
        dst,
        meta["name"],
        meta["fps"],
        meta["num_frames"],
        src.background,
        rows,
        gt_tracks=gt,
        extra_meta={"generator": meta["generator"]},
    )
    problems = validate_scene(dst)
    if problems:
        raise SystemExit(f"grafted scene {dst} is invalid: {problems}")


def add_prescan_depth(src, dst: Path) -> None:
    """Give the pre-scan rows of the scene at ``dst`` the depth maps of ``src``'s (same order, same cameras): a
    COLMAP model or transforms.json carries no depth, and prescan_3dgs initialises from depth when there is some."""
    rows = read_table(dst / "cameras.parquet").to_pylist()
    pre = iter(src.split("prescan"))
    for r in rows:
        if r["split"] == "prescan":
            v = next(pre)
            if v.depth is not None:
                r["depth"] = f"prescan/depth/f0000_v{r['view']:03d}.exr"
                link_or_copy(v.depth, dst / r["depth"])
    meta = json.loads((dst / "scene.json").read_text())
    meta["generator"]["prescan_depth_from"] = str(src.root)
    gt = read_table(dst / "gt_tracks.parquet").to_pydict() if (dst / "gt_tracks.parquet").is_file() else None
    write_scene(
        dst,
        meta["name"],
        meta["fps"],
        meta["num_frames"],
        meta["background"],
        rows,
        gt_tracks=gt,
        extra_meta={"generator": meta["generator"]},
    )
    problems = validate_scene(dst)
    if problems:
        raise SystemExit(f"scene {dst} is invalid after adding pre-scan depth: {problems}")


def prepare(kind: str, cap: dict, out: Path) -> None:
    drops = [sys.executable, "-m", "drops_core.cli", "prepare", kind]
    args = [str(cap["sparse"]), str(cap["images"])] if kind == "colmap" else [str(cap["transforms"])]
    subprocess.run(
        drops + args + ["--video", str(cap["video"]), "--masks", str(cap["masks"]), "--out", str(out)], check=True
    )


def compare(scene: Path, outputs: Path) -> None:
    keys = ("psnr", "psnr_full", "ssim", "epe")
    print(f"| scene | {' | '.join(keys)} |\n|---|{'---|' * len(keys)}")
    for name in (scene.name, f"{scene.name}_colmap", f"{scene.name}_nerfstudio"):
        p = outputs / name / "metrics.json"
        if p.is_file():
            m = json.loads(p.read_text())
            print(f"| {name} | {' | '.join(f'{m[k]:.4f}' for k in keys)} |")
        else:
            print(f"| {name} | (no {p}) |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", type=Path)
    ap.add_argument("--graft", action="store_true", help="add the source's test views, GT tracks, video depth")
    ap.add_argument(
        "--prescan-depth",
        nargs="*",
        default=[],
        choices=["colmap", "nerfstudio"],
        help="also give these scenes the source's pre-scan depth (with --graft)",
    )
    ap.add_argument("--compare", action="store_true", help="only print the three scenes' metrics")
    ap.add_argument("--outputs", type=Path, default=Path("outputs"))
    a = ap.parse_args(argv)
    if a.compare:
        return compare(a.scene, a.outputs)
    src = load_scene(a.scene)
    with tempfile.TemporaryDirectory() as tmp:
        cap = export_capture(src, Path(tmp))
        for kind in ("colmap", "nerfstudio"):
            out = a.scene.parent / f"{a.scene.name}_{kind}"
            if out.exists():
                shutil.rmtree(out)
            prepare(kind, cap, out)
            errs = camera_errors(src, load_scene(out))
            if a.graft:
                graft(src, out)
                if kind in a.prescan_depth:
                    add_prescan_depth(src, out)
            print(json.dumps({"scene": str(out), **errs}))


if __name__ == "__main__":
    main()

"""``drops prepare``: scene-format v1 scenes written from the built-in demo, the dataset adapters (Panoptic, mesh
sequences, URDF) and captures of your own (a casual video, a COLMAP or nerfstudio reconstruction of the walk-around
with their shared posed options, a mesh instead of a pre-scan)."""

from __future__ import annotations

from pathlib import Path

import click

from drops_core.cli.common import out_or_default


@click.group()
def prepare():
    """Write scene-format v1 scenes (the built-in demo, dataset adapters)."""


@prepare.command("demo")
@click.option("--out", type=click.Path(file_okay=False), default=None, help="Scene folder (default scenes/demo).")
@click.option("--res", default=128, show_default=True, help="Image width = height in pixels.")
@click.option("--frames", default=30, show_default=True, help="Video frames.")
@click.option("--background", type=click.Choice(["plain", "textured"]), default="plain", show_default=True)
@click.option("--seed", default=0, show_default=True)
def prepare_demo(out, res, frames, background, seed):
    """Generate the built-in articulated demo scene (pybullet TinyRenderer, CPU)."""
    from drops_core.scene.demo import generate_demo
    from drops_core.scene.format import scenes_root

    name = "demo" if background == "plain" else "demo_textured"
    out = Path(out) if out else scenes_root() / name
    path = generate_demo(out, res=res, frames=frames, seed=seed, background=background)
    click.echo(f"wrote {path}")


@prepare.command("panoptic")
@click.argument("src", type=click.Path(exists=True, file_okay=False))
@click.option(
    "--video-cam", required=True, help="Camera id of the monocular video (e.g. 0); the others are test views."
)
@click.option("--frames", default=None, metavar="A:B", help="Frame range (B exclusive; default all).")
@click.option(
    "--tapvid3d",
    type=click.Path(exists=True, dir_okay=False),
    default=None,
    help="TAP-Vid-3D .npz of the video camera → gt_tracks.parquet (world coordinates).",
)
@click.option("--fps", default=30.0, show_default=True)
@click.option("--out", type=click.Path(file_okay=False), default=None, help="Scene folder (default scenes/<SRC name>).")
def prepare_panoptic_cmd(src, video_cam, frames, tapvid3d, fps, out):
    """Panoptic Studio sequence SRC in the Dynamic3DGaussians layout (train_meta.json, ims/, seg/)."""
    from drops_core.datasets.panoptic import prepare_panoptic

    path = prepare_panoptic(src, out_or_default(out, src), video_cam, frames=frames, tapvid3d=tapvid3d, fps=fps)
    click.echo(f"wrote {path}")


@prepare.command("meshseq")
@click.argument("src", type=click.Path(exists=True, file_okay=False))
@click.option("--res", default=256, show_default=True, help="Image width = height in pixels.")
@click.option("--prescan-views", default=150, show_default=True, help="Fibonacci-sphere pre-scan cameras.")
@click.option("--frames", default=None, metavar="A:B", help="Mesh range (B exclusive; default all).")
@click.option("--fps", default=30.0, show_default=True)
@click.option(
    "--up",
    type=click.Choice(["x", "y", "z"]),
    default="z",
    show_default=True,
    help="Up axis of the meshes (Truebones/GLB exports are usually y).",
)
@click.option("--fov", "fov_deg", default=40.0, show_default=True, help="Field of view in degrees.")
@click.option("--max-tracks", default=10000, show_default=True, help="GT tracks: at most this many vertices.")
@click.option("--seed", default=0, show_default=True)
@click.option("--out", type=click.Path(file_okay=False), default=None, help="Scene folder (default scenes/<SRC name>).")
def prepare_meshseq_cmd(src, res, prescan_views, frames, fps, up, fov_deg, max_tracks, seed, out):
    """Per-frame meshes in SRC (OBJ/PLY/GLB, constant topology) rendered with the paper's camera protocol."""
    from drops_core.datasets.meshseq import prepare_meshseq

    path = prepare_meshseq(
        src,
        out_or_default(out, src),
        res=res,
        prescan_views=prescan_views,
        frames=frames,
        fps=fps,
        up=up,
        fov_deg=fov_deg,
        max_tracks=max_tracks,
        seed=seed,
        progress=True,
    )
    click.echo(f"wrote {path}")


@prepare.command("urdf")
@click.argument("urdf", type=click.Path(exists=True, dir_okay=False))
@click.option(
    "--motion",
    required=True,
    type=click.Path(exists=True, dir_okay=False),
    help="YAML/JSON motion spec: joints: {name: {amplitude, period, phase} | {keyframes: [[t, v], ...]}}.",
)
@click.option("--res", default=256, show_default=True)
@click.option("--prescan-views", default=150, show_default=True)
@click.option("--frames", type=int, default=None, help="Frames (default: the motion spec's, else 60).")
@click.option("--fps", type=float, default=None, help="Frame rate (default: the motion spec's, else 30).")
@click.option("--num-tracks", default=2000, show_default=True, help="GT tracks: link surface samples.")
@click.option("--fov", "fov_deg", default=40.0, show_default=True)
@click.option("--seed", default=0, show_default=True)
@click.option(
    "--out", type=click.Path(file_okay=False), default=None, help="Scene folder (default scenes/<URDF stem>)."
)
def prepare_urdf_cmd(urdf, motion, res, prescan_views, frames, fps, num_tracks, fov_deg, seed, out):
    """Articulated URDF posed over time by a motion spec, rendered with the paper's camera protocol."""
    from drops_core.datasets.urdf import prepare_urdf

    path = prepare_urdf(
        urdf,
        motion,
        out_or_default(out, urdf),
        res=res,
        prescan_views=prescan_views,
        frames=frames,
        fps=fps,
        num_tracks=num_tracks,
        fov_deg=fov_deg,
        seed=seed,
        progress=True,
    )
    click.echo(f"wrote {path}")


# -- captures of your own ---------------------------------------------------------------------------------------------
def _box(value):
    if value is None:
        return None
    try:
        box = tuple(float(v) for v in value.split(","))
    except ValueError:
        box = ()
    if len(box) != 4:
        raise click.BadParameter(f"expected x0,y0,x1,y1 pixels, got {value!r}")
    return box


@prepare.command("video")
@click.argument("video", type=click.Path(exists=True))
@click.option(
    "--prescan",
    type=click.Path(exists=True, file_okay=False),
    default=None,
    help="Folder of walk-around images of the static object.",
)
@click.option("--split-frame", type=int, default=None, help="Or: the first N frames of VIDEO are the walk-around.")
@click.option("--focal", type=float, default=None, help="Focal length in pixels (default: a guess, 1.2·max(W, H)).")
@click.option(
    "--mask",
    type=click.Path(exists=True, dir_okay=False),
    default=None,
    help="Object mask of the first video frame (PNG, >127 = object).",
)
@click.option("--box", default=None, metavar="X0,Y0,X1,Y1", help="Or: object box in the first video frame.")
@click.option("--every", default=1, show_default=True, help="Keep every N-th video frame.")
@click.option("--fps", type=float, default=None, help="Frame rate (default: the video's, else 30).")
@click.option("--scale", type=float, default=None, help="Metres per SfM unit (default: unknown similarity).")
@click.option("--upsample", default=1, show_default=True, help="SfM image upsampling (helps small images).")
@click.option("--threads", default=2, show_default=True)
@click.option(
    "--out", type=click.Path(file_okay=False), default=None, help="Scene folder (default scenes/<VIDEO stem>)."
)
def prepare_video_cmd(video, prescan, split_frame, focal, mask, box, every, fps, scale, upsample, threads, out):
    """A casual capture: walk around the static object, then film it moving (COLMAP cameras, CPU masks)."""
    from drops_core.datasets.video import prepare_video

    path = prepare_video(
        video,
        out_or_default(out, video),
        prescan=prescan,
        split_frame=split_frame,
        focal=focal,
        mask=mask,
        box=_box(box),
        every=every,
        fps=fps,
        scale=scale,
        threads=threads,
        upsample=upsample,
    )
    click.echo(f"wrote {path}")


@prepare.command("mesh-prescan")
@click.argument("mesh", type=click.Path(exists=True, dir_okay=False))
@click.argument("video_scene")
@click.option(
    "--out",
    type=click.Path(file_okay=False),
    default=None,
    help="New scene folder (default <VIDEO_SCENE>_meshprescan beside it; the input is never modified).",
)
@click.option("--views", default=64, show_default=True, help="Pre-scan views of the aligned mesh (>= 60).")
@click.option("--candidates", default=96, show_default=True, help="Candidate renders for view selection.")
@click.option("--hemisphere", is_flag=True, help="Candidates only above the mesh's --mesh-up axis.")
@click.option(
    "--mesh-up",
    type=click.Choice(["x", "y", "z"]),
    default="z",
    show_default=True,
    help="The mesh's up axis (used with --hemisphere).",
)
@click.option(
    "--score",
    "score_by",
    type=click.Choice(["pnp", "fundamental"]),
    default="pnp",
    show_default=True,
    help="Candidate score: PnP-RANSAC or fundamental-matrix RANSAC inliers of the SIFT matches.",
)
@click.option("--matcher", type=click.Choice(["sift", "mast3r"]), default="sift", show_default=True)
@click.option(
    "--mast3r-checkpoint",
    type=click.Path(dir_okay=False),
    default=None,
    help="Local MASt3R checkpoint (with --matcher mast3r).",
)
@click.option("--rounds", default=5, show_default=True, help="Max re-render-and-rematch refinement rounds.")
@click.option(
    "--scale",
    type=float,
    default=None,
    help="Mesh units -> metres; required when the video has no depth (else measured from depth).",
)
@click.option("--min-inliers", default=30, show_default=True, help="Fail below this many PnP inliers.")
@click.option("--max-reproj-px", default=1.5, show_default=True, help="Fail above this RMS reprojection error.")
@click.option(
    "--up",
    type=click.Choice(["camera", "x", "y", "z"]),
    default="camera",
    show_default=True,
    help="Up axis of the pre-scan sphere: frame 0's image-up, or a world axis.",
)
def prepare_mesh_prescan_cmd(
    mesh,
    video_scene,
    out,
    views,
    candidates,
    hemisphere,
    mesh_up,
    score_by,
    matcher,
    mast3r_checkpoint,
    rounds,
    scale,
    min_inliers,
    max_reproj_px,
    up,
):
    """Align MESH (no pre-scan captured: a generated / scanned / CAD mesh) to frame 0 of VIDEO_SCENE and write a
    new scene whose pre-scan is rendered from the aligned mesh, with alignment_report.json."""
    from drops_core.inthewild.align import AlignConfig
    from drops_core.inthewild.prescan import prepare_mesh_prescan

    cfg = AlignConfig(
        candidates=candidates,
        hemisphere=hemisphere,
        up=tuple(float(a == mesh_up) for a in "xyz"),
        score_by=score_by,
        rounds=rounds,
        min_inliers=min_inliers,
        max_reproj_px=max_reproj_px,
        scale=scale,
    )
    path, al = prepare_mesh_prescan(
        mesh,
        video_scene,
        out,
        views=views,
        matcher=matcher,
        checkpoint=mast3r_checkpoint,
        cfg=cfg,
        up=up,
        log=click.echo,
    )
    r = al.report
    click.echo(
        f"wrote {path}: {r['inliers']} inliers, {r['reprojection_rms_px']:.3f} px RMS, scale {al.s:.4f}, "
        f"mask IoU {r['mask_iou']}; report {path / 'alignment_report.json'}"
    )


def _posed_options(f):
    """Options shared by `prepare colmap` and `prepare nerfstudio`."""
    opts = [
        click.option(
            "--video",
            required=True,
            type=click.Path(exists=True),
            help="Video file or folder of frames of the object moving.",
        ),
        click.option(
            "--masks",
            "masks_dir",
            type=click.Path(exists=True, file_okay=False),
            default=None,
            help="Folder of object masks, <image name>.png for every pre-scan image and video frame "
            "(a video file's frames are 00000, 00001, ...).",
        ),
        click.option(
            "--mask",
            type=click.Path(exists=True, dir_okay=False),
            default=None,
            help="Or: object mask of the first video frame (propagated through the video).",
        ),
        click.option("--box", default=None, metavar="X0,Y0,X1,Y1", help="Or: object box in the first video frame."),
        click.option(
            "--focal",
            type=float,
            default=None,
            help="Video focal length in pixels (default: the model's camera of the video's size).",
        ),
        click.option("--scale", type=float, default=None, help="Metres per model unit (default: unknown)."),
        click.option("--fps", type=float, default=None, help="Frame rate (default: the video's, else 30)."),
        click.option(
            "--min-inliers", default=15, show_default=True, help="2D-3D inliers a video frame needs to register."
        ),
        click.option("--upsample", default=1, show_default=True, help="Feature upsampling (helps small images)."),
        click.option("--threads", default=2, show_default=True),
        click.option(
            "--out", type=click.Path(file_okay=False), default=None, help="Scene folder (default scenes/<video name>)."
        ),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def _posed_kwargs(masks_dir, mask, box, focal, scale, fps, min_inliers, upsample, threads) -> dict:
    return dict(
        masks_dir=masks_dir,
        mask=mask,
        box=_box(box),
        focal=focal,
        scale=scale,
        fps=fps,
        min_inliers=min_inliers,
        upsample=upsample,
        threads=threads,
    )


@prepare.command("colmap")
@click.argument("sparse_dir", type=click.Path(exists=True, file_okay=False))
@click.argument("images_dir", type=click.Path(exists=True, file_okay=False))
@_posed_options
def prepare_colmap_cmd(sparse_dir, images_dir, video, out, **kw):
    """A COLMAP model of the walk-around (SPARSE_DIR: cameras/images/points3D .bin or .txt; IMAGES_DIR: its
    images) as the pre-scan, the video registered into it (pycolmap, intrinsics fixed)."""
    from drops_core.datasets.colmap import prepare_colmap

    path = prepare_colmap(sparse_dir, images_dir, video, out_or_default(out, video), **_posed_kwargs(**kw))
    click.echo(f"wrote {path}")


@prepare.command("nerfstudio")
@click.argument("transforms", type=click.Path(exists=True, dir_okay=False))
@_posed_options
def prepare_nerfstudio_cmd(transforms, video, out, **kw):
    """A nerfstudio / instant-ngp TRANSFORMS.json of the walk-around as the pre-scan, the video registered into it
    (pycolmap, intrinsics fixed)."""
    from drops_core.datasets.nerfstudio import prepare_nerfstudio

    path = prepare_nerfstudio(transforms, video, out_or_default(out, video), **_posed_kwargs(**kw))
    click.echo(f"wrote {path}")


COMMANDS = (prepare,)

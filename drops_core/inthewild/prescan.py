"""``drops prepare mesh-prescan``: align a mesh to video frame 0 and write a new scene whose pre-scan split is
rendered from the aligned mesh.

The new scene keeps the input's video and test rows (files hard-linked or copied, same relative paths) and its GT
tracks, replaces every pre-scan row by ``views`` renders of the aligned mesh at frame 0 (Fibonacci sphere around
its bounding-box centre, the video's intrinsics and image size, masks and metric depth), and holds
``alignment_report.json`` (inliers per round, reprojection error in pixels, the chosen view, the similarity
mesh → world (R, t, s)). The input scene is never modified. A failed alignment writes no scene, only
``<out>.failed_alignment_report.json`` beside where the scene would have gone.

Conventions: OpenCV cameras, w2c 4×4, metres.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from drops_core.cameras import Camera, look_at
from drops_core.errors import InputError
from drops_core.inthewild.align import AlignConfig, Alignment, AlignmentError, align_mesh
from drops_core.inthewild.matching import make_matcher
from drops_core.inthewild.render_mesh import MeshRenderer, load_mesh_parts
from drops_core.inthewild.select_view import fibonacci_sphere
from drops_core.scene.format import load_scene, resolve_scene

REPORT_NAME = "alignment_report.json"
MIN_VIEWS = 60


def prescan_cameras(
    like: Camera,
    centre: np.ndarray,
    radius: float,
    n: int,
    up: np.ndarray,
    distance: float | None = None,
    margin: float = 1.15,
) -> list[Camera]:
    """``n`` cameras with ``like``'s intrinsics / size on a Fibonacci sphere around ``centre`` [3] (world), looking
    at it, image-up ≈ ``up``. Distance: ``distance`` but at least where the bounding sphere (``radius``) fits the
    narrower field of view with ``margin``."""
    half = min(np.arctan2(like.width / 2.0, like.fx), np.arctan2(like.height / 2.0, like.fy))
    fit = margin * radius / np.sin(half)
    d = max(fit, distance or 0.0)
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    return [
        Camera(like.fx, like.fy, like.cx, like.cy, look_at(centre + d * u, centre, up), like.width, like.height)
        for u in fibonacci_sphere(n, up=up)
    ]


def default_out(scene_root: Path) -> Path:
    """``<scene>_meshprescan`` next to the input scene."""
    return scene_root.parent / f"{scene_root.name}_meshprescan"


def _json(obj):
    """``obj`` with numpy arrays and scalars turned into lists and Python numbers (for json.dumps)."""
    if isinstance(obj, dict):
        return {k: _json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    return obj


def prepare_mesh_prescan(
    mesh,
    scene,
    out=None,
    views: int = 64,
    matcher: str = "sift",
    checkpoint=None,
    cfg: AlignConfig | None = None,
    up: str = "camera",
    log=None,
) -> tuple[Path, Alignment]:
    """Align ``mesh`` (a mesh file) to frame 0 of ``scene`` (name or folder) and write the new scene to ``out``
    (default ``<scene>_meshprescan`` beside it). ``up``: the pre-scan sphere's up axis — ``camera`` (frame 0's
    image-up) or a world axis ``x | y | z``. Returns (scene folder, alignment)."""
    from drops_core.datasets.common import SceneBuilder

    log = log or (lambda msg: None)
    cfg = cfg or AlignConfig()
    root, sc, out = _input_and_out(scene, out, views)
    parts = load_mesh_parts(mesh)
    v0 = sc.video_frame(0)
    frame0 = (v0.load_image(), v0.load_mask(), v0.load_depth())
    m = make_matcher(matcher, checkpoint)

    with MeshRenderer(parts) as renderer:
        al = _align_or_write_failure(renderer, frame0, v0.camera, m, cfg, mesh, root, out, log)
        centre, cams = _aligned_prescan_cameras(renderer, al, v0.camera, views, up)
        with SceneBuilder(out) as b:
            _add_prescan_renders(b, renderer, cams, al, sc.background)
            _link_other_rows(b, sc, root)
            report = dict(
                al.report,
                mesh=str(mesh),
                scene=str(root),
                prescan_views=views,
                prescan_distance=float(np.linalg.norm(cams[0].center - centre)),
            )
            (b.tmp / REPORT_NAME).write_text(json.dumps(_json(report), indent=2) + "\n")
            extra = _mesh_prescan_meta(sc, mesh, root, m, al)
            path = b.finish(out.name, sc.fps, sc.num_frames, sc.background, extra_meta=extra)
    log(
        f"wrote {path} ({views} pre-scan views; {al.report['inliers']} inliers, "
        f"{al.report['reprojection_rms_px']:.2f} px RMS, scale {al.s:.4f})"
    )
    return path, al


def _input_and_out(scene, out, views: int):
    """(input scene folder, its loaded scene, output folder): ``views`` must be at least MIN_VIEWS and ``out``
    (default ``<scene>_meshprescan``) must not be the input, else InputError."""
    if views < MIN_VIEWS:
        raise InputError(f"--views {views}: a pre-scan needs at least {MIN_VIEWS} views")
    root = resolve_scene(scene)
    sc = load_scene(root)
    out = Path(out) if out is not None else default_out(root)
    if out.resolve() == root.resolve():
        raise InputError(f"--out {out} is the input scene; mesh-prescan never modifies its input, choose another")
    return root, sc, out


def _aligned_prescan_cameras(renderer, al: Alignment, camera: Camera, views: int, up: str):
    """(the aligned mesh's bounding-sphere centre [3] in the world, ``views`` pre-scan cameras around it at least
    as far as video frame 0's ``camera``)."""
    centre = al.mesh_to_world[:3, :3] @ renderer.centre + al.mesh_to_world[:3, 3]  # [3] world
    radius = al.s * renderer.radius
    cams = prescan_cameras(
        camera,
        centre,
        radius,
        views,
        _sphere_up(up, camera),
        distance=float(np.linalg.norm(camera.center - centre)),
    )
    return centre, cams


def _mesh_prescan_meta(sc, mesh, root: Path, matcher, al: Alignment) -> dict:
    """scene.json extras of the new scene: the input's own extras plus a ``mesh_prescan`` entry (tool, mesh,
    source scene, matcher, similarity mesh → world, inliers, report file)."""
    fixed = {"format", "version", "name", "fps", "units", "num_frames", "background"}
    extra = {k: v for k, v in sc.meta.items() if k not in fixed}
    extra["mesh_prescan"] = {
        "tool": "drops prepare mesh-prescan",
        "mesh": str(mesh),
        "source_scene": str(root),
        "matcher": matcher.name,
        "mesh_to_world": al.mesh_to_world.tolist(),
        "inliers": al.report["inliers"],
        "report": REPORT_NAME,
    }
    return extra


def _align_or_write_failure(
    renderer, frame0, camera: Camera, matcher, cfg: AlignConfig, mesh, root: Path, out: Path, log
) -> Alignment:
    """:func:`align_mesh` on video frame 0 (``frame0`` = image, mask, depth); on failure write
    ``<out>.failed_alignment_report.json`` and re-raise the AlignmentError naming it."""
    img, vmask, vdepth = frame0
    try:
        return align_mesh(renderer, img, vmask, vdepth, camera, matcher, cfg, log=log)
    except AlignmentError as e:
        e.report.update(mesh=str(mesh), scene=str(root))
        fail = out.parent / f"{out.name}.failed_alignment_report.json"
        fail.parent.mkdir(parents=True, exist_ok=True)
        fail.write_text(json.dumps(_json(e.report), indent=2) + "\n")
        raise AlignmentError(f"{e} (report: {fail})", e.report) from None


def _sphere_up(up: str, camera: Camera) -> np.ndarray:
    """The pre-scan sphere's up axis [3] (world): frame 0's image-up for ``camera``, else the named world axis."""
    if up == "camera":
        return -camera.c2w[:3, 1]  # frame 0's image-up in the world
    if up in ("x", "y", "z"):
        return np.eye(3)["xyz".index(up)]
    raise InputError(f"up must be 'camera', 'x', 'y' or 'z', got {up!r}")


def _add_prescan_renders(builder, renderer, cams: list[Camera], al: Alignment, background) -> None:
    """One pre-scan row per camera: the aligned mesh's render on the scene background, its mask and depth."""
    bg = np.asarray(background if background is not None else (1.0, 1.0, 1.0))
    bg8 = np.round(bg * 255).astype(np.uint8)
    for i, cam in enumerate(cams):
        rgb, depth, mask = renderer.render(cam, al.mesh_to_world)
        rgb[~mask] = bg8
        builder.add("prescan", 0, i, cam, rgb=rgb, mask=mask, depth=depth)


def _link_other_rows(builder, sc, root: Path) -> None:
    """The input's video and test rows with their files hard-linked or copied at the same relative paths (a path
    that collides with a generated pre-scan file is an error), and its GT tracks."""
    from drops_core.datasets.common import link_or_copy

    taken = {r["image"] for r in builder.rows} | {r["mask"] for r in builder.rows} | {r["depth"] for r in builder.rows}
    for v in sc.views:
        if v.split == "prescan":
            continue
        row = dict(
            split=v.split,
            frame=v.frame,
            view=v.view,
            image=None,
            mask=None,
            depth=None,
            width=v.camera.width,
            height=v.camera.height,
            fx=v.camera.fx,
            fy=v.camera.fy,
            cx=v.camera.cx,
            cy=v.camera.cy,
            w2c=v.camera.w2c,
        )
        for col in ("image", "mask", "depth"):
            src = getattr(v, col)
            if src is None:
                continue
            rel = src.relative_to(root).as_posix()
            if rel in taken:
                raise InputError(
                    f"{root}: {v.split} row (frame {v.frame}, view {v.view}) uses {rel}, "
                    f"which collides with a generated pre-scan file"
                )
            link_or_copy(src, builder.tmp / rel)
            row[col] = rel
        builder.rows.append(row)
    if sc.gt_tracks_path is not None:
        link_or_copy(sc.gt_tracks_path, builder.tmp / "gt_tracks.parquet")

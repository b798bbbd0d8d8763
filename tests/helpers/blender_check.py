"""Run inside Blender's Python (the ``bpy`` module, ``make test-blender``'s own environment), never by pytest:

    python tests/helpers/blender_check.py REF.npz OUT.png

``REF.npz`` (written by tests/mesh/test_blender.py): ``glb`` and ``usd`` (file paths), ``frames`` [T, V, 3] (the
exported motion, in the files' +Y-up axes), ``points`` [T, N, 3] (the Gaussians, same axes), ``fps``, ``check``
(the frames to evaluate). Imports both files headless with Blender's own importers, evaluates the mesh (and the
USD point cloud) at each checked frame through the depsgraph, matches Blender's vertices to the exported ones at
frame 0 and reports the largest distance per file; renders the glTF mesh at frame T/2 with Cycles on the CPU to
OUT.png and reports the fraction of the mesh's projected vertices the rendered object covers. Prints one JSON line.
Blender's importers turn +Y up into its +Z up: Blender (x, y, z) = file (x, −z, y).
"""

from __future__ import annotations

import json
import sys

import bpy
import numpy as np


def to_blender(p: np.ndarray) -> np.ndarray:
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], -1)


def evaluated(obj, frame: int, attr: str = "vertices") -> np.ndarray:
    """[n, 3] world positions of ``obj``'s evaluated geometry at ``frame``."""
    bpy.context.scene.frame_set(frame)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    data = ev.to_mesh() if obj.type == "MESH" else ev.data
    items = data.vertices if obj.type == "MESH" else data.points
    co = np.empty(len(items) * 3, np.float32)
    items.foreach_get("co", co)
    if obj.type == "MESH":
        ev.to_mesh_clear()
    M = np.array(obj.matrix_world, np.float64)
    return co.reshape(-1, 3).astype(np.float64) @ M[:3, :3].T + M[:3, 3]


def match(blender0: np.ndarray, ref0: np.ndarray) -> np.ndarray:
    """[n] index of the exported vertex nearest each of Blender's (the importers may reorder vertices)."""
    from mathutils.kdtree import KDTree

    tree = KDTree(len(ref0))
    for i, p in enumerate(ref0):
        tree.insert(p.tolist(), i)
    tree.balance()
    return np.array([tree.find(p.tolist())[1] for p in blender0])


def max_error(obj, ref: np.ndarray, frames) -> dict:
    """Largest distance (m) between Blender's evaluated positions and the exported ones, per checked frame."""
    idx = match(evaluated(obj, int(frames[0])), ref[int(frames[0])])
    errs = {int(t): float(np.linalg.norm(evaluated(obj, int(t)) - ref[int(t)][idx], axis=1).max()) for t in frames}
    return {"object": obj.name, "vertices": len(idx), "unique": int(len(np.unique(idx))), "max_error_m": errs}


def imported(op, **kw) -> list:
    before = set(bpy.data.objects)
    op(**kw)
    return [o for o in bpy.data.objects if o not in before]


def look_at_camera(points: np.ndarray, size: int):
    """A camera framing ``points`` [n, 3] (Blender world) from the front-right, above."""
    from mathutils import Vector

    lo, hi = points.min(0), points.max(0)
    centre, radius = (lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2
    cam = bpy.data.objects.new("check_camera", bpy.data.cameras.new("check_camera"))
    bpy.context.scene.collection.objects.link(cam)
    cam.data.lens_unit, cam.data.angle = "FOV", 0.6
    eye = Vector(centre.tolist()) + Vector((1.0, -1.0, 0.6)).normalized() * (1.3 * radius / np.tan(0.3))
    cam.location = eye
    cam.rotation_euler = (Vector(centre.tolist()) - eye).to_track_quat("-Z", "Y").to_euler()
    sc = bpy.context.scene
    sc.camera = cam
    sc.render.resolution_x = sc.render.resolution_y = size
    sc.render.resolution_percentage = 100
    return cam


def render_coverage(obj, frame: int, png: str, size: int = 128) -> dict:
    """Cycles (CPU) render of ``obj`` alone at ``frame`` → ``png``; the rendered alpha at its projected vertices."""
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    sc = bpy.context.scene
    for o in sc.objects:
        o.hide_render = o is not obj and o.type != "LIGHT"
    pts = evaluated(obj, frame)
    cam = look_at_camera(pts, size)
    sun = bpy.data.objects.new("check_sun", bpy.data.lights.new("check_sun", "SUN"))
    sc.collection.objects.link(sun)
    sc.render.engine, sc.cycles.device, sc.cycles.samples = "CYCLES", "CPU", 4
    sc.render.film_transparent = True
    sc.render.image_settings.file_format, sc.render.image_settings.color_mode = "PNG", "RGBA"
    sc.render.filepath = png
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(png)
    alpha = np.array(img.pixels[:], np.float32).reshape(size, size, 4)[::-1, :, 3]  # rows top-down
    uv = np.array([tuple(world_to_camera_view(sc, cam, Vector(p.tolist())))[:2] for p in pts])
    col = np.clip((uv[:, 0] * size).astype(int), 0, size - 1)
    row = np.clip(((1 - uv[:, 1]) * size).astype(int), 0, size - 1)
    box = np.zeros_like(alpha, bool)
    box[max(row.min() - 1, 0) : row.max() + 2, max(col.min() - 1, 0) : col.max() + 2] = True
    covered = alpha > 0.5
    return {
        "png": png,
        "vertices_covered": float(covered[row, col].mean()),
        "object_pixels": int(covered.sum()),
        "inside_box": float(covered[box].sum() / max(covered.sum(), 1)),
    }


def main(ref_path: str, png: str) -> dict:
    ref = np.load(ref_path)
    frames, points = to_blender(ref["frames"]), to_blender(ref["points"])
    check = [int(t) for t in ref["check"]]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.render.fps, sc.render.fps_base = int(round(float(ref["fps"]))), 1.0  # keys at t · fps: frame t
    glb = [o for o in imported(bpy.ops.import_scene.gltf, filepath=str(ref["glb"])) if o.type == "MESH"]
    usd = imported(bpy.ops.wm.usd_import, filepath=str(ref["usd"]))
    out = {"blender": bpy.app.version_string, "glb": max_error(glb[0], frames, check)}
    out["usd_mesh"] = max_error(next(o for o in usd if o.type == "MESH"), frames, check)
    clouds = [o for o in usd if o.type == "POINTCLOUD"]
    if clouds:
        out["usd_points"] = max_error(clouds[0], points, check)
    out["render"] = render_coverage(glb[0], check[len(check) // 2], png)
    return out


if __name__ == "__main__":
    print("BLENDER_CHECK " + json.dumps(main(sys.argv[1], sys.argv[2])))

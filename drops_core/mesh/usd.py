"""``animated.usdc``: the animated mesh and the Gaussians as a point cache (USD, binary crate; usd-core's ``pxr``).

Stage metadata: ``upAxis = "Y"``, ``metersPerUnit = 1``, ``timeCodesPerSecond = framesPerSecond = fps``, time codes
0 .. T − 1 (time code t = video frame t). Prims, under the default prim ``/object`` (an Xform):

* ``/object/mesh`` (UsdGeomMesh): triangles (``faceVertexCounts`` all 3, ``faceVertexIndices``), ``points`` and
  ``extent`` time-sampled at every frame, ``displayColor`` per vertex (linear RGB), no subdivision.
* ``/object/gaussians`` (UsdGeomPoints): the foreground Gaussians' centres time-sampled at every frame, ``widths``
  per point (2 × the Gaussian's largest standard deviation, m) and ``displayColor`` per point (linear RGB). Widths
  and colours do not change over time in a drops model, so they are authored once (their default value, which
  every USD reader returns at each time code) instead of repeated at every time sample.

Coordinates are the caller's (the file's +Y-up axes, metres: :mod:`drops_core.mesh.axes`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_usd(path, frames, faces, colors, fps: float, points=None, widths=None, point_colors=None) -> Path:
    """Write the stage (module docstring): mesh positions ``frames`` [T, V, 3], ``faces`` [F, 3], ``colors``
    [V, 3]; optionally Gaussian centres ``points`` [T, N, 3] with ``widths`` [N] and ``point_colors`` [N, 3]."""
    from pxr import Usd, UsdGeom

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        path.unlink()
    T = int(np.shape(frames)[0])
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetTimeCodesPerSecond(float(fps))
    stage.SetFramesPerSecond(float(fps))
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(max(T - 1, 0))
    root = UsdGeom.Xform.Define(stage, "/object")
    stage.SetDefaultPrim(root.GetPrim())
    _mesh(stage, frames, faces, colors)
    if points is not None and np.shape(points)[1] > 0:
        _points(stage, points, widths, point_colors)
    stage.GetRootLayer().Save()
    return path


def _vec3(a):
    from pxr import Vt

    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(a, np.float32))


def _time_sampled(attr, frames) -> None:
    """``attr`` set to ``frames[t]`` at time code t."""
    from pxr import Usd

    for t in range(frames.shape[0]):
        attr.Set(_vec3(frames[t]), Usd.TimeCode(t))


def _extents(attr, frames) -> None:
    from pxr import Usd

    for t in range(frames.shape[0]):
        attr.Set(_vec3(np.stack([frames[t].min(0), frames[t].max(0)])), Usd.TimeCode(t))


def _mesh(stage, frames, faces, colors) -> None:
    from pxr import UsdGeom, Vt

    frames = np.asarray(frames, np.float32)
    faces = np.asarray(faces, np.int32)
    mesh = UsdGeom.Mesh.Define(stage, "/object/mesh")
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(faces.reshape(-1))))
    _time_sampled(mesh.CreatePointsAttr(), frames)
    _extents(mesh.CreateExtentAttr(), frames)
    mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex).Set(_vec3(colors))


def _points(stage, points, widths, colors) -> None:
    from pxr import UsdGeom, Vt

    points = np.asarray(points, np.float32)
    pts = UsdGeom.Points.Define(stage, "/object/gaussians")
    _time_sampled(pts.CreatePointsAttr(), points)
    _extents(pts.CreateExtentAttr(), points)
    pts.CreateWidthsAttr(Vt.FloatArray.FromNumpy(np.ascontiguousarray(widths, np.float32)))
    pts.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
    pts.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex).Set(_vec3(colors))


def usd_size(num_frames: int, num_vertices: int, num_faces: int, num_points: int) -> int:
    """Approximate bytes of the file: time-sampled positions (+ extents), colours, indices, widths."""
    T = int(num_frames)
    return 12 * T * (int(num_vertices) + int(num_points)) + 8 * int(num_faces) + 16 * (int(num_vertices) + num_points)

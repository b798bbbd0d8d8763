"""Test helper: a GLB's mesh positions at every keyframe, decoded with pygltflib straight from the file (base
POSITION + Σ weights × morph-target POSITION, the glTF 2.0 morph formula), independent of drops' writer."""

from __future__ import annotations

import numpy as np

DTYPES = {5126: np.float32, 5125: np.uint32, 5123: np.uint16, 5121: np.uint8}
WIDTH = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}


def accessor(g, blob: bytes, i: int) -> np.ndarray:
    a = g.accessors[i]
    v = g.bufferViews[a.bufferView]
    start = (v.byteOffset or 0) + (a.byteOffset or 0)
    n = a.count * WIDTH[a.type]
    arr = np.frombuffer(blob, DTYPES[a.componentType], count=n, offset=start)
    return arr.reshape(a.count, WIDTH[a.type]) if WIDTH[a.type] > 1 else arr


def glb_frames(path):
    """(times [K], positions [K, V, 3] at each keyframe, faces [F, 3], colours [V, 3], the GLTF2 object)."""
    import pygltflib

    g = pygltflib.GLTF2().load(str(path))
    blob = g.binary_blob()
    prim = g.meshes[0].primitives[0]
    base = accessor(g, blob, prim.attributes.POSITION).astype(np.float64)
    faces = accessor(g, blob, prim.indices).reshape(-1, 3)
    colors = accessor(g, blob, prim.attributes.COLOR_0)
    targets = [accessor(g, blob, t["POSITION"]).astype(np.float64) for t in (prim.targets or [])]
    if not g.animations:
        return np.zeros(1), base[None], faces, colors, g
    s = g.animations[0].samplers[0]
    times = accessor(g, blob, s.input).astype(np.float64)
    w = accessor(g, blob, s.output).reshape(len(times), len(targets)).astype(np.float64)
    pos = base[None] + np.einsum("kt,tvc->kvc", w, np.stack(targets))
    return times, pos, faces, colors, g

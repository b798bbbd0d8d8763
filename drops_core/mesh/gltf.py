"""``animated.glb``: one triangle mesh animated by morph targets keyed per frame (glTF 2.0, binary container).

Layout: one scene, one node, one mesh with one triangle primitive: ``POSITION`` (frame 0, float32 VEC3, with
min/max), ``COLOR_0`` (linear RGB, float32 VEC3), ``indices`` (uint32), one material (the vertex colours,
metallic 0, roughness 1, double-sided) and T − 1 morph targets: target t − 1 holds the ``POSITION`` displacement
of frame t from frame 0 (t = 1 .. T − 1; names in ``mesh.extras.targetNames``, which Blender reads as shape-key
names). One animation, one ``LINEAR`` sampler on the node's ``weights``: keyframe t at t / fps seconds has weight 1
on target t − 1 and 0 elsewhere (all 0 at frame 0), so the mesh passes exactly through every frame's positions.
Coordinates are the caller's (the file's +Y-up axes, metres: :mod:`drops_core.mesh.axes`).
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

GLB_MAGIC, GLB_VERSION = 0x46546C67, 2
CHUNK_JSON, CHUNK_BIN = 0x4E4F534A, 0x004E4942
FLOAT, UINT = 5126, 5125  # accessor componentType
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963  # bufferView target
TRIANGLES = 4


class _Buffer:
    """The GLB's one binary buffer: bufferViews and accessors appended in order (4-byte aligned)."""

    def __init__(self):
        self.chunks: list[bytes] = []
        self.length = 0
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, array: np.ndarray, kind: str, target: int | None = None, bounds: bool = False) -> int:
        """Append ``array`` (float32 or uint32; [n] for SCALAR, [n, 3] for VEC3) as a bufferView + accessor; the
        accessor's index."""
        a = np.ascontiguousarray(array)
        data = a.tobytes()
        view = {"buffer": 0, "byteOffset": self.length, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        self.chunks.append(data + b"\0" * (-len(data) % 4))
        self.length += len(data) + (-len(data) % 4)
        acc = {
            "bufferView": len(self.views) - 1,
            "componentType": UINT if a.dtype == np.uint32 else FLOAT,
            "count": int(a.shape[0]),
            "type": kind,
        }
        if bounds:
            flat = a.reshape(a.shape[0], -1).astype(np.float64)
            acc["min"], acc["max"] = flat.min(0).tolist(), flat.max(0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def bytes(self) -> bytes:
        return b"".join(self.chunks)


def glb_bytes(frames: np.ndarray, faces: np.ndarray, colors: np.ndarray, fps: float, name: str = "object") -> bytes:
    """The GLB file (module docstring) of vertex positions ``frames`` [T, V, 3] (file axes), ``faces`` [F, 3] and
    linear vertex ``colors`` [V, 3]."""
    frames = np.asarray(frames, np.float32)
    T = frames.shape[0]
    buf = _Buffer()
    prim = {
        "attributes": {
            "POSITION": buf.add(frames[0], "VEC3", ARRAY_BUFFER, bounds=True),
            "COLOR_0": buf.add(np.asarray(colors, np.float32), "VEC3", ARRAY_BUFFER),
        },
        "indices": buf.add(np.asarray(faces, np.uint32).reshape(-1), "SCALAR", ELEMENT_ARRAY_BUFFER),
        "material": 0,
        "mode": TRIANGLES,
    }
    mesh = {"name": name, "primitives": [prim]}
    gltf = _document(name, mesh)
    if T > 1:
        prim["targets"] = [
            {"POSITION": buf.add(frames[t] - frames[0], "VEC3", ARRAY_BUFFER, True)} for t in range(1, T)
        ]
        mesh["weights"] = [0.0] * (T - 1)
        mesh["extras"] = {"targetNames": [f"frame_{t:04d}" for t in range(1, T)]}
        gltf["animations"] = [_animation(buf, T, fps)]
    gltf.update(buffers=[{"byteLength": buf.length}], bufferViews=buf.views, accessors=buf.accessors)
    return _container(gltf, buf.bytes())


def _document(name: str, mesh: dict) -> dict:
    return {
        "asset": {"version": "2.0", "generator": "drops (drops_core.mesh.gltf)"},
        "scene": 0,
        "scenes": [{"name": name, "nodes": [0]}],
        "nodes": [{"name": name, "mesh": 0}],
        "meshes": [mesh],
        "materials": [
            {
                "name": "vertex_colors",
                "pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1], "metallicFactor": 0, "roughnessFactor": 1},
                "doubleSided": True,
            }
        ],
    }


def _animation(buf: _Buffer, T: int, fps: float) -> dict:
    """Keyframe t at t / fps s: weight 1 on target t − 1, 0 elsewhere (LINEAR)."""
    times = np.arange(T, dtype=np.float32) / np.float32(fps)
    weights = np.zeros((T, T - 1), np.float32)
    weights[np.arange(1, T), np.arange(T - 1)] = 1.0
    sampler = {
        "input": buf.add(times, "SCALAR", bounds=True),
        "output": buf.add(weights.reshape(-1), "SCALAR"),
        "interpolation": "LINEAR",
    }
    return {
        "name": "motion",
        "samplers": [sampler],
        "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}],
    }


def _container(gltf: dict, binary: bytes) -> bytes:
    """GLB: 12-byte header, the JSON chunk (space-padded), the BIN chunk (zero-padded)."""
    js = json.dumps(gltf, separators=(",", ":")).encode("utf-8")
    js += b" " * (-len(js) % 4)
    binary += b"\0" * (-len(binary) % 4)
    total = 12 + 8 + len(js) + 8 + len(binary)
    return (
        struct.pack("<III", GLB_MAGIC, GLB_VERSION, total)
        + struct.pack("<II", len(js), CHUNK_JSON)
        + js
        + struct.pack("<II", len(binary), CHUNK_BIN)
        + binary
    )


def glb_size(num_frames: int, num_vertices: int, num_faces: int) -> int:
    """Bytes of the GLB's binary part (the file is a few kB larger): positions, colours, indices, targets, keys."""
    T, V = int(num_frames), int(num_vertices)
    return 12 * V * (1 + max(T - 1, 0)) + 12 * V + 12 * int(num_faces) + 4 * T * T


def write_glb(path, frames, faces, colors, fps: float, name: str = "object") -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(glb_bytes(frames, faces, colors, fps, name))
    return path

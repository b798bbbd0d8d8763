"""The offline 4D recording: viser's scene serialisation of the FourDScene played through every frame at the
scene's fps, embedded with viser's own client into one self-contained ``viewer.html`` (opens from disk, no
server; play/pause, timeline scrubbing and speed come from viser's playback bar, the camera orbits freely).

The recording stores every frame's splat buffer (32 bytes per Gaussian per frame, zstd-compressed, base64 in the
page), so above ``max_mb`` of raw buffers it keeps an evenly spaced subset of the Gaussians and says so."""

from __future__ import annotations

import contextlib
import io
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from drops_core.viewer.scene import FourDScene, SceneOptions

BYTES_PER_SPLAT = 32  # viser's packed Gaussian: centre, covariance (float16), RGBA


def recording_subset(num_gaussians: int, num_frames: int, max_mb: float) -> np.ndarray:
    """Indices of the Gaussians the recording keeps: all of them when T·N·32 bytes fit ``max_mb``, else an evenly
    spaced subset that does."""
    budget = int(max_mb * 1e6 // (BYTES_PER_SPLAT * max(num_frames, 1)))
    if num_gaussians <= budget:
        return np.arange(num_gaussians)
    return np.unique(np.linspace(0, num_gaussians - 1, max(budget, 1)).round().astype(np.int64))


def _subset_data(data, keep: np.ndarray):
    import torch

    from drops_core.dynamic import DynamicModel

    m = data.model
    if len(keep) == len(m.canonical):
        return data
    k = torch.from_numpy(keep)
    return replace(data, model=DynamicModel(m.canonical.subset(k), m.means[:, k], m.quats[:, k]))


def write_recording(data, path, max_mb: float, options: SceneOptions | None = None) -> tuple[Path, int]:
    """Write ``viewer.html`` (the 4D recording, at most ``max_mb`` MB of splat buffers: :func:`recording_subset`)
    to ``path``; returns (path, Gaussians kept). Needs a loopback port for viser's serialiser (an ephemeral one on
    127.0.0.1, closed again before returning)."""
    import viser

    from drops_core.viewer.scene import START_FOV_DEG

    keep = recording_subset(data.num_gaussians, data.num_frames, max_mb)
    sub = _subset_data(data, keep)
    with contextlib.redirect_stdout(io.StringIO()):  # viser prints its URL banner regardless of verbose
        server = viser.ViserServer(host="127.0.0.1", port=0, label=f"drops: {data.name}", verbose=False)
    try:
        server.scene.set_up_direction("+z")
        scene = FourDScene(server.scene, sub, options)
        serializer = server.get_scene_serializer()
        pos, look = scene.start_view()
        ic = server.initial_camera
        ic.position, ic.look_at, ic.fov = tuple(pos), tuple(look), math.radians(START_FOV_DEG)
        for t in range(1, sub.num_frames):
            serializer.insert_sleep(1.0 / sub.fps)
            scene.set_frame(t)
        serializer.insert_sleep(1.0 / sub.fps)
        html = serializer.as_html()
    finally:
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(html, encoding="utf-8")
    return path, len(keep)

"""The report's figure of the animated mesh: the Gaussian render (top row) and the mesh (bottom row) from one
camera at frames 0, T/2 and T − 1."""

from __future__ import annotations

import numpy as np

from drops_core.mesh.raster import render_mesh

MIN_SIZE = 256  # pixels: small cameras are scaled up to at least this width


def still_frames(num_frames: int) -> list[int]:
    """0, T/2, T − 1 (fewer when they coincide)."""
    return sorted({0, num_frames // 2, num_frames - 1})


def mesh_stills(model, anim, camera, background, backend: str = "auto") -> np.ndarray:
    """[2H, n·W, 3] float32: Gaussians over the mesh at :func:`still_frames` (``anim``: an ``Animated``)."""
    from drops_core.novel_view import render_model

    if camera.width < MIN_SIZE:
        camera = camera.scaled(MIN_SIZE / camera.width)
    top, bottom = [], []
    for t in still_frames(anim.frames.shape[0]):
        top.append(render_model(model, camera, t, background=background, backend=backend).rgb)
        bottom.append(render_mesh(anim.frames[t], anim.mesh.faces, anim.mesh.colors, camera, background)[0])
    return np.concatenate([np.concatenate(top, 1), np.concatenate(bottom, 1)], 0).astype(np.float32)

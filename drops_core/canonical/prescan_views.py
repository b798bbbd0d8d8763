"""The scene's pre-scan views as stage ``canonical_refine`` trains and evaluates on them.

Images and GT masks come from the scene's ``prescan`` split (sorted by (frame, view)); the cameras are the
``cameras`` stage's (the frame the pre-scan 3DGS was fitted in), falling back to the scene's own per view. Scenes
without a plain backdrop are compared on black: their images are composited on it with the GT mask.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drops_core.cameras import Camera, backproject_depth


@dataclass
class PrescanViews:
    """Pre-scan images [P, H, W, 3] in [0, 1] (on ``background``), GT masks [P, H, W] bool (all True where a view
    has none), cameras, and which indices train and which are held out."""

    images: np.ndarray
    masks: np.ndarray
    cameras: list[Camera]
    train: list[int]
    held: list[int]
    background: np.ndarray  # [3] float32

    @property
    def train_cameras(self) -> list[Camera]:
        return [self.cameras[i] for i in self.train]

    @property
    def held_cameras(self) -> list[Camera]:
        return [self.cameras[i] for i in self.held]


def load_prescan_views(views, camera_table: dict, background, train: list[int], held: list[int]) -> PrescanViews:
    """``views``: the scene's pre-scan views; ``camera_table``: (split, frame, view) → Camera (the cameras stage);
    ``background``: the scene's backdrop colour, None for none (then black, and images are masked onto it)."""
    bg = np.asarray(background if background is not None else (0.0, 0.0, 0.0), np.float32)
    images, masks = [], []
    for v in views:
        img = v.load_image_float()
        m = v.load_mask()
        if background is None and m is not None:  # no plain backdrop: compare on black
            img = np.where(m[..., None], img, bg)
        images.append(img)
        masks.append(m if m is not None else np.ones(img.shape[:2], bool))
    cams = [camera_table.get((v.split, v.frame, v.view), v.camera) for v in views]
    return PrescanViews(np.stack(images), np.stack(masks), cams, train, held, bg)


def scene_surface_points(views) -> np.ndarray | None:
    """[M, 3] world points of the scene's GT depth of ``views`` (scene cameras, GT masks); None without any."""
    points = [
        backproject_depth(v.load_depth(), v.camera.K, v.camera.w2c, v.load_mask())[0]
        for v in views
        if v.depth is not None
    ]
    return np.concatenate(points) if points else None

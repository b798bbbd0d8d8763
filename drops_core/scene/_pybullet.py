"""pybullet TinyRenderer as a ground-truth camera: OpenCV cameras in, RGB / metric depth / segmentation out.

Conventions (measured, see tests/scene/test_demo_scene.py for the check by back-projecting depth onto the mesh):

* TinyRenderer maps NDC x to screen ``(x_ndc + 1) · W / 2`` and samples pixel centres at integer screen
  coordinates, then flips rows (image row ``r`` is screen row ``H − 1 − r``). For a symmetric OpenGL frustum this
  puts the OpenCV principal point at ``cx = W/2``, ``cy = H/2 − 1``. :func:`projection_matrix` builds the
  frustum for any OpenCV ``(fx, fy, cx, cy)`` with that sampling folded in.
* The depth buffer is the OpenGL one, ``d ∈ [0, 1]``; :func:`metric_depth` turns it into z along the optical
  axis in metres.
* pybullet matrices are OpenGL (camera looks down −z, y up) and flattened column-major.
"""

from __future__ import annotations

import os
import sys

import numpy as np

from drops_core.cameras import Camera


def _import_pybullet_quietly():
    """Import pybullet without its "pybullet build time: ..." banner (printed by C code to fd 1)."""
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            import pybullet
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    return pybullet


p = _import_pybullet_quietly()  # the pybullet module; import it from here (`from ..._pybullet import p`)

# OpenCV camera axes (x right, y down, z forward) → OpenGL eye axes (x right, y up, z backward).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def view_matrix_from_w2c(w2c: np.ndarray) -> list[float]:
    """OpenCV world-to-camera 4×4 → pybullet ``viewMatrix`` (OpenGL world-to-eye, 16 floats column-major).

    The inverse is ``w2c = diag(1, −1, −1, 1) @ V`` with ``V`` the 4×4 reshaped column-major."""
    gl = _CV_TO_GL @ np.asarray(w2c, dtype=np.float64)
    return [float(x) for x in gl.T.reshape(16)]


def w2c_from_view_matrix(view: list[float]) -> np.ndarray:
    """pybullet ``viewMatrix`` (16 floats, column-major) → OpenCV world-to-camera 4×4 (inverse of the above)."""
    gl = np.asarray(view, dtype=np.float64).reshape(4, 4).T
    return _CV_TO_GL @ gl


def projection_matrix(
    fx: float, fy: float, cx: float, cy: float, width: int, height: int, near: float, far: float
) -> list[float]:
    """OpenGL projection (16 floats, column-major) such that TinyRenderer's pixel (row, col) images the OpenCV
    ray through pixel centre (u=col, v=row) of the pinhole (fx, fy, cx, cy) [pixels]. near/far in metres."""
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * fx / width
    P[0, 2] = 1.0 - 2.0 * cx / width
    P[1, 1] = 2.0 * fy / height
    P[1, 2] = 2.0 * (cy + 1.0) / height - 1.0
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = -1.0
    return [float(x) for x in P.T.reshape(16)]


def metric_depth(buffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """OpenGL depth buffer [H, W] in [0, 1] → z along the optical axis [H, W] in metres (far plane → ``far``)."""
    d = np.asarray(buffer, dtype=np.float64)
    return far * near / (far - (far - near) * d)


class TinyRenderer:
    """One private pybullet DIRECT connection used only for rendering (no physics stepping).

    Lighting is ambient-heavy Lambertian with no specular term and no shadows, so colours are view-independent.
    """

    def __init__(
        self,
        near: float = 0.05,
        far: float = 20.0,
        light_direction=(0.4, -0.3, 1.0),
        ambient: float = 0.62,
        diffuse: float = 0.35,
    ):
        self.client = p.connect(p.DIRECT)
        self.near, self.far = near, far
        self.light_direction = [float(x) for x in light_direction]
        self.ambient, self.diffuse = ambient, diffuse

    def close(self) -> None:
        if self.client is not None:
            p.disconnect(physicsClientId=self.client)
            self.client = None

    def __enter__(self) -> TinyRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def render(self, camera: Camera, supersample: int = 1, background_rgb=None):
        """Render one view → (rgb [H, W, 3] uint8, depth [H, W] float64 metres with ``inf`` where nothing was
        hit, segmentation [H, W] int64: ``body | ((link + 1) << 24)``, −1 for background).

        ``supersample`` > 1 anti-aliases the colour like a real camera's pixel footprint: RGB is rendered at
        ``supersample``× the resolution (same pinhole, pixel-centre convention kept) and area-averaged down;
        depth and segmentation stay point-sampled at the pixel centres. ``background_rgb`` (uint8 [3]) replaces
        background pixels before averaging, so silhouettes blend with it."""
        rgb, depth, seg = self._render_once(camera)
        if background_rgb is not None:
            rgb[seg < 0] = np.asarray(background_rgb, dtype=np.uint8)
        if supersample > 1:
            import cv2

            hi_rgb, _, hi_seg = self._render_once(camera.scaled(supersample))
            if background_rgb is not None:
                hi_rgb[hi_seg < 0] = np.asarray(background_rgb, dtype=np.uint8)
            rgb = cv2.resize(hi_rgb, (camera.width, camera.height), interpolation=cv2.INTER_AREA)
        return rgb, depth, seg

    def _render_once(self, camera: Camera):
        w, h = camera.width, camera.height
        _, _, rgba, buf, seg = p.getCameraImage(
            w,
            h,
            viewMatrix=view_matrix_from_w2c(camera.w2c),
            projectionMatrix=projection_matrix(camera.fx, camera.fy, camera.cx, camera.cy, w, h, self.near, self.far),
            lightDirection=self.light_direction,
            lightColor=[1.0, 1.0, 1.0],
            lightAmbientCoeff=self.ambient,
            lightDiffuseCoeff=self.diffuse,
            lightSpecularCoeff=0.0,
            shadow=0,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
            physicsClientId=self.client,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()
        seg = np.asarray(seg, dtype=np.int64).reshape(h, w)
        depth = metric_depth(np.asarray(buf).reshape(h, w), self.near, self.far)
        depth[seg < 0] = np.inf
        return rgb, depth, seg


def segmentation_body(seg: np.ndarray) -> np.ndarray:
    """Body ids [H, W] from a segmentation buffer (−1 stays −1)."""
    return np.where(seg < 0, -1, seg & ((1 << 24) - 1))


def segmentation_link(seg: np.ndarray) -> np.ndarray:
    """Link indices [H, W] from a segmentation buffer (−1 = base link, −2 = background)."""
    return np.where(seg < 0, -2, (seg >> 24) - 1)

"""Depth providers for the virtual views (``virtual_stereo.provider``), registered in :data:`DEPTH`.

A provider takes one :class:`StereoView`, the stage's Params and the torch device and returns (depth, the
fraction of the view's mask pixels its matching found a depth for):

* ``render``: the 3DGS depth of the left view: ``median`` (the depth where the accumulated weight crosses half the
  pixel's alpha, found on ``bins`` depth slabs, then the weighted mean z inside that slab) or ``expected``
  (alpha-normalised mean z).
* ``sgbm``: OpenCV StereoSGBM on the rendered rectified pair (sub-pixel disparity in 1/16 px), an explicit
  left-right consistency check (|d_L(x) − d_R(x − d_L(x))| ≤ ``lr_tolerance`` px), z = fx·B / d. Foreground pixels
  without a valid disparity are filled with the nearest valid depth (the reported fraction is the one before
  filling).
* ``foundationstereo``: the learned stereo network from a user-given local checkpoint (FoundationStereo source
  importable); :class:`MissingCheckpointError` says which file is missing and how to provide it.

The stereo providers render the rectified right view (:func:`stereo_right`) only when they run. Depth maps are
[H, W] float32 camera z in metres, 0 where there is none.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch
from scipy import ndimage

from drops_core.cameras import Camera
from drops_core.canonical.render import render
from drops_core.canonical.virtual_cameras import stereo_right
from drops_core.checkpoints import require_checkpoint
from drops_core.gaussians import GaussianSet
from drops_core.params.virtual_stereo import Params
from drops_core.registry import Registry

DEPTH = Registry("virtual_stereo depth")
MEDIAN_DEPTH_BINS = 32  # depth slabs of the render provider's median depth


# -- SGBM ---------------------------------------------------------------------------------------------------------
def _to_gray8(img: np.ndarray) -> np.ndarray:
    a = np.asarray(img)
    if a.dtype != np.uint8:
        a = (np.clip(a, 0, 1) * 255 + 0.5).astype(np.uint8)
    return cv2.cvtColor(a, cv2.COLOR_RGB2GRAY) if a.ndim == 3 else a


def sgbm_disparity(left, right, min_disp: int, num_disp: int, block: int) -> np.ndarray:
    """Left disparity [H, W] float32 in pixels (NaN = invalid) of a rectified pair (RGB float [0,1] or uint8).
    ``num_disp`` is rounded up to a multiple of 16."""
    num_disp = int(np.ceil(max(num_disp, 16) / 16.0) * 16)
    sgbm = cv2.StereoSGBM_create(
        minDisparity=int(min_disp),
        numDisparities=num_disp,
        blockSize=block,
        P1=8 * block * block,
        P2=32 * block * block,
        disp12MaxDiff=-1,
        uniquenessRatio=5,
        speckleWindowSize=0,
        speckleRange=0,
        preFilterCap=31,
        mode=cv2.STEREO_SGBM_MODE_HH,
    )
    d = sgbm.compute(_to_gray8(left), _to_gray8(right)).astype(np.float32) / 16.0  # OpenCV: fixed point 1/16
    d[d < min_disp] = np.nan
    return d


def lr_consistent(d_left: np.ndarray, d_right: np.ndarray, tolerance: float = 1.0) -> np.ndarray:
    """[H, W] bool: the left disparity is confirmed by the right one at x − d_L (rounded)."""
    h, w = d_left.shape
    x = np.arange(w)[None].repeat(h, 0)
    xr = np.rint(x - np.nan_to_num(d_left, nan=1e6)).astype(np.int64)
    ok = np.isfinite(d_left) & (xr >= 0) & (xr < w)
    dr = np.full_like(d_left, np.nan)
    rows = np.arange(h)[:, None].repeat(w, 1)
    dr[ok] = d_right[rows[ok], xr[ok]]
    return ok & np.isfinite(dr) & (np.abs(d_left - dr) <= tolerance)


def sgbm_depth(
    left, right, fx: float, baseline: float, z_range: tuple[float, float], mask, block: int, lr_tolerance: float = 1.0
) -> tuple[np.ndarray, dict]:
    """Depth [H, W] of the left view from a rectified pair (right camera ``baseline`` metres along +x), SGBM with
    ``block``-pixel blocks.

    ``z_range`` (near, far) in metres bounds the disparity search; ``mask`` [H, W] bool (None: everywhere) limits
    the output (holes inside it are filled from the nearest valid pixel). Returns (depth, info: the
    ``valid_fraction`` of the mask with an LR-consistent disparity)."""
    near, far = z_range
    dmin = int(np.floor(fx * baseline / far)) - 1
    dmax = int(np.ceil(fx * baseline / near)) + 1
    dmin = max(dmin, 0)
    dl = sgbm_disparity(left, right, dmin, dmax - dmin, block)
    # right disparity by the mirror trick: flip both images and swap them
    dr = sgbm_disparity(
        np.ascontiguousarray(np.flip(right, 1)), np.ascontiguousarray(np.flip(left, 1)), dmin, dmax - dmin, block
    )[:, ::-1]
    valid = lr_consistent(dl, dr, lr_tolerance) & (dl > 0)
    if mask is None:
        mask = np.ones(dl.shape, bool)
    depth = np.zeros(dl.shape, np.float32)
    good = valid & mask
    depth[good] = fx * baseline / dl[good]
    info = {"valid_fraction": float(good.sum() / max(mask.sum(), 1))}
    if good.any() and (mask & ~good).any():
        _, (iy, ix) = ndimage.distance_transform_edt(~good, return_indices=True)
        depth = np.where(mask, depth[iy, ix], 0.0).astype(np.float32)
    return depth, info


# -- render provider -----------------------------------------------------------------------------------------------
def median_depth(weights_per_bin: torch.Tensor, zsum_per_bin: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """Median depth [..., ] from per-slab rendered weights [..., B] and weighted z [..., B] (slabs ordered near to
    far) and alpha [...]: the first slab where the cumulative weight reaches alpha / 2, its weighted mean z."""
    cum = weights_per_bin.cumsum(-1)
    idx = (cum < 0.5 * alpha[..., None]).sum(-1, keepdim=True).clamp(max=weights_per_bin.shape[-1] - 1)
    w = weights_per_bin.gather(-1, idx)[..., 0]
    z = zsum_per_bin.gather(-1, idx)[..., 0]
    return torch.where(w > 1e-8, z / w.clamp(min=1e-8), torch.zeros_like(z))


def render_depth(means, quats, scales, opacities, cam, z_range, mode: str, bins: int = MEDIAN_DEPTH_BINS):
    """3DGS depth [H, W] (numpy, metres) of one camera; ``mode`` ``median`` (on ``bins`` slabs of ``z_range``) or
    ``expected``."""
    if mode == "expected":
        ones = torch.ones(means.shape[0], 1, dtype=means.dtype)
        _, depth, _ = render(means, quats, scales, opacities, ones, [cam])
        return depth[0, ..., 0].numpy()
    if mode != "median":
        raise ValueError(f"render depth mode must be 'median' or 'expected', got {mode!r}")
    w2c = torch.tensor(cam.w2c, dtype=means.dtype)
    z = means @ w2c[:3, :3].T[:, 2] + w2c[2, 3]  # [N] camera z
    near, far = z_range
    b = ((z - near) / (far - near) * bins).floor().clamp(0, bins - 1).long()
    onehot = torch.nn.functional.one_hot(b, bins).to(means.dtype)  # [N, B]
    feats = torch.cat([onehot, onehot * z[:, None]], 1)  # [N, 2B]
    f, _, alpha = render(means, quats, scales, opacities, feats, [cam])
    return median_depth(f[0, ..., :bins], f[0, ..., bins:], alpha[0, ..., 0]).numpy()


# -- FoundationStereo adapter -------------------------------------------------------------------------------------
def check_foundationstereo(checkpoint):
    """The local FoundationStereo release folder / model_best_bp2.pth, or MissingCheckpointError naming it."""
    return require_checkpoint(
        checkpoint,
        "virtual_stereo.provider=foundationstereo",
        "FoundationStereo's model_best_bp2.pth (with its cfg.yaml beside it)",
        "https://github.com/NVlabs/FoundationStereo",
        "--set virtual_stereo.checkpoint=/path/to/model_best_bp2.pth",
    )


def foundationstereo_depth(left, right, fx: float, baseline: float, checkpoint, mask=None, device="cpu"):
    """Depth [H, W] of the left view from FoundationStereo (shared adapter in drops_core.preprocess.adapters)."""
    from drops_core.preprocess.adapters import foundationstereo_disparity

    u8 = lambda a: (np.clip(a, 0, 1) * 255 + 0.5).astype(np.uint8) if a.dtype != np.uint8 else a  # noqa: E731
    disp = foundationstereo_disparity(
        u8(np.asarray(left)), u8(np.asarray(right)), check_foundationstereo(checkpoint), device
    )
    depth = np.where(disp > 0, fx * baseline / np.maximum(disp, 1e-6), 0.0).astype(np.float32)
    return depth if mask is None else np.where(mask, depth, 0.0).astype(np.float32)


# -- the registry ------------------------------------------------------------------------------------------------
@dataclass
class StereoView:
    """One virtual view as a depth provider sees it."""

    gaussians: GaussianSet  # the foreground Gaussians
    camera: Camera  # the left camera
    z_range: tuple[float, float]  # (near, far) camera z of the box the cameras frame, metres
    left: np.ndarray  # [H, W, 3] the left image over the background, in [0, 1]
    mask: np.ndarray  # [H, W] bool: rendered foreground
    baseline: float  # metres
    background: np.ndarray  # [3] behind the Gaussians

    def right(self) -> np.ndarray:
        """The rectified right image [H, W, 3] (:func:`stereo_right`, over the background, in [0, 1])."""
        g = self.gaussians
        with torch.no_grad():
            rc, _, ra = render(
                g.means, g.quats, g.scales, g.opacities, g.colors, [stereo_right(self.camera, self.baseline)]
            )
        return np.clip(rc[0].numpy() + (1 - ra[0].numpy()) * self.background, 0, 1)


@DEPTH.register("render")
def rendered_depth(view: StereoView, cfg: Params, device) -> tuple[np.ndarray, float]:
    """The Gaussians' own depth (``cfg.render_depth``: median | expected); no matching step can fail, so the
    reported fraction is 1."""
    g = view.gaussians
    with torch.no_grad():
        depth = render_depth(g.means, g.quats, g.scales, g.opacities, view.camera, view.z_range, cfg.render_depth)
    return depth, 1.0


@DEPTH.register("sgbm")
def sgbm_stereo_depth(view: StereoView, cfg: Params, device) -> tuple[np.ndarray, float]:
    """OpenCV SGBM (``cfg.sgbm_block``) on the rendered left / right pair."""
    depth, info = sgbm_depth(
        view.left, view.right(), view.camera.fx, view.baseline, view.z_range, view.mask, cfg.sgbm_block
    )
    return depth, info["valid_fraction"]


@DEPTH.register("foundationstereo")
def foundationstereo_stereo_depth(view: StereoView, cfg: Params, device) -> tuple[np.ndarray, float]:
    """FoundationStereo (``cfg.checkpoint``) on the rendered left / right pair; a missing checkpoint fails before
    the right view is rendered."""
    check_foundationstereo(cfg.checkpoint)
    depth = foundationstereo_depth(
        view.left, view.right(), view.camera.fx, view.baseline, cfg.checkpoint, view.mask, device
    )
    return depth, float((depth[view.mask] > 0).mean()) if view.mask.any() else 0.0

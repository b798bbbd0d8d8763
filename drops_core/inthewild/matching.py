"""2D feature matching between a video frame and a mesh render.

Default: OpenCV SIFT on both images (restricted to the object masks), Lowe's ratio test, mutual check, and a RANSAC
geometric verification (fundamental matrix). Small objects are upsampled before detection (``upscale``);
keypoints are always returned in the input images' pixel coordinates (OpenCV convention: the centre of the top-left
pixel is (0, 0), so an upsampled coordinate u' maps back to ``(u' + ½) / f − ½``).

Optional: a MASt3R-class learned matcher loaded from a user-given local checkpoint (:class:`Mast3rMatcher`);
nothing is downloaded, a missing file raises :class:`~drops_core.errors.MissingCheckpointError` naming it.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass

import cv2
import numpy as np

from drops_core.checkpoints import require_checkpoint
from drops_core.errors import DropsError


@dataclass
class Matches:
    """Putative correspondences: ``a`` [N, 2] and ``b`` [N, 2] pixel (x, y) in image A / B; ``score`` [N]."""

    a: np.ndarray
    b: np.ndarray
    score: np.ndarray

    def __len__(self) -> int:
        return len(self.a)

    def subset(self, keep: np.ndarray) -> Matches:
        return Matches(self.a[keep], self.b[keep], self.score[keep])


def _gray(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img


def auto_upscale(mask: np.ndarray | None, target_px: int = 240, max_factor: float = 4.0) -> float:
    """Upsampling factor that brings the object's mask bounding box (longest side) to about ``target_px``."""
    if mask is None or not mask.any():
        return 1.0
    ys, xs = np.nonzero(mask)
    side = max(xs.max() - xs.min(), ys.max() - ys.min()) + 1
    return float(np.clip(target_px / side, 1.0, max_factor))


def sift_features(
    img: np.ndarray, mask: np.ndarray | None = None, upscale: float = 1.0, dilate: int = 2, max_features: int = 4000
):
    """SIFT keypoints (x, y) [N, 2] in input-pixel coordinates and descriptors [N, 128] float32 (RootSIFT), inside
    the (dilated) mask when given. ``img``: [H, W, 3] uint8 RGB or [H, W] grey."""
    g = _gray(img)
    m = None
    x0 = y0 = 0
    if mask is not None:
        if not mask.any():
            return np.zeros((0, 2)), np.zeros((0, 128), np.float32)
        m = mask.astype(np.uint8) * 255
        if dilate > 0:
            m = cv2.dilate(m, np.ones((2 * dilate + 1, 2 * dilate + 1), np.uint8))
        ys, xs = np.nonzero(m)  # crop to the object (+ a margin) first
        pad = 8
        x0, y0 = max(xs.min() - pad, 0), max(ys.min() - pad, 0)
        x1, y1 = min(xs.max() + pad + 1, g.shape[1]), min(ys.max() + pad + 1, g.shape[0])
        g, m = g[y0:y1, x0:x1], m[y0:y1, x0:x1]
    h, w = g.shape
    if upscale != 1.0:
        size = (int(round(w * upscale)), int(round(h * upscale)))
        g = cv2.resize(g, size, interpolation=cv2.INTER_CUBIC)
        if m is not None:
            m = cv2.resize(m, size, interpolation=cv2.INTER_NEAREST)
    sift = cv2.SIFT_create(nfeatures=max_features, contrastThreshold=0.01)
    kps, desc = sift.detectAndCompute(g, m)
    if desc is None or len(kps) == 0:
        return np.zeros((0, 2)), np.zeros((0, 128), np.float32)
    xy = np.array([k.pt for k in kps], dtype=np.float64)
    xy = (xy + 0.5) / np.array([g.shape[1] / w, g.shape[0] / h]) - 0.5 + np.array([x0, y0])
    desc = desc / np.maximum(desc.sum(1, keepdims=True), 1e-12)  # RootSIFT: L1-normalise, sqrt
    return xy, np.sqrt(desc).astype(np.float32)


def match_descriptors(xy_a, desc_a, xy_b, desc_b, ratio: float = 0.8, mutual: bool = True) -> Matches:
    """Nearest-neighbour matching with Lowe's ratio test (and a mutual nearest-neighbour check)."""
    if len(desc_a) < 2 or len(desc_b) < 2:
        return Matches(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))
    bf = cv2.BFMatcher(cv2.NORM_L2)
    knn = bf.knnMatch(desc_a, desc_b, k=2)
    best_ba = None
    if mutual:
        best_ba = np.array([m[0].trainIdx for m in bf.knnMatch(desc_b, desc_a, k=1)])
    ia, ib, sc = [], [], []
    for pair in knn:
        if len(pair) < 2:
            continue
        m, n = pair
        if m.distance < ratio * n.distance and (best_ba is None or best_ba[m.trainIdx] == m.queryIdx):
            ia.append(m.queryIdx)
            ib.append(m.trainIdx)
            sc.append(1.0 - m.distance / max(n.distance, 1e-12))
    ia, ib = np.asarray(ia, dtype=np.int64), np.asarray(ib, dtype=np.int64)
    return Matches(np.asarray(xy_a)[ia].reshape(-1, 2), np.asarray(xy_b)[ib].reshape(-1, 2), np.asarray(sc))


def verify_fundamental(m: Matches, threshold_px: float = 1.5, confidence: float = 0.999) -> np.ndarray:
    """RANSAC fundamental-matrix inliers [N] bool (all False with fewer than 8 matches)."""
    keep = np.zeros(len(m), dtype=bool)
    if len(m) < 8:
        return keep
    try:
        F, inl = cv2.findFundamentalMat(m.a, m.b, cv2.USAC_MAGSAC, threshold_px, confidence, 10000)
    except cv2.error:  # degenerate sample sets (e.g. all collinear)
        F, inl = cv2.findFundamentalMat(m.a, m.b, cv2.FM_RANSAC, threshold_px, confidence)
    if F is None or inl is None:
        return keep
    return inl.reshape(-1).astype(bool)


class SiftMatcher:
    """SIFT + ratio test between two RGB images with object masks. ``upscale`` None = automatic (object ≈ 240 px)."""

    name = "sift"

    def __init__(self, ratio: float = 0.8, upscale: float | None = None):
        self.ratio, self.upscale = ratio, upscale
        self._cache_key, self._cache = None, None

    def __call__(self, img_a, mask_a, img_b, mask_b) -> Matches:
        f = self.upscale if self.upscale is not None else auto_upscale(mask_a)
        key = (img_a.tobytes(), None if mask_a is None else mask_a.tobytes(), f)
        if self._cache_key != key:  # image A (the video frame) is reused
            self._cache_key, self._cache = key, sift_features(img_a, mask_a, f)
        xa, da = self._cache
        xb, db = sift_features(img_b, mask_b, f)
        return match_descriptors(xa, da, xb, db, self.ratio)


class Mast3rMatcher:
    """MASt3R dense matcher (https://github.com/naver/mast3r) from a local checkpoint, e.g.
    ``MASt3R_ViTLarge_BaseDecoder_512_catmlpdpt_metric.pth``; needs the ``mast3r`` package (with its ``dust3r``).
    Returns reciprocal nearest-neighbour matches of the two images' local descriptors, in input pixels."""

    name = "mast3r"

    def __init__(self, checkpoint, device: str = "cpu", size: int = 512, max_matches: int = 5000):
        p = require_checkpoint(
            checkpoint,
            "matcher 'mast3r'",
            "a MASt3R checkpoint (e.g. MASt3R_ViTLarge_BaseDecoder_512_catmlpdpt_metric.pth)",
            "https://github.com/naver/mast3r",
            "--mast3r-checkpoint /path/to/file",
        )
        try:
            from mast3r.model import AsymmetricMASt3R
        except ImportError as e:
            raise DropsError(
                "matcher 'mast3r' needs the Python package 'mast3r' (install it from "
                f"https://github.com/naver/mast3r, e.g. `pip install -e <clone>`): {e}"
            ) from e
        self.model = AsymmetricMASt3R.from_pretrained(str(p)).to(device).eval()
        self.device, self.size, self.max_matches = device, size, max_matches

    def __call__(self, img_a, mask_a, img_b, mask_b) -> Matches:
        import torch
        from dust3r.inference import inference
        from dust3r.utils.image import load_images
        from mast3r.fast_nn import fast_reciprocal_NNs

        with tempfile.TemporaryDirectory() as d:
            paths = []
            for i, im in enumerate((img_a, img_b)):
                paths.append(f"{d}/{i}.png")
                cv2.imwrite(paths[-1], im[:, :, ::-1])
            images = load_images(paths, size=self.size, verbose=False)
        with torch.inference_mode():
            out = inference([tuple(images)], self.model, self.device, batch_size=1, verbose=False)
        desc1 = out["pred1"]["desc"].squeeze(0).detach()
        desc2 = out["pred2"]["desc"].squeeze(0).detach()
        xa, xb = fast_reciprocal_NNs(
            desc1, desc2, subsample_or_initxy1=8, device=self.device, dist="dot", block_size=2**13
        )
        # network pixels → input pixels: dust3r's load_images scales the long side to ``size`` (W', H'), then
        # centre-crops to multiples of 16 around (W' // 2, H' // 2)
        res = []
        for xy, img in zip((xa, xb), (img_a, img_b)):
            H, W = img.shape[:2]
            f = self.size / max(W, H)
            Ws, Hs = int(round(W * f)), int(round(H * f))
            cx, cy = Ws // 2, Hs // 2
            off = np.array([cx - ((2 * cx) // 16) * 8, cy - ((2 * cy) // 16) * 8], dtype=np.float64)
            res.append((np.asarray(xy, dtype=np.float64) + off + 0.5) / np.array([Ws / W, Hs / H]) - 0.5)
        a, b = res
        keep = np.ones(len(a), dtype=bool)
        for xy, m in ((a, mask_a), (b, mask_b)):
            if m is not None:
                ij = np.clip(np.round(xy).astype(int), 0, np.array(m.shape[::-1]) - 1)
                keep &= m[ij[:, 1], ij[:, 0]]
        a, b = a[keep][: self.max_matches], b[keep][: self.max_matches]
        return Matches(a, b, np.ones(len(a)))


def make_matcher(name: str = "sift", checkpoint=None, device: str = "cpu"):
    """``"sift"`` (default, CPU) or ``"mast3r"`` (needs ``checkpoint``)."""
    if name == "sift":
        return SiftMatcher()
    if name == "mast3r":
        return Mast3rMatcher(checkpoint, device=device)
    raise DropsError(f"unknown matcher {name!r} (expected 'sift' or 'mast3r')")

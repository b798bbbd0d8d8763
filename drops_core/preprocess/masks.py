"""Foreground masks: the ``masks`` stage's video providers (:data:`MASKS`) and its pre-scan masks; without a
learned model, flow propagation from a first mask (or box) refined by GrabCut, and background-colour keying for
views of a known plain background.

Masks are [H, W] float32 in [0, 1] (1 = object); images [H, W, 3] uint8 RGB; boxes (x0, y0, x1, y1) pixels.
"""

from __future__ import annotations

import cv2
import numpy as np

from drops_core.errors import InputError
from drops_core.params.masks import Params as MasksParams
from drops_core.preprocess import flow as flow_ops
from drops_core.registry import Registry

MASKS = Registry("masks")


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two masks (> 0.5 = object); 1.0 when both are empty."""
    a, b = np.asarray(a) > 0.5, np.asarray(b) > 0.5
    u = np.logical_or(a, b).sum()
    return 1.0 if u == 0 else float(np.logical_and(a, b).sum() / u)


def grabcut_refine(image: np.ndarray, prior: np.ndarray, band: int = 3, iterations: int = 3) -> np.ndarray:
    """Refine a rough mask ``prior`` ([H, W] in [0, 1]) on ``image`` with GrabCut: pixels ``band`` px inside the
    prior's boundary are sure object, ``band`` px outside sure background, the band between is decided by GrabCut's
    colour models. Returns [H, W] bool (the prior thresholded if GrabCut cannot run, e.g. an empty prior)."""
    m = np.asarray(prior) > 0.5
    if m.sum() < 4 or (~m).sum() < 4:
        return m
    k = np.ones((2 * band + 1,) * 2, np.uint8)
    sure_fg = cv2.erode(m.astype(np.uint8), k) > 0
    maybe = cv2.dilate(m.astype(np.uint8), k) > 0
    gc = np.full(m.shape, cv2.GC_BGD, np.uint8)
    gc[maybe] = cv2.GC_PR_BGD
    gc[m] = cv2.GC_PR_FGD
    gc[sure_fg] = cv2.GC_FGD
    if not (gc == cv2.GC_FGD).any():
        gc[m] = cv2.GC_FGD
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    img = np.ascontiguousarray(image[:, :, ::-1])  # GrabCut is colour-space agnostic; BGR by habit
    try:
        cv2.grabCut(img, gc, None, bgd, fgd, iterations, cv2.GC_INIT_WITH_MASK)
    except cv2.error:
        return m
    return (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)


def mask_from_box(image: np.ndarray, box, iterations: int = 5) -> np.ndarray:
    """GrabCut segmentation of the object inside ``box`` (x0, y0, x1, y1) pixels → [H, W] bool."""
    x0, y0, x1, y1 = [int(round(v)) for v in box]
    gc = np.zeros(image.shape[:2], np.uint8)
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.grabCut(
        np.ascontiguousarray(image[:, :, ::-1]),
        gc,
        (x0, y0, x1 - x0, y1 - y0),
        bgd,
        fgd,
        iterations,
        cv2.GC_INIT_WITH_RECT,
    )
    return (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)


def mask_from_background(image: np.ndarray, background, tol: float = 0.08, refine: bool = True) -> np.ndarray:
    """Key out a plain background colour (``background`` RGB in [0, 1]): pixels further than ``tol`` (max channel
    difference, [0, 1]) are object; the largest connected component is kept, holes filled, then GrabCut-refined."""
    img = image.astype(np.float32) / 255.0
    d = np.abs(img - np.asarray(background, np.float32)[None, None]).max(axis=2)
    m = (d > tol).astype(np.uint8)
    m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m)
    if n > 1:
        m = (lab == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))).astype(np.uint8)
    filled = m.copy()
    ff = np.zeros((m.shape[0] + 2, m.shape[1] + 2), np.uint8)
    cv2.floodFill(filled, ff, (0, 0), 1)
    m = m | (1 - filled)
    return grabcut_refine(image, m.astype(np.float32)) if refine else m > 0


def propagate_masks(
    frames,
    first_mask: np.ndarray,
    method: str = MasksParams.flow_method,
    refine: bool = MasksParams.refine,
    band: int = 3,
    progress=None,
):
    """Propagate ``first_mask`` ([H, W], frame 0) through ``frames`` (T [H, W, 3] uint8).

    Each frame's prior is the previous mask backward-warped with the flow t→t−1; GrabCut (``refine``) snaps it to
    the image. Confidence per frame is the IoU between the flow prior and the refined mask times the fraction of
    the prior's pixels whose flow is forward–backward consistent (1 = flow and colour agree everywhere).
    ``method``: the dense flow (drops_core.preprocess.flow); its and ``refine``'s defaults are the masks stage's.
    Returns (masks [T, H, W] float32 in {0, 1}, confidence [T] float32)."""
    flow = flow_ops.FlowEstimator(method)
    T = len(frames)
    out = np.zeros((T,) + first_mask.shape, np.float32)
    out[0] = np.asarray(first_mask, np.float32) > 0.5
    conf = np.ones(T, np.float32)
    steps = range(1, T)
    for t in progress(steps, total=T - 1, desc="masks") if progress else steps:
        f_back = flow(frames[t], frames[t - 1])  # t → t−1
        f_fwd = flow(frames[t - 1], frames[t])
        prior = flow_ops.backward_warp(out[t - 1], f_back)  # soft [H, W]
        m = grabcut_refine(frames[t], prior, band=band) if refine else prior > 0.5
        if refine and iou(m, prior) < 0.5:  # GrabCut ran away (e.g. object colour ≈ background): keep the prior
            m = prior > 0.5
        # forward–backward consistency of the flow on the prior's support
        h, w = prior.shape
        ys, xs = np.nonzero(prior > 0.5)
        if len(xs):
            pts = np.stack([xs, ys], 1).astype(np.float32)
            back, err, disp = flow_ops.forward_backward_error(pts, f_back, f_fwd)
            fb = float(flow_ops.fb_consistent(err, disp).mean())
        else:
            fb = 0.0
        out[t] = m
        conf[t] = iou(m, prior) * fb
    return out, conf


# --- the masks stage: video providers (views, Params, device, log, progress) → (masks, confidence [T], source) ----
def _scene_masks(views):
    return [v.load_mask().astype(np.float32) for v in views], np.ones(len(views), np.float32), "scene"


def first_mask(view0, cfg: MasksParams):
    """Frame 0's mask to propagate: GrabCut inside ``first_box`` when given, else the scene's → (mask, source)."""
    if cfg.first_box is not None:
        return mask_from_box(view0.load_image(), cfg.first_box).astype(np.float32), "box"
    if view0.mask is None:
        raise InputError(
            f"masks provider '{cfg.provider}' needs frame 0's video mask (scene row "
            f"video/{view0.frame}/{view0.view} has none) or a box: --set masks.first_box=[x0,y0,x1,y1]"
        )
    return view0.load_mask().astype(np.float32), "scene"


@MASKS.register("scene")
def scene_video_masks(views, cfg: MasksParams, device, log, progress):
    """The scene's masks (every video frame must have one)."""
    if not all(v.mask is not None for v in views):
        raise InputError("masks provider 'scene': the scene lacks video masks; use provider auto/flow/sam2")
    return _scene_masks(views)


@MASKS.register("flow")
def flow_video_masks(views, cfg: MasksParams, device, log, progress):
    """Frame 0's mask (:func:`first_mask`) propagated by :func:`propagate_masks`."""
    frames = [v.load_image() for v in views]
    first, src = first_mask(views[0], cfg)
    out, conf = propagate_masks(frames, first, method=cfg.flow_method, refine=cfg.refine, progress=progress)
    return list(out), conf, f"flow (first mask from {src})"


@MASKS.register("sam2")
def sam2_masks(views, cfg: MasksParams, device, log, progress):
    """The SAM2 video predictor from ``sam2_checkpoint``, prompted with frame 0's mask (:func:`first_mask`)."""
    from drops_core.preprocess import adapters

    frames = [v.load_image() for v in views]
    first, _ = first_mask(views[0], cfg)
    out = adapters.sam2_video_masks(frames, first, cfg.sam2_checkpoint, cfg.sam2_config, device)
    return list(out), np.ones(len(views), np.float32), "sam2"


@MASKS.register("auto")
def auto_video_masks(views, cfg: MasksParams, device, log, progress):
    """The scene's masks when every video frame has one, else ``flow`` (with a warning)."""
    if all(v.mask is not None for v in views):
        return _scene_masks(views)
    log.warning(
        "masks: the scene has no masks for every video frame; propagating frame 0's mask by "
        "optical flow (provider flow)"
    )
    return flow_video_masks(views, cfg, device, log, progress)


def prescan_masks(views, background, scene_only: bool, log, progress):
    """Pre-scan masks: the scene's when every view has one; otherwise (unless ``scene_only``: an error) the plain
    ``background`` colour keyed out of the views without one → (masks, confidence, source)."""
    if all(v.mask is not None for v in views):
        return _scene_masks(views)
    if scene_only:
        raise InputError("masks provider 'scene': the scene lacks pre-scan masks; use provider auto/flow")
    if background is None:
        raise InputError(
            "masks: the scene has no pre-scan masks and no plain background colour to key out; add "
            "masks to cameras.parquet or use provider sam2"
        )
    log.warning("masks: no pre-scan masks in the scene; keying out the plain background %s", background)
    out = [
        v.load_mask().astype(np.float32)
        if v.mask is not None
        else mask_from_background(v.load_image(), background).astype(np.float32)
        for v in progress(views, desc="masks prescan")
    ]
    return out, np.ones(len(views), np.float32), "background key"

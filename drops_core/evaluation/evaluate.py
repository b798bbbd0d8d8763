"""Evaluate a fitted DynamicModel on a scene: novel-view quality on the views of a split (the test cameras) and 3D
tracking vs GT tracks. Params: :class:`drops_core.params.evaluate.Params`.

Per view (rendered at its frame over the scene background, black if the scene has none):
``psnr`` / ``ssim`` = masked PSNR / SSIM with the view's GT mask (see :mod:`drops_core.metrics.image`), ``psnr_full``
/ ``ssim_full`` on the full image, ``lpips`` masked LPIPS and ``clip`` CLIP score when their checkpoints are
configured (:mod:`drops_core.metrics.learned`). Scene values are means over views (NaN views, e.g. an empty mask,
excluded). Tracking: :mod:`drops_core.metrics.tracking`, candidates = Gaussians with ``fg >= track_fg_threshold``.
A metric that cannot be computed (no checkpoint, no views, no GT tracks, no visibility) is the string
``"unavailable"``: never a number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from drops_core.dynamic import DynamicModel
from drops_core.evaluation.ceilings import motion_oracle_model, static_model
from drops_core.metrics.image import masked_psnr, masked_ssim, psnr, ssim_map
from drops_core.metrics.learned import UNAVAILABLE, load_learned
from drops_core.metrics.tracking import tracking_metrics
from drops_core.novel_view import render_model
from drops_core.params.evaluate import Params

DEFINITIONS = {
    "psnr": "masked PSNR (dB): 10 log10(1/MSE), MSE over GT-mask pixels x channels, images in [0,1]; mean over views",
    "ssim": "masked SSIM: mean over GT-mask pixels of the SSIM map (Gaussian window sigma=1.5, population "
    "covariance, data range 1, skimage-equivalent, 5 px border excluded); mean over views",
    "psnr_full": "PSNR (dB) over the full image; mean over views",
    "ssim_full": "SSIM over the full image (= skimage structural_similarity); mean over views",
    "lpips": "masked LPIPS-AlexNet v0.1: mean of the spatial LPIPS map over GT-mask pixels; mean over views",
    "clip": "CLIP score: cosine similarity of CLIP image embeddings of render and GT (full images); mean over views",
    "epe": "3D end-point error (m) over all (track, frame) cells, occluded included; track = trajectory of the "
    "Gaussian nearest the GT track's first-frame position",
    "delta_0.05": "fraction of (track, frame) cells with error < 0.05 m, all frames",
    "delta_0.1": "fraction of (track, frame) cells with error < 0.1 m, all frames",
    "*_vis": "the same over the frames the GT marks visible",
    "ceilings": "the same metrics for reference models with this canonical model: static = no motion; "
    "motion_oracle = each Gaussian follows the rigid motion of its nearest GT tracks (needs GT tracks)",
}

VIEW_COLUMNS = ("split", "view", "frame", "psnr", "ssim", "psnr_full", "ssim_full", "lpips", "clip", "mask_fraction")


@dataclass
class Evaluation:
    metrics: dict  # JSON-ready (non-finite → None; unavailable → "unavailable")
    per_view: dict  # VIEW_COLUMNS → list
    per_frame: dict | None  # tracking per frame (frame, epe_all, delta_0.05_all, ..., n_all[, *_vis]) or None
    previews: list = field(default_factory=list)  # [(stem, render [H,W,3], gt [H,W,3])]


def _mean(values) -> float | str:
    v = [x for x in values if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return float(np.mean(v)) if v else UNAVAILABLE


def json_ready(d):
    """Replace NaN/inf floats by None, numpy scalars by Python ones (recursively)."""
    if isinstance(d, dict):
        return {k: json_ready(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [json_ready(v) for v in d]
    if isinstance(d, (np.floating, float)):
        return float(d) if math.isfinite(d) else None
    if isinstance(d, np.integer):
        return int(d)
    return d


def _view_rows(
    model: DynamicModel,
    views,
    bg,
    backend: str,
    learned=(None, None),
    progress=None,
    desc="evaluate",
    keep_previews=frozenset(),
):
    """Render every view at its frame; per-view metric columns (VIEW_COLUMNS) and the previews of ``keep_previews``."""
    lp, clip = learned
    cols = {c: [] for c in VIEW_COLUMNS}
    previews = []
    it = views if progress is None else progress(views, total=len(views), desc=desc)
    for i, v in enumerate(it):
        r = render_model(model, v.camera, v.frame, background=bg, backend=backend)
        gt = v.load_image_float()
        mask = v.load_mask()
        smap = ssim_map(r.rgb, gt, padding="valid", arithmetic="scipy")
        row = {
            "split": v.split,
            "view": v.view,
            "frame": v.frame,
            "psnr_full": psnr(r.rgb, gt),
            "ssim_full": float(smap.mean()),
        }
        if mask is not None:
            row.update(
                psnr=masked_psnr(r.rgb, gt, mask),
                ssim=masked_ssim(r.rgb, gt, mask, smap),
                mask_fraction=float(mask.mean()),
            )
        else:
            row.update(psnr=float("nan"), ssim=float("nan"), mask_fraction=float("nan"))
        row["lpips"] = lp.score(r.rgb, gt, mask) if lp is not None else None
        row["clip"] = clip.score(r.rgb, gt) if clip is not None else None
        for c in VIEW_COLUMNS:
            cols[c].append(row[c])
        if i in keep_previews:
            previews.append((f"{v.split}_{v.view:03d}_{v.frame:04d}", r.rgb, gt))
    return cols, previews


TRACK_KEYS = ("epe", "delta_0.05", "delta_0.1")


def _tracking(model: DynamicModel, gt_tracks, fg_threshold: float):
    """(summary metrics, per-frame columns or None) of ``model`` against the GT tracks (None = unavailable)."""
    m = {}
    if gt_tracks is None:
        for k in TRACK_KEYS:
            m[k] = m[k + "_vis"] = UNAVAILABLE
        m["num_tracks"] = 0
        return m, None
    xyz, vis, _ids = gt_tracks
    cand = model.canonical.fg.detach().cpu().numpy() >= fg_threshold
    res = tracking_metrics(xyz, vis, model.means.detach().cpu().numpy(), candidates=cand)
    for k in TRACK_KEYS:
        m[k] = res.summary[f"{k}_all"]
        m[k + "_vis"] = res.summary.get(f"{k}_vis", UNAVAILABLE)
    m["num_tracks"] = res.summary["num_tracks"]
    m["num_track_cells"] = res.summary["num_cells_all"]
    return m, res.per_frame


def _ceilings(model: DynamicModel, views, bg, gt_tracks, cfg: Params, cols, per_frame, progress=None) -> dict:
    """Metrics of the reference models (:mod:`drops_core.evaluation.ceilings`); their per-view PSNR is added to
    ``cols`` as ``psnr_<name>`` and their per-frame EPE to ``per_frame`` as ``epe_all_<name>`` (in place)."""
    refs = {"static": static_model(model)}
    if gt_tracks is not None:
        refs["motion_oracle"] = motion_oracle_model(model, gt_tracks[0])
    out = {}
    for name, ref in refs.items():
        ref_cols, _ = _view_rows(ref, views, bg, cfg.backend, progress=progress, desc=f"evaluate ({name})")
        out[name] = {k: _mean(ref_cols[k]) for k in ("psnr", "ssim", "psnr_full", "ssim_full")}
        track_m, track_pf = _tracking(ref, gt_tracks, cfg.track_fg_threshold)
        out[name].update({k: track_m[k] for k in TRACK_KEYS})
        cols[f"psnr_{name}"] = ref_cols["psnr"]
        if per_frame is not None and track_pf is not None:
            per_frame[f"epe_all_{name}"] = track_pf["epe_all"]
    return out


def evaluate_model(model: DynamicModel, scene, cfg: Params, device="cpu", progress=None, log=None) -> Evaluation:
    """Every metric of the module docstring for ``model`` on ``scene``'s ``cfg.split`` views (and GT tracks); with
    ``cfg.ceilings`` the same for the static and motion-oracle references (``metrics["ceilings"]``)."""
    learned = load_learned(cfg.lpips_checkpoint, cfg.clip_checkpoint, device)
    views = [v for v in scene.split(cfg.split) if v.frame < model.num_frames]
    skipped = len(scene.split(cfg.split)) - len(views)
    if skipped and log:
        log.warning(
            "evaluate: %d %s view(s) lie beyond the model's %d frames; skipped", skipped, cfg.split, model.num_frames
        )
    bg = scene.background if scene.background is not None else (0.0, 0.0, 0.0)
    n_prev = cfg.num_previews
    pick = set(np.linspace(0, len(views) - 1, min(n_prev, len(views))).round().astype(int).tolist()) if views else set()
    cols, previews = _view_rows(model, views, bg, cfg.backend, learned, progress, keep_previews=frozenset(pick))

    m = {"scene": scene.name, "split": cfg.split, "num_views": len(views)}
    for k in ("psnr", "ssim", "psnr_full", "ssim_full"):
        m[k] = _mean(cols[k])
    m["lpips"] = _mean(cols["lpips"]) if learned[0] is not None else UNAVAILABLE
    m["clip"] = _mean(cols["clip"]) if learned[1] is not None else UNAVAILABLE
    gt_tracks = scene.load_gt_tracks()
    track_m, per_frame = _tracking(model, gt_tracks, cfg.track_fg_threshold)
    m.update(track_m)
    if cfg.ceilings:
        m["ceilings"] = _ceilings(model, views, bg, gt_tracks, cfg, cols, per_frame, progress)
    m["definitions"] = DEFINITIONS
    return Evaluation(json_ready(m), cols, per_frame, previews)

"""MotionObjective: the DRoPS motion-fit objective of one frame (paper Sec. 3.3), its weights and their schedules.

The objective holds what the loss terms need besides the model's output: the loss weights and their schedules, the
rendered splats (:class:`~drops_core.motion.setup.Splats`), the neighbour structures of the regularisers
(:class:`~drops_core.motion.setup.NeighbourSets`) and the detached reference poses of the track terms (one per query
frame). It owns no optimiser and no RNG: the trainer (drops_core.motion.trainer) draws the frame and the
de-duplication set and asks :meth:`MotionObjective.terms` for the unweighted terms, in this order: l1, ssim, depth,
silhouette (the rendered frame), anchor, track, reproj (the track rendering), coarse_iso, dense_iso, rigid (the
regularisers), temporal. Each term is one function of drops_core.motion.losses.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict

import torch
from torch import Tensor

from drops_core.canonical_grids import CanonicalGrids
from drops_core.metrics.image import ssim
from drops_core.params.dmp_fit import Params

from .base import MotionModel
from .deform import deform
from .frames import FrameData
from .losses import (
    anchor_loss,
    coarse_isometry_loss,
    dense_isometry_loss,
    depth_loss,
    photometric_loss,
    reprojected_depth_loss,
    rigidity_loss,
    sample_map,
    silhouette_loss,
    temporal_loss,
    track_loss,
)
from .tracks import predicted_tracks, render_track_features


def cosine_ramp(step: int, total_steps: int) -> float:
    """1 at step 0, falling as a cosine to 0 at step ``total_steps`` − 1 (and after); 1 for a fit of no steps."""
    if not total_steps:
        return 1.0
    return 0.5 * (1.0 + math.cos(math.pi * min(step / max(total_steps - 1, 1), 1.0)))


def track_scale_pixels(track_scale: float | str, image_size: tuple[int, int] | None) -> float:
    """The divisor of the track errors (pixels): ``track_scale`` itself, or for "image" max(H, W) of ``image_size``
    [H, W] of the video, as Shape-of-Motion (whose track rendering the paper adopts) normalises its 2D track loss."""
    if track_scale != "image":
        return float(track_scale)
    if image_size is None:
        raise ValueError("track_scale 'image' needs the image size of the video")
    return float(max(image_size))


class MotionObjective:
    """The weighted terms of one frame for ``model``; ``terms(frame, render_fn, step, active) -> {name: Tensor}``.

    ``config``: the stage's params (drops_core.params.dmp_fit.Params); read here: ``weights`` (0 disables a term;
    "anchor", on the steps that refresh the reference, ties the frame-0 pose to the canonical model with a frame-0
    pass that has gradient), ``anneal`` and ``iterations`` (each weight decays from its value to value *
    anneal.<term> over the fit, cosine by step: a function of the step, so a resumed fit is exact),
    ``track_scale`` (resolved with ``image_size`` [H, W], :func:`track_scale_pixels`) and ``reference_refresh``
    (with a detached reference, the frame-0 pose of the track rendering is recomputed only every this many steps;
    it changes slowly, and a checkpoint interval that is a multiple of it keeps resumption exact).
    ``splats``: colours / scales / opacities of the rendered Gaussians; ``neighbours``: the regularisers'
    structures; ``length_scale``: the unit of the isometry distances and of the anchor (metres).
    Options: photometric_mask (L1/SSIM inside the GT mask only), detach_reference (the frame-0 pose of the track
    rendering without gradient: one network pass less per step), alpha_thresh (rendered alpha above which a pixel
    counts as covered: depth loss, track queries).
    """

    def __init__(
        self,
        model: MotionModel,
        grids: CanonicalGrids,
        splats,
        neighbours,
        config: Params,
        length_scale: float,
        image_size: tuple[int, int] | None = None,
        *,
        photometric_mask: bool = False,
        detach_reference: bool = True,
        alpha_thresh: float = 0.5,
    ):
        self.model, self.grids, self.splats, self.neighbours = model, grids, splats, neighbours
        self.weights = asdict(config.weights)
        self.anneal = {term: float(f) for term, f in asdict(config.anneal).items() if f != 1.0}
        self.total_steps = int(config.iterations)
        self.track_scale = track_scale_pixels(config.track_scale, image_size)
        self.reference_refresh = max(1, int(config.reference_refresh))
        self.length_scale = float(length_scale)
        self.photometric_mask = bool(photometric_mask)
        self.detach_reference, self.alpha_thresh = bool(detach_reference), float(alpha_thresh)
        self._references: dict[int, tuple] = {}  # query frame -> (refresh window, means, quats) when detached

    def current_weights(self, step: int) -> dict[str, float]:
        """The loss weights at ``step`` (``anneal`` applied)."""
        c = cosine_ramp(step, self.total_steps)
        return {
            k: w * (f + (1.0 - f) * c) if (f := self.anneal.get(k)) is not None else w for k, w in self.weights.items()
        }

    def terms(self, frame: FrameData, render_fn: Callable, step: int, active: Tensor) -> dict[str, Tensor]:
        """The unweighted terms of frame ``frame.t`` at fit step ``step``, rendering the Gaussians ``active`` [N]
        bool (one de-duplication set)."""
        model = self.model
        active = active.nonzero().squeeze(1)  # [n] ids: one lookup per step, gathered with index_select below
        dq, translation = model.forward_frame(frame.t)  # [N, 4], [N, 3]
        means_t, quats_t = deform(model.canon_means, model.canon_quats, dq, translation, center=model.center)
        out: dict[str, Tensor] = {}
        out.update(self.image_terms(frame, render_fn, means_t, quats_t, active))
        if self.weights["anchor"] and step % self.reference_refresh == 0:
            out["anchor"] = self.anchor_term(step)
        out.update(self.track_terms(frame, render_fn, means_t, quats_t, active, step))
        out.update(self.regulariser_terms(means_t, dq))
        if self.weights["temporal"]:
            out["temporal"] = self.temporal_term(frame.t, means_t)
        return out

    def render(self, render_fn, means, quats, active, K, w2c, W, H, background=None):
        """The Gaussians ``active`` [n] (ids) at (means, quats) with the objective's splats, seen by camera (K,
        w2c)."""
        s = self.splats
        return render_fn(
            means.index_select(0, active),
            quats.index_select(0, active),
            s.scales.index_select(0, active),
            s.opacities.index_select(0, active),
            s.colors.index_select(0, active),
            K,
            w2c,
            W,
            H,
            background=background,
        )

    def image_terms(self, frame: FrameData, render_fn, means_t, quats_t, active) -> dict[str, Tensor]:
        """L1, SSIM, depth and silhouette of the frame rendered at its pose (the enabled ones)."""
        w, out = self.weights, {}
        if not (w["l1"] or w["ssim"] or w["depth"] or w["silhouette"]):
            return out
        H, W = frame.image.shape[:2]
        rendered = self.render(render_fn, means_t, quats_t, active, frame.K, frame.w2c, W, H, frame.background)
        pred = rendered.features[0]  # [H, W, 3]
        pmask = frame.mask if (self.photometric_mask and frame.mask is not None) else None
        if w["l1"] or w["ssim"]:
            out["l1"] = photometric_loss(pred, frame.image, pmask, ssim_weight=0.0)
            if w["ssim"]:
                out["ssim"] = 1.0 - ssim(pred, frame.image, mask=pmask)
        if w["depth"] and frame.depth is not None and frame.mask is not None:
            region = frame.mask if frame.depth_edges is None else frame.mask & ~frame.depth_edges
            out["depth"] = depth_loss(rendered.depth[0], frame.depth, rendered.alpha[0], region, self.alpha_thresh)
        if w["silhouette"] and frame.mask is not None:
            out["silhouette"] = silhouette_loss(rendered.alpha[0], frame.mask)
        return out

    def track_terms(self, frame: FrameData, render_fn, means_t, quats_t, active, step: int) -> dict[str, Tensor]:
        """The 2D track error and the reprojected depth at frame t of every query: a query at frame q is the point
        that the model's pose at q, seen from camera q, renders at the query pixel (its detached reference pose,
        :meth:`reference_pose`), carried to its position at t and projected by camera t."""
        w, out = self.weights, {}
        if not ((w["track"] or w["reproj"]) and frame.query_xy is not None and frame.video_K is not None):
            return out
        xy, z, covered = self._predicted_tracks(frame, render_fn, means_t, quats_t, active, step)
        usable = covered if frame.visible is None else covered & frame.visible.bool()
        if w["track"] and frame.track_xy is not None:
            out["track"] = track_loss(xy, frame.track_xy, usable, frame.confidence, scale=self.track_scale)
        if w["reproj"] and frame.depth is not None and frame.track_xy is not None:
            out["reproj"] = reprojected_depth_loss(z, frame.depth, frame.track_xy, usable, frame.confidence)
        return out

    def _predicted_tracks(self, frame: FrameData, render_fn, means_t, quats_t, active, step: int):
        """(xy [K, 2] pixels at t, z [K] camera-t depth, covered [K] bool) of every query: one track rendering per
        query frame. A query the model does not cover at its frame (rendered alpha <= alpha_thresh) has no point to
        move: it is marked uncovered instead of projecting an empty (zero) feature."""
        if len(frame.query_frames) == 1:  # one query frame: no grouping
            return self._render_group(
                frame, frame.query_frames[0], frame.query_xy, render_fn, means_t, quats_t, active, step
            )
        K = frame.query_xy.shape[0]
        xy = frame.query_xy.new_zeros(K, 2)
        z = frame.query_xy.new_zeros(K)
        covered = torch.zeros(K, dtype=torch.bool, device=frame.query_xy.device)
        for q in frame.query_frames:
            sel = frame.query_frame == q  # [K]
            if frame.visible is not None and not bool(frame.visible[sel].any()):
                continue  # no track of this query frame is seen at t: nothing to compare
            xy_q, z_q, cov_q = self._render_group(
                frame, q, frame.query_xy[sel], render_fn, means_t, quats_t, active, step
            )
            xy, z, covered = xy.index_put((sel,), xy_q), z.index_put((sel,), z_q), covered.index_put((sel,), cov_q)
        return xy, z, covered

    def _render_group(self, frame: FrameData, q: int, query_xy, render_fn, means_t, quats_t, active, step: int):
        """The track rendering of the queries ``query_xy`` [k, 2] of query frame ``q`` (see :meth:`track_terms`)."""
        means_q, quats_q = self._reference_for(q, frame, means_t, quats_t, step)
        H, W = frame.image.shape[:2]
        s = self.splats
        fmap, amap = render_track_features(
            render_fn,
            means_q.index_select(0, active),
            quats_q.index_select(0, active),
            s.scales.index_select(0, active),
            s.opacities.index_select(0, active),
            means_t.index_select(0, active),
            frame.video_K[q],
            frame.video_w2c[q],
            frame.w2c,
            W,
            H,
        )
        xy, z = predicted_tracks(fmap, frame.K, query_xy)
        covered = sample_map(amap, query_xy).reshape(-1).detach() > self.alpha_thresh  # [k]
        return xy, z, covered

    def regulariser_terms(self, means_t: Tensor, dq: Tensor) -> dict[str, Tensor]:
        """Coarse and dense isometry of the posed means, rigidity of the rotations (on the neighbour structures)."""
        w, nb, canon, out = self.weights, self.neighbours, self.model.canon_means, {}
        if w["coarse_iso"] and nb.coarse is not None:
            out["coarse_iso"] = coarse_isometry_loss(canon, means_t, nb.coarse, nb.d0["coarse"])
        if w["dense_iso"] and nb.dense is not None:
            out["dense_iso"] = dense_isometry_loss(canon, means_t, nb.dense, nb.d0["dense"])
        if w["rigid"] and nb.coarse is not None:
            out["rigid"] = rigidity_loss(dq, nb.coarse)
        return out

    def temporal_term(self, t: int, means_t: Tensor) -> Tensor:
        """Frame t's positions against the mean of its neighbouring frames' (computed without gradient)."""
        with torch.no_grad():
            before = self.model.deformed(t - 1)[0] if t > 0 else None
            after = self.model.deformed(t + 1)[0] if t + 1 < self.model.num_frames else None
        return temporal_loss(means_t, before, after, self.length_scale)

    def anchor_term(self, step: int) -> Tensor:
        """The anchor term, from a frame-0 pass with gradient; it also serves as this step's detached reference
        pose of frame 0."""
        means_0, quats_0 = self.model.deformed(0)
        if self.detach_reference:
            self._references[0] = (self._window(step), means_0.detach(), quats_0.detach())
        return anchor_loss(means_0, self.model.canon_means, self.length_scale)

    def clear_references(self) -> None:
        """Forget the detached reference poses (after the model's motion was set from outside, e.g. a warm start
        or a diagnostic that loads a motion)."""
        self._references.clear()

    def _window(self, step: int) -> int:
        return step // self.reference_refresh

    def _reference_for(self, q: int, frame: FrameData, means_t, quats_t, step: int) -> tuple[Tensor, Tensor]:
        """The pose at query frame ``q`` the track rendering starts from: this frame's own pose (with gradient, when
        the reference is not detached and t = q), the detached cache, or a pass at q with gradient."""
        if frame.t == q and not self.detach_reference:
            return means_t, quats_t
        if self.detach_reference:
            return self.reference_pose(q, step)
        return self.model.deformed(q)

    def reference_pose(self, q: int, step: int) -> tuple[Tensor, Tensor]:
        """The pose at frame ``q`` without gradient, computed once per window of ``reference_refresh`` steps (the
        first time a step of the window asks for it; the anchor sets frame 0's at the window's first step). Windows
        start at multiples of ``reference_refresh``, as checkpoints do, so a resumed fit recomputes exactly what the
        uninterrupted one used."""
        ref = self._references.get(q)
        if ref is None or ref[0] != self._window(step):
            with torch.no_grad():
                means_q, quats_q = self.model.deformed(q)
            self._references[q] = ref = (self._window(step), means_q, quats_q)
        return ref[1], ref[2]

"""MotionTrainer: one optimisation step of the DRoPS motion fit (batch 1 = one frame).

The loop (drops_core.motion.fit.fit: how many iterations, logging, checkpoints) drives it; the trainer owns the
model, Adam, the loss weights and schedules, the neighbour structures and the RNG (de-duplication set sampling,
frame sampling), and can be saved/restored exactly. Its settings are the stage's params
(drops_core.params.dmp_fit.Params).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import torch
from torch import Tensor

from drops_core.formats.grids import CanonicalGrids
from drops_core.params.dmp_fit import Params
from drops_core.ssim import ssim

from .base import MotionModel
from .deform import deform
from .losses import (
    anchor_loss,
    coarse_isometry_loss,
    dense_isometry_loss,
    depth_loss,
    neighbour_distances,
    photometric_loss,
    reprojected_depth_loss,
    rigidity_loss,
    sample_map,
    track_loss,
)
from .neighbours import build_coarse_neighbours, build_dense_neighbours
from .tracks import predicted_tracks, render_track_features


@dataclass
class FrameData:
    """Supervision for frame t (scene pixel convention, OpenCV cameras, metres)."""

    t: int
    image: Tensor  # [H, W, 3] in [0, 1]
    K: Tensor  # [3, 3] camera t
    w2c: Tensor  # [4, 4] camera t
    mask: Tensor | None = None  # [H, W] bool GT foreground
    depth: Tensor | None = None  # [H, W] metres, 0 = invalid
    depth_edges: Tensor | None = None  # [H, W] bool: depth discontinuities, left out of the depth loss
    K_ref: Tensor | None = None  # [3, 3] reference camera (frame 0); None -> skip tracks
    w2c_ref: Tensor | None = None  # [4, 4]
    query_xy: Tensor | None = None  # [K, 2] query pixels at the reference frame
    track_xy: Tensor | None = None  # [K, 2] tracked pixels at frame t
    visible: Tensor | None = None  # [K] bool
    confidence: Tensor | None = None  # [K] in [0, 1]
    background: Tensor | None = None  # [3] render background (None = black)


def track_scale_pixels(track_scale: float | str, image_size: tuple[int, int] | None) -> float:
    """The divisor of the track errors (pixels): ``track_scale`` itself, or for "image" max(H, W) of ``image_size``
    [H, W] of the video, as Shape-of-Motion (whose track rendering the paper adopts) normalises its 2D track loss."""
    if track_scale != "image":
        return float(track_scale)
    if image_size is None:
        raise ValueError("track_scale 'image' needs the image size of the video")
    return float(max(image_size))


class MotionTrainer:
    """Adam over ``model``; ``step(frame, render_fn) -> {loss name: float}``.

    ``config``: the stage's params (drops_core.params.dmp_fit.Params); the trainer reads ``weights`` (0 disables a
    term; "anchor", on the steps that refresh the reference, ties the frame-0 pose to the canonical model with a
    frame-0 pass that has gradient), ``lr``, ``seed``, ``opacity`` (the fixed canonical opacity where the grids
    carry none of their own), the neighbour structures' ``coarse_*``, ``dense_k`` and ``beta``, ``track_scale``
    (resolved with ``image_size`` [H, W], see :func:`track_scale_pixels`), ``reference_refresh`` and the schedules.
    reference_refresh: with a detached reference, recompute that frame-0 pose only every this many steps (1 =
    every step). It changes slowly, and a checkpoint interval that is a multiple of it keeps resumption exact.
    Schedules over ``iterations`` steps, functions of the step count (so a resumed fit is exact): the learning rate
    decays from ``lr`` to lr * lr_final_factor (cosine), and the weight of each term from its value to value *
    anneal.<term> (cosine; 1 = constant).
    Library options: length_scale: the unit of the isometry distances and of the dense beta (default: canonical
    bbox diagonal).  photometric_mask: restrict L1/SSIM to the GT mask.  detach_reference: compute the frame-0 pose
    for the track rendering without gradient (one network pass less per step).  alpha_thresh: rendered alpha above
    which a pixel counts as covered (depth loss, track queries).
    """

    def __init__(
        self,
        model: MotionModel,
        grids: CanonicalGrids,
        config: Params,
        image_size: tuple[int, int] | None = None,
        *,
        length_scale: float | None = None,
        photometric_mask: bool = False,
        detach_reference: bool = True,
        alpha_thresh: float = 0.5,
    ):
        self.model, self.grids = model, grids
        self.weights = asdict(config.weights)
        self.seed = int(config.seed)
        self.track_scale = track_scale_pixels(config.track_scale, image_size)
        self.photometric_mask = bool(photometric_mask)
        self.detach_reference, self.alpha_thresh = bool(detach_reference), float(alpha_thresh)
        self.reference_refresh = max(1, int(config.reference_refresh))
        self._reference = None  # (step it was computed at, means_0, quats_0) when detached
        self.generator = torch.Generator().manual_seed(self.seed)  # CPU RNG: dedup + frame sampling
        self.step_count = 0
        self.optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
        self.lr, self.total_steps = float(config.lr), int(config.iterations)
        self.lr_final_factor = float(config.lr_final_factor)
        self.anneal = {term: float(f) for term, f in asdict(config.anneal).items() if f != 1.0}
        self.length_scale = float(length_scale) if length_scale is not None else grids.bbox()[1]
        self._init_splats(float(config.opacity))
        self._init_neighbours(config)

    def _init_splats(self, opacity: float) -> None:
        """Colours, scales [N, 3] and opacities of the rendered Gaussians: the grids' own, else fixed values."""
        grids, dev = self.grids, self.model.canon_means.device
        num_gaussians = self.model.canon_means.shape[0]
        self.colors = (grids.flat_colors() if grids.colors is not None else torch.full((num_gaussians, 3), 0.5)).to(dev)
        flat_scales = (
            grids.flat_scales() if grids.scales is not None else torch.full((num_gaussians,), 0.01 * self.length_scale)
        )
        self.scales = flat_scales.to(dev)[:, None].expand(-1, 3).contiguous()  # [N, 3]
        flat_opacities = grids.flat_opacities()  # refined per Gaussian, or None
        self.opacities = (
            flat_opacities.to(dev).contiguous()
            if flat_opacities is not None
            else torch.full((num_gaussians,), opacity, device=dev)
        )

    def _init_neighbours(self, config: Params) -> None:
        """The coarse (isometry, rigidity) and dense (isometry) neighbour structures the weights need, and their
        canonical distances (constant: computed once, not every step)."""
        means, dev = self.model.canon_means, self.model.canon_means.device  # [N, 3]
        self.coarse = self.dense = None
        if self.weights["coarse_iso"] or self.weights["rigid"]:
            self.coarse = build_coarse_neighbours(
                means,
                features=self.grids.flat_features(),
                fraction=config.coarse_fraction,
                min_points=config.coarse_min_points,
                k_fraction=config.coarse_k_fraction,
                min_k=config.coarse_min_k,
                length_scale=self.length_scale,
                generator=torch.Generator().manual_seed(self.seed + 1),
            ).to(dev)
        if self.weights["dense_iso"]:
            self.dense = build_dense_neighbours(
                means, k=config.dense_k, beta=config.beta, length_scale=self.length_scale
            ).to(dev)
        self._d0 = {
            name: neighbour_distances(means, nb)
            for name, nb in (("coarse", self.coarse), ("dense", self.dense))
            if nb is not None
        }

    # -- sampling ------------------------------------------------------------------------
    def sample_frame(self) -> int:
        """Uniform random frame index from the trainer's RNG (part of the saved state)."""
        return int(torch.randint(self.model.num_frames, (1,), generator=self.generator))

    # -- one step ------------------------------------------------------------------------
    def _render(self, render_fn, means, quats, active, K, w2c, W, H, background):
        return render_fn(
            means[active],
            quats[active],
            self.scales[active],
            self.opacities[active],
            self.colors[active],
            K,
            w2c,
            W,
            H,
            background=background,
        )

    def losses(self, frame: FrameData, render_fn: Callable) -> dict[str, Tensor]:
        """The weighted-loss terms of one frame (unweighted values), for the current model.

        One de-duplication set is drawn from the trainer's RNG; the terms are, in this order: the photometric and
        depth terms of the rendered frame, the anchor, the track terms, the isometry and rigidity regularisers."""
        model = self.model
        _, active = self.grids.sample_dedup(self.generator)
        active = active.to(model.canon_means.device)
        dq, dt = model.forward_frame(frame.t)  # [N, 4], [N, 3]
        means_t, quats_t = deform(model.canon_means, model.canon_quats, dq, dt, center=model.center)
        out: dict[str, Tensor] = {}
        self._image_terms(out, frame, render_fn, means_t, quats_t, active)
        if self.weights["anchor"] and self.step_count % self.reference_refresh == 0:
            out["anchor"] = self._anchor()
        self._track_terms(out, frame, render_fn, means_t, quats_t, active)
        self._regulariser_terms(out, means_t, dq)
        return out

    def _image_terms(self, out: dict, frame: FrameData, render_fn, means_t, quats_t, active) -> None:
        """L1, SSIM and depth of the frame rendered at its pose (``out`` gets the enabled ones)."""
        w = self.weights
        if not (w["l1"] or w["ssim"] or w["depth"]):
            return
        H, W = frame.image.shape[:2]
        rendered = self._render(render_fn, means_t, quats_t, active, frame.K, frame.w2c, W, H, frame.background)
        pred = rendered.features[0]  # [H, W, 3]
        pmask = frame.mask if (self.photometric_mask and frame.mask is not None) else None
        if w["l1"] or w["ssim"]:
            out["l1"] = photometric_loss(pred, frame.image, pmask, ssim_weight=0.0)
            if w["ssim"]:
                out["ssim"] = 1.0 - ssim(pred, frame.image, mask=pmask)
        if w["depth"] and frame.depth is not None and frame.mask is not None:
            region = frame.mask if frame.depth_edges is None else frame.mask & ~frame.depth_edges
            out["depth"] = depth_loss(rendered.depth[0], frame.depth, rendered.alpha[0], region, self.alpha_thresh)

    def _track_terms(self, out: dict, frame: FrameData, render_fn, means_t, quats_t, active) -> None:
        """The 2D track error and the reprojected depth of the frame-0 points rendered at the query pixels."""
        w = self.weights
        if not ((w["track"] or w["reproj"]) and frame.query_xy is not None and frame.K_ref is not None):
            return
        if frame.t == 0 and not self.detach_reference:
            means_0, quats_0 = means_t, quats_t
        elif self.detach_reference:
            means_0, quats_0 = self._reference_pose()
        else:
            means_0, quats_0 = self.model.deformed(0)
        H, W = frame.image.shape[:2]
        fmap, amap = render_track_features(
            render_fn,
            means_0[active],
            quats_0[active],
            self.scales[active],
            self.opacities[active],
            means_t[active],
            frame.K_ref,
            frame.w2c_ref,
            frame.w2c,
            W,
            H,
        )
        xy, z = predicted_tracks(fmap, frame.K, frame.query_xy)
        # a query the model does not cover at frame 0 (rendered alpha <= alpha_thresh) has no point to move:
        # it is left out instead of projecting an empty (zero) feature
        covered = sample_map(amap, frame.query_xy).reshape(-1).detach() > self.alpha_thresh  # [K]
        usable = covered if frame.visible is None else covered & frame.visible.bool()
        if w["track"] and frame.track_xy is not None:
            out["track"] = track_loss(xy, frame.track_xy, usable, frame.confidence, scale=self.track_scale)
        if w["reproj"] and frame.depth is not None and frame.track_xy is not None:
            out["reproj"] = reprojected_depth_loss(z, frame.depth, frame.track_xy, usable, frame.confidence)

    def _regulariser_terms(self, out: dict, means_t: Tensor, dq: Tensor) -> None:
        """Coarse and dense isometry of the posed means, rigidity of the rotations (on the neighbour structures)."""
        w, canon = self.weights, self.model.canon_means
        if w["coarse_iso"] and self.coarse is not None:
            out["coarse_iso"] = coarse_isometry_loss(canon, means_t, self.coarse, self._d0["coarse"])
        if w["dense_iso"] and self.dense is not None:
            out["dense_iso"] = dense_isometry_loss(canon, means_t, self.dense, self._d0["dense"])
        if w["rigid"] and self.coarse is not None:
            out["rigid"] = rigidity_loss(dq, self.coarse)

    def _anchor(self) -> Tensor:
        """The anchor term, from a frame-0 pass with gradient; it also serves as this step's detached reference."""
        means_0, quats_0 = self.model.deformed(0)
        if self.detach_reference:
            self._reference = (self.step_count, means_0.detach(), quats_0.detach())
        return anchor_loss(means_0, self.model.canon_means, self.length_scale)

    def _reference_pose(self) -> tuple[Tensor, Tensor]:
        """Frame-0 pose without gradient, recomputed every ``reference_refresh`` steps (and after a resume)."""
        ref = self._reference
        if ref is None or (self.step_count % self.reference_refresh == 0 and ref[0] != self.step_count):
            with torch.no_grad():
                m0, q0 = self.model.deformed(0)
            self._reference = ref = (self.step_count, m0, q0)
        return ref[1], ref[2]

    def _progress(self) -> float:
        """Cosine ramp from 1 (first step) to 0 (last step of the ``total_steps`` = ``iterations`` of the fit); 1
        for a fit of no steps."""
        if not self.total_steps:
            return 1.0
        return 0.5 * (1.0 + math.cos(math.pi * min(self.step_count / max(self.total_steps - 1, 1), 1.0)))

    def current_weights(self) -> dict[str, float]:
        """The loss weights at the current step (``anneal`` applied)."""
        c = self._progress()
        return {
            k: w * (f + (1.0 - f) * c) if (f := self.anneal.get(k)) is not None else w for k, w in self.weights.items()
        }

    def current_lr(self) -> float:
        f = self.lr_final_factor
        return self.lr * (f + (1.0 - f) * self._progress())

    def step(self, frame: FrameData, render_fn: Callable) -> dict[str, float]:
        """One Adam step on frame ``frame.t``; returns the unweighted terms and "total" (weighted, this step's
        weights)."""
        self.model.train()
        self.optimizer.zero_grad(set_to_none=True)
        for group in self.optimizer.param_groups:
            group["lr"] = self.current_lr()
        terms = self.losses(frame, render_fn)
        weights = self.current_weights()
        total = sum(weights[k] * v for k, v in terms.items())
        if isinstance(total, Tensor) and total.requires_grad:
            total.backward()
            self.optimizer.step()
        self.step_count += 1
        rep = {k: float(v.detach()) for k, v in terms.items()}
        rep["total"] = float(total.detach()) if isinstance(total, Tensor) else float(total)
        return rep

    # -- exact resume --------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "step": self.step_count,
            "seed": self.seed,
            "weights": dict(self.weights),
        }

    def load_state_dict(self, state: dict) -> None:
        if int(state["seed"]) != self.seed:
            raise ValueError(
                f"checkpoint seed {state['seed']} != trainer seed {self.seed} "
                "(the coarse neighbour subset depends on it)"
            )
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
        self.step_count = int(state["step"])
        self.weights = dict(state["weights"])

"""Warm start of the motion fit: 2D tracks + video depth -> 3D tracks -> per-Gaussian rigid motion -> the model.

1. :func:`lift_tracks` back-projects every tracked pixel with the video depth of its frame (frame 0: the query
   pixel), weighted by the tracker's visibility and confidence; a pixel without valid depth or off the mask gets
   weight 0.
2. :func:`drops_core.motion.rigid.motion_from_tracks` gives every canonical Gaussian the rigid motion of its
   nearest lifted tracks (robust weighted Procrustes), frame by frame.
3. :func:`distill` regresses the motion model onto that motion (no rendering), before the photometric fit.

It assumes what the rest of the fit assumes: at frame 0 the object is in the pose of the pre-scan it was built from
(the tracks' frame-0 positions are compared with the canonical Gaussians; a track that frame 0 did not see, queried
at a later frame, is carried back to frame 0 by the motion the others give, :func:`canonical_sources`).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import torch
from scipy.spatial import cKDTree
from torch import Tensor

from drops_core.params.dmp_fit import Params

from .base import MotionModel
from .deform import deform
from .losses import sample_depth, sample_map
from .rigid import TrackMotion, motion_from_tracks

log = logging.getLogger("drops")


@dataclass
class Tracks3D:
    """xyz [T, K, 3] world metres (0 where unobserved), weight [T, K] in [0, 1] (0 = unobserved), query_frame [K]
    long: the frame each track was queried on (its position there is the lifted query pixel)."""

    xyz: Tensor
    weight: Tensor
    query_frame: Tensor


def _unproject(xy: Tensor, z: Tensor, K: Tensor, w2c: Tensor) -> Tensor:
    """Pixels xy [K, 2] (scene convention) at camera depth z [K] -> world points [K, 3]."""
    x = (xy[:, 0] - K[0, 2]) / K[0, 0] * z
    y = (xy[:, 1] - K[1, 2]) / K[1, 1] * z
    cam = torch.stack([x, y, z], -1)
    rot, t = w2c[:3, :3], w2c[:3, 3]
    return (cam - t) @ rot  # R^T (cam - t)


def _lift_frame(frame, xy: Tensor, trust: Tensor) -> tuple[Tensor, Tensor]:
    z, valid = sample_depth(frame.depth, xy)
    w = trust * valid.to(trust.dtype)
    if frame.mask is not None:
        w = w * (sample_map(frame.mask.to(xy.dtype), xy) > 0.5).to(w.dtype)
    return _unproject(xy, z, frame.K, frame.w2c), w


def _lift_queries(frames, query_frame: Tensor) -> tuple[Tensor, Tensor]:
    """(xyz [K, 3], weight [K]) of every query pixel lifted with the depth of its own query frame."""
    f0 = frames[0]
    K = f0.query_xy.shape[0]
    if len(f0.query_frames) == 1:
        q = f0.query_frames[0]
        return _lift_frame(frames[q], f0.query_xy, torch.ones(K, dtype=f0.query_xy.dtype, device=f0.query_xy.device))
    xyz, weight = f0.query_xy.new_zeros(K, 3), f0.query_xy.new_zeros(K)
    for q in f0.query_frames:
        sel = query_frame == q
        xyz[sel], weight[sel] = _lift_frame(frames[q], f0.query_xy[sel], torch.ones_like(weight[sel]))
    return xyz, weight


def lift_tracks(frames) -> Tracks3D | None:
    """3D tracks from the frames' 2D tracks and depth (FrameData list, frame t at index t); None without them.

    At its query frame a track is its query pixel lifted with that frame's depth (weight: valid depth on the mask);
    at any other frame t its tracked pixel lifted with frame t's depth, weighted by the tracker's visibility and
    confidence times the weight at the query frame."""
    f0 = frames[0]
    if f0.query_xy is None or f0.track_xy is None or any(f.depth is None for f in frames):
        return None
    K = f0.query_xy.shape[0]
    qf = f0.query_frame if f0.query_frame is not None else torch.zeros(K, dtype=torch.long)
    qf = qf.to(f0.query_xy.device)
    xyz_q, w_q = _lift_queries(frames, qf)
    xyz, weight = [], []
    for f in frames:
        trust = torch.ones_like(w_q) if f.visible is None else f.visible.to(w_q.dtype)
        if f.confidence is not None:
            trust = trust * f.confidence.to(w_q.dtype).clamp(0, 1)
        p, w = _lift_frame(f, f.track_xy, trust)
        at_query = qf == f.t
        xyz.append(torch.where(at_query[:, None], xyz_q, p))
        weight.append(torch.where(at_query, w_q, w * w_q))
    return Tracks3D(torch.stack(xyz), torch.stack(weight), qf)


def canonical_sources(points: Tensor, motion: TrackMotion, tracks: Tracks3D) -> tuple[Tensor, Tensor]:
    """Frame-0 positions of the tracks that frame 0 did not see, from where they were queried: each such track's
    lifted position at its query frame q is carried back by the inverse of ``motion`` at q of the Gaussian nearest
    it there (``points`` [N, 3]: the canonical Gaussians). Returns (xyz [K, 3], weight [K]) for frame 0: the
    observed frame-0 position and weight where frame 0 saw the track, else the carried-back position with the
    weight at the query frame (0 for a track queried at frame 0 that frame 0 did not see)."""
    xyz0, w0 = tracks.xyz[0].clone(), tracks.weight[0].clone()
    for q in sorted(set(tracks.query_frame.tolist()) - {0}):
        sel = (tracks.query_frame == q) & (w0 <= 0) & (tracks.weight[q] > 0)
        if not bool(sel.any()):
            continue
        posed = motion.apply(points)[q]  # [N, 3] the Gaussians at frame q
        _, nearest = cKDTree(posed.numpy()).query(tracks.xyz[q, sel].detach().cpu().numpy(), k=1)
        nearest = torch.as_tensor(nearest, dtype=torch.long)
        rot, trans = motion.rot[q, nearest], motion.trans[q, nearest]  # [k, 3, 3], [k, 3]
        xyz0[sel] = torch.einsum("kji,kj->ki", rot, tracks.xyz[q, sel] - trans).to(xyz0)  # R^T (x - t)
        w0[sel] = tracks.weight[q, sel]
    return xyz0, w0


def warm_start_motion(model: MotionModel, frames, length_scale: float, config: Params) -> TrackMotion | None:
    """Per-Gaussian rigid motion of ``model``'s canonical Gaussians from the lifted tracks (None without tracks or
    depth), with the stage's warm-start params: ``warm_k`` tracks per Gaussian, ``warm_robust`` the residual scale
    of the robust re-weighting in units of ``length_scale``, ``warm_rotation_prior`` the rotation prior (see
    :func:`drops_core.motion.rigid.motion_from_tracks`). Tracks queried after frame 0 that frame 0 did not see
    join in a second pass, from the frame-0 positions the first pass's motion gives them
    (:func:`canonical_sources`)."""
    tracks = lift_tracks(frames)
    if tracks is None:
        return None

    def solve(xyz, weight):
        return motion_from_tracks(
            model.canon_means,
            xyz,
            weight,
            k=config.warm_k,
            robust_scale=config.warm_robust * length_scale,
            prior=config.warm_rotation_prior,
        )

    motion = solve(tracks.xyz, tracks.weight)
    if not bool((tracks.query_frame > 0).any()):
        return motion
    xyz0, w0 = canonical_sources(model.canon_means.detach().cpu(), motion, tracks)
    xyz, weight = tracks.xyz.clone(), tracks.weight.clone()
    xyz[0], weight[0] = xyz0.to(xyz), w0.to(weight)
    return solve(xyz, weight)


def distillation_loss(
    model: MotionModel, t: int, target_means: Tensor, target_quats: Tensor, length_scale: float
) -> Tensor:
    """At frame t: mean over Gaussians of ||mu_t - target_mu_t||_1 / length_scale + (1 - |<dq_t, target_dq_t>|).

    target_means [N, 3] world metres, target_quats [N, 4] unit (the sign of a quaternion does not matter)."""
    dq, translation = model.forward_frame(t)
    means_t, _ = deform(model.canon_means, model.canon_quats, dq, translation, center=model.center)
    position = (means_t - target_means).abs().sum(-1).mean() / length_scale
    rotation = (1.0 - (dq * target_quats).sum(-1).abs()).mean()
    return position + rotation


def distill(
    model: MotionModel,
    motion: TrackMotion,
    iterations: int,
    lr: float,
    length_scale: float,
    *,
    seed: int,
    progress=None,
) -> list[float]:
    """Fit ``model`` to ``motion`` by regression (:func:`distillation_loss`), one frame per Adam step, frames in
    a seeded random order without repetition within each pass; the step size decays from ``lr`` to lr / 10
    (cosine), so the last steps settle instead of oscillating between frames. A model that can hold any motion exactly
    (``model.load_motion``, the ``direct`` ablation) takes it as it is. Returns the loss per step."""
    dq, translation = motion.as_deform(model.center)
    dq, translation = dq.to(model.canon_means.device), translation.to(model.canon_means.device)
    if model.load_motion(dq, translation):
        return []
    targets = motion.apply(model.canon_means).to(model.canon_means.device)  # [T, N, 3]
    optimizer = torch.optim.Adam(model.parameters(), lr=lr)
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda i: 0.1 + 0.45 * (1 + math.cos(math.pi * min(i / max(iterations, 1), 1.0)))
    )
    generator = torch.Generator().manual_seed(int(seed))
    order: list[int] = []
    history = []
    bar = progress(total=iterations, desc="warm start") if progress else None
    model.train()
    for _ in range(int(iterations)):
        if not order:
            order = torch.randperm(model.num_frames, generator=generator).tolist()
        t = order.pop()
        optimizer.zero_grad(set_to_none=True)
        loss = distillation_loss(model, t, targets[t], dq[t], length_scale)
        loss.backward()
        optimizer.step()
        schedule.step()
        history.append(float(loss.detach()))
        if bar is not None:
            bar.update(1)
            bar.set_postfix({"loss": f"{history[-1]:.3g}"})
    if bar is not None:
        bar.close()
    return history


def warm_start_fit(model: MotionModel, frames, length_scale: float, config: Params, progress=None) -> dict:
    """Fit ``model`` to the rigid motion of the lifted 2D tracks (:func:`warm_start_motion`, then :func:`distill`
    with ``warm_iterations`` steps at ``warm_lr``) before the photometric fit; returns what fit.json records about
    it (``warm_start_skipped`` without tracks or depth)."""
    t0 = time.time()
    motion = warm_start_motion(model, frames, length_scale, config)
    if motion is None:
        log.warning("dmp_fit: warm start skipped: it needs 2D tracks and video depth for every frame")
        return {"warm_start": False, "warm_start_skipped": "no tracks or no depth"}
    history = distill(
        model, motion, config.warm_iterations, config.warm_lr, length_scale, seed=config.seed, progress=progress
    )
    seconds = time.time() - t0
    log.info(
        "dmp_fit: warm start from lifted tracks in %.1f s (%d regression steps%s)",
        seconds,
        len(history),
        f", loss {history[0]:.4f} -> {history[-1]:.4f}" if history else ", set exactly",
    )
    return {
        "warm_start": config.warm_start,
        "warm_start_seconds": seconds,
        "warm_start_steps": len(history),
        "warm_start_loss": [history[0], history[-1]] if history else None,
    }

"""The motion fit loop: supervision per video frame, iterations with checkpoints, and the export of the result.

The loop is resumable: every ``checkpoint_every`` iterations the trainer state (model, Adam, RNG, step) and the
loss log are written atomically to ``checkpoint_dir``; a new call with the same inputs continues from there and
ends with the same result as an uninterrupted run (fixed seed).
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from drops_core.checkpoints import safe_torch_load
from drops_core.dynamic import DynamicModel
from drops_core.formats.grids import CanonicalGrids
from drops_core.gaussians import GaussianSet
from drops_core.motion.trainer import FrameData, MotionTrainer

log = logging.getLogger("drops")
CHECKPOINT = "checkpoint.pt"


def depth_edges(depth: np.ndarray, fx: float, footprints: float) -> np.ndarray:
    """[H, W] bool: the valid pixels of ``depth`` ([H, W], 0 = invalid) at a depth discontinuity.

    A pixel is at a discontinuity when a valid 8-neighbour differs from it by more than ``footprints`` pixel
    footprints (footprint = depth / fx, the pixel's size on the surface). There a point-sampled depth and an
    alpha-blended render of the same surfaces disagree by the gap between them, whatever the motion.
    """
    d = np.asarray(depth, np.float64)
    pad = np.pad(d, 1)
    jump = np.zeros_like(d)
    H, W = d.shape
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            nb = pad[1 + dy : 1 + dy + H, 1 + dx : 1 + dx + W]
            jump = np.maximum(jump, np.where(nb > 0, np.abs(nb - d), 0.0))
    return (d > 0) & (jump > footprints * d / fx)


def build_frames(
    images,
    masks,
    depths,
    cameras,
    tracks=None,
    background=None,
    device="cpu",
    depth_edge_footprints: float | None = None,
) -> list[FrameData]:
    """Supervision for every video frame.

    images: list of [H, W, 3] float in [0, 1]; masks: list of [H, W] (float/bool) or None; depths: {t: [H, W]}
    (metres, 0 = invalid; empty = no depth); cameras: list of Camera (frame t); tracks: Tracks2D or None;
    background: [3] or None. Where a mask is given the target image is composited over the background so the
    photometric loss sees only the object (the background is not modelled). ``depth_edge_footprints``: mark the
    depth discontinuities (:func:`depth_edges`, ``FrameData.depth_edges``), which the depth loss leaves out;
    None marks none.
    """
    bg = torch.tensor(background if background is not None else (0.0, 0.0, 0.0), dtype=torch.float32)
    K0 = torch.tensor(cameras[0].K, dtype=torch.float32)
    w2c0 = torch.tensor(cameras[0].w2c, dtype=torch.float32)
    frames = []
    for t, (img, cam) in enumerate(zip(images, cameras)):
        image = torch.as_tensor(np.asarray(img), dtype=torch.float32)
        given_mask = masks[t] if masks is not None else None
        mask = None if given_mask is None else torch.as_tensor(np.asarray(given_mask) > 0.5)
        if mask is not None:
            image = torch.where(mask[..., None], image, bg)
        depth = depths.get(t) if depths else None
        frame = FrameData(
            t=t,
            image=image,
            K=torch.tensor(cam.K, dtype=torch.float32),
            w2c=torch.tensor(cam.w2c, dtype=torch.float32),
            mask=mask,
            depth=None if depth is None else torch.as_tensor(depth, dtype=torch.float32),
            background=bg,
        )
        if depth is not None and depth_edge_footprints is not None:
            frame.depth_edges = torch.as_tensor(depth_edges(depth, float(cam.K[0, 0]), float(depth_edge_footprints)))
        if tracks is not None:
            frame.K_ref, frame.w2c_ref = K0, w2c0
            frame.query_xy = torch.as_tensor(tracks.queries, dtype=torch.float32)
            frame.track_xy = torch.as_tensor(tracks.xy[t], dtype=torch.float32)
            frame.visible = torch.as_tensor(tracks.visible[t])
            frame.confidence = torch.as_tensor(tracks.confidence[t], dtype=torch.float32)
        frames.append(_to(frame, device))
    return frames


def _to(fd: FrameData, device) -> FrameData:
    for k, v in vars(fd).items():
        if isinstance(v, torch.Tensor):
            setattr(fd, k, v.to(device))
    return fd


def _save_atomic(obj, path: Path):
    tmp = path.with_suffix(f".part{os.getpid()}-{time.time_ns()}")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _resume(trainer: MotionTrainer, ckpt: Path | None) -> list[dict]:
    """Restore ``trainer`` from the checkpoint ``ckpt`` if there is one; returns its loss log ([] without)."""
    if ckpt is None:
        return []
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    if not ckpt.is_file():
        return []
    state = safe_torch_load(ckpt, map_location=trainer.model.canon_means.device, what="motion-fit checkpoint")
    trainer.load_state_dict(state["trainer"])
    log.info("resuming the motion fit from iteration %d (%s)", trainer.step_count, ckpt)
    return state["history"]


def fit(
    trainer: MotionTrainer,
    frames: list[FrameData],
    iterations: int,
    render_fn: Callable,
    checkpoint_dir: Path | None = None,
    checkpoint_every: int | None = None,
    progress: Callable | None = None,
    stop_after: int | None = None,
    on_step: Callable[[MotionTrainer], None] | None = None,
) -> list[dict]:
    """Run ``iterations`` steps (resuming from ``checkpoint_dir`` if a checkpoint is there; with a folder, a
    checkpoint is written every ``checkpoint_every`` steps and at the end).

    Returns the loss log: one dict per iteration with ``iteration``, ``frame`` and every unweighted term.
    ``stop_after`` ends the call early after that many iterations of this call (to test resumption);
    ``on_step(trainer)`` is called after every step (e.g. to evaluate snapshots in a benchmark).
    """
    if checkpoint_dir is not None and not checkpoint_every:
        raise ValueError("fit: a checkpoint_dir needs checkpoint_every (steps between checkpoints)")
    ckpt = None if checkpoint_dir is None else Path(checkpoint_dir) / CHECKPOINT
    history = _resume(trainer, ckpt)
    bar = progress(total=iterations, initial=trainer.step_count, desc="dmp_fit") if progress else None
    done_here = 0
    while trainer.step_count < iterations:
        t = trainer.sample_frame()
        rep = trainer.step(frames[t], render_fn)
        history.append({"iteration": trainer.step_count, "frame": t, **rep})
        done_here += 1
        if on_step is not None:
            on_step(trainer)
        if bar is not None:
            bar.update(1)
            bar.set_postfix({k: f"{v:.3g}" for k, v in rep.items() if k in ("total", "l1", "track", "depth")})
        if ckpt is not None and (trainer.step_count % checkpoint_every == 0 or trainer.step_count == iterations):
            _save_atomic({"trainer": trainer.state_dict(), "history": history}, ckpt)
        if stop_after is not None and done_here >= stop_after:
            break
    if bar is not None:
        bar.close()
    return history


@torch.no_grad()
def export_dynamic(
    trainer: MotionTrainer, grids: CanonicalGrids, dedup_set: int | None, splats: CanonicalGrids | None = None
) -> DynamicModel:
    """The fitted model as a DynamicModel: the Gaussians kept by de-duplication set ``dedup_set`` (the fixed,
    documented export set; None = all) and their poses at every frame. Scales and opacities are the trainer's, or
    those of ``splats`` (the same grids with other splats, e.g. refined ones after a fit with the nominal ones)."""
    model = trainer.model
    model.eval()
    keep = grids.dedup_active(dedup_set if grids.dedup_masks is not None else None).to(model.canon_means.device)
    means, quats = [], []
    for t in range(model.num_frames):
        m, q = model.deformed(t)
        means.append(m[keep])
        quats.append(torch.nn.functional.normalize(q[keep], dim=-1))
    n = int(keep.sum())
    scales, opacities = trainer.scales, trainer.opacities
    if splats is not None:
        scales = splats.flat_scales().to(keep.device)[:, None].expand(-1, 3)
        o = splats.flat_opacities()
        opacities = o.to(keep.device) if o is not None else opacities
    canonical = GaussianSet(
        means=model.canon_means[keep],
        quats=model.canon_quats[keep],
        scales=scales[keep].contiguous(),
        opacities=opacities[keep],
        colors=trainer.colors[keep].clamp(0, 1),
        fg=torch.ones(n, device=keep.device),
    )
    return DynamicModel(canonical.detach().to("cpu"), torch.stack(means).cpu(), torch.stack(quats).cpu())

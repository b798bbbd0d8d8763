"""The motion fit loop: iterations with checkpoints, the loss log, and the export of the result.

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

from drops_core.canonical_grids import CanonicalGrids
from drops_core.checkpoints import safe_torch_load
from drops_core.dynamic import DynamicModel
from drops_core.gaussians import GaussianSet
from drops_core.motion.frames import FrameData
from drops_core.motion.trainer import MotionTrainer

log = logging.getLogger("drops")
CHECKPOINT = "checkpoint.pt"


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
    scales, opacities = trainer.objective.splats.scales, trainer.objective.splats.opacities
    if splats is not None:
        scales = splats.flat_scales().to(keep.device)[:, None].expand(-1, 3)
        o = splats.flat_opacities()
        opacities = o.to(keep.device) if o is not None else opacities
    canonical = GaussianSet(
        means=model.canon_means[keep],
        quats=model.canon_quats[keep],
        scales=scales[keep].contiguous(),
        opacities=opacities[keep],
        colors=trainer.objective.splats.colors[keep].clamp(0, 1),
        fg=torch.ones(n, device=keep.device),
    )
    return DynamicModel(canonical.detach().to("cpu"), torch.stack(means).cpu(), torch.stack(quats).cpu())


def loss_columns(history: list[dict]) -> dict[str, np.ndarray]:
    """The loss log as columns: ``iteration`` and ``frame`` (int32), then every term (float32, NaN on the steps
    that did not log it), terms in sorted order."""
    keys = sorted({k for h in history for k in h} - {"iteration", "frame"})
    cols = {
        "iteration": np.array([h["iteration"] for h in history], np.int32),
        "frame": np.array([h["frame"] for h in history], np.int32),
    }
    for k in keys:
        cols[k] = np.array([h.get(k, np.nan) for h in history], np.float32)
    return cols

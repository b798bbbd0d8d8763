"""MotionTrainer: the engine of the motion fit — Adam, the learning-rate schedule, the RNG and the checkpoint state.

One step (batch 1 = one frame): draw a de-duplication set from the trainer's RNG, ask the objective
(drops_core.motion.objective.MotionObjective) for the frame's terms, weight them with the objective's weights at
this step, and take an Adam step. The loop (drops_core.motion.fit.fit: how many iterations, logging, checkpoints)
drives it, and draws the frames from the same RNG (:meth:`MotionTrainer.sample_frame`). The state (model, Adam,
RNG, step, seed, weights) saves and restores exactly. Settings: the stage's params (drops_core.params.dmp_fit).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from drops_core.params.dmp_fit import Params

from .frames import FrameData
from .objective import MotionObjective, cosine_ramp


class MotionTrainer:
    """Adam over ``objective.model``; ``step(frame, render_fn) -> {loss name: float}``.

    ``config``: the stage's params; read here: ``lr``, ``lr_final_factor`` and ``iterations`` (the learning rate
    decays from ``lr`` to lr * lr_final_factor over the fit, cosine by step, so a resumed fit is exact) and
    ``seed`` (the RNG of the de-duplication sets and the frame sampling), ``frame_schedule`` and
    ``curriculum_fraction`` (which frames a step may draw: :meth:`admitted_frames`).
    """

    def __init__(self, objective: MotionObjective, config: Params):
        self.objective = objective
        self.model = objective.model
        self.seed = int(config.seed)
        self.generator = torch.Generator().manual_seed(self.seed)  # CPU RNG: dedup + frame sampling
        self.step_count = 0
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.lr)
        self.lr, self.total_steps = float(config.lr), int(config.iterations)
        self.lr_final_factor = float(config.lr_final_factor)
        self.frame_schedule, self.curriculum_fraction = config.frame_schedule, float(config.curriculum_fraction)

    def sample_frame(self) -> int:
        """A frame index drawn uniformly from the trainer's RNG (part of the saved state) among the admitted
        frames (:meth:`admitted_frames`)."""
        return int(torch.randint(self.admitted_frames(), (1,), generator=self.generator))

    def admitted_frames(self) -> int:
        """How many frames (0 … n−1) the current step may draw: every frame (``frame_schedule`` uniform), or, for
        the curriculum, one more at a time over the first ``curriculum_fraction`` of the fit (frame 0 alone at
        step 0, every frame from then on)."""
        T = self.model.num_frames
        if self.frame_schedule == "uniform" or T <= 1:
            return T
        span = max(self.curriculum_fraction * self.total_steps, 1.0)
        return min(T, 1 + int((T - 1) * self.step_count / span))

    def sample_active(self) -> Tensor:
        """[N] bool: the Gaussians of one de-duplication set drawn from the trainer's RNG."""
        _, active = self.objective.grids.sample_dedup(self.generator)
        return active.to(self.model.canon_means.device)

    def current_lr(self) -> float:
        f = self.lr_final_factor
        return self.lr * (f + (1.0 - f) * cosine_ramp(self.step_count, self.total_steps))

    def losses(self, frame: FrameData, render_fn: Callable) -> dict[str, Tensor]:
        """The objective's unweighted terms of ``frame`` at the current step, on one de-duplication set drawn from
        the trainer's RNG."""
        return self.objective.terms(frame, render_fn, self.step_count, self.sample_active())

    def step(self, frame: FrameData, render_fn: Callable) -> dict[str, float]:
        """One Adam step on frame ``frame.t``; returns the unweighted terms and "total" (weighted, this step's
        weights)."""
        self.model.train()
        self.optimizer.zero_grad(set_to_none=True)
        for group in self.optimizer.param_groups:
            group["lr"] = self.current_lr()
        terms = self.losses(frame, render_fn)
        weights = self.objective.current_weights(self.step_count)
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
            "weights": dict(self.objective.weights),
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
        self.objective.weights = dict(state["weights"])

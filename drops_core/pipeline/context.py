"""What a stage's ``run(ctx)`` receives."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

from drops_core.errors import MissingArtifactError
from drops_core.pipeline.progress import LogProgress, progress_label
from drops_core.scene import Scene


@dataclass
class StageContext:
    """Everything one stage run may touch.

    * ``scene``: the validated input scene; ``config``: this stage's resolved params as its ``Params`` dataclass
      (defaults + pipeline.yaml + profile + ``--set``; None for a stage without one); ``params``: the same as plain
      data; ``out``: the (temporary) artifact folder to write every output into;
      ``outputs_dir``: ``outputs/<scene name>/`` for user-facing copies; ``device``: torch device string.
    * ``input(name)``: the artifact folder of an upstream stage (read-only).
    * ``record(**info)``: facts stored in the manifest and shown by ``drops status`` (e.g. ``provider="opencv"``).
    * ``scratch``: a folder keyed by this run's content key that survives an interrupted run (checkpoints go
      here, so a re-run with the same key resumes); it is deleted once the artifact is committed.
    """

    stage: str
    scene: Scene
    params: dict
    out: Path
    outputs_dir: Path
    device: str
    inputs: dict[str, Path]
    profile: str = "cpu"
    scratch: Path | None = None
    log: logging.Logger = field(default_factory=lambda: logging.getLogger("drops"))
    info: dict = field(default_factory=dict)
    show_progress: bool = True
    config: object | None = None

    def input(self, name: str) -> Path:
        if name not in self.inputs:
            raise MissingArtifactError(
                f"stage '{self.stage}' asked for '{name}', which is not among its needs "
                f"({', '.join(self.inputs) or 'none'}) in pipeline.yaml"
            )
        return self.inputs[name]

    def input_info(self, name: str) -> dict:
        """What the upstream stage recorded with ``ctx.record`` (e.g. its provider)."""
        m = json.loads((self.input(name) / "manifest.json").read_text())
        return m.get("info", {})

    def record(self, **info):
        self.info.update(info)

    def progress(self, iterable=None, total=None, desc=None, **kw):
        """A tqdm progress bar when ``show_progress`` (an interactive terminal); otherwise (logs, batch jobs, tests)
        a :class:`~drops_core.pipeline.progress.LogProgress` with the same interface that logs one INFO line per
        ~5 % of ``total`` (with the postfix values, s/it and ETA) to ``ctx.log``."""
        if not self.show_progress:
            return LogProgress(iterable, total=total, desc=progress_label(self.stage, desc), log=self.log, **kw)
        from tqdm.auto import tqdm

        return tqdm(iterable, total=total, desc=desc or self.stage, leave=False, dynamic_ncols=True, **kw)

    def torch_device(self):
        import torch

        return torch.device(self.device)

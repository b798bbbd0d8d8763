"""Which jobs a batch submits, and in what order: per scene, the stages that no variant changes run once, in one
"shared stages" job, and that scene's variant jobs wait for it (Slurm ``afterok``; with the local executor they
start after it in processes), so no stage is computed twice and no two jobs write the same artifact.

A stage is shared when every variant to run gives it the same content key (same code, params, inputs and scene);
keys include the upstream keys, so the stages a shared stage needs are shared too. The shared job runs the
uncached shared stages (``targets``: the ones no other shared stage needs; ``Runner.run(until=t)`` for each).
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger("drops")

SHARED = "(shared stages)"


@dataclass
class Task:
    """One job: one (scene, variant) (``row`` = its index in the results) or a scene's shared stages (``row``
    None). The fields below ``after`` are filled in while the batch runs."""

    spec: dict
    row: int | None
    after: Task | None = None  # the shared-stages job this one waits for
    job: object = None  # the submitit job
    job_id: str | None = None
    state: str | None = None  # the scheduler's last / final state
    result: dict | None = None  # the finished row
    ok: bool = False
    first_unknown: float | None = None  # when Slurm first did not know the job
    pickle_seen: float | None = None  # when its result file first appeared
    dependents: list = field(default_factory=list)

    @property
    def name(self) -> str:
        return f"{self.spec['scene']} / {self.spec['variant']}"

    @property
    def done(self) -> bool:
        return self.result is not None


def importable(spec: dict) -> None:
    """Stage modules next to a custom pipeline.yaml are importable, like the project's stages/."""
    if spec.get("pipeline"):
        root = str(Path(spec["pipeline"]).parent)
        if root not in sys.path:
            sys.path.insert(0, root)


def runner_for(spec: dict):
    """The Runner of one job spec (its variant's params, the batch's store)."""
    from drops_core.pipeline import ArtifactStore, Runner, load_pipeline

    importable(spec)
    cfg = load_pipeline(spec["pipeline"], profile=spec["profile"], overrides=spec["overrides"])
    return Runner(cfg, spec["scene_arg"], store=ArtifactStore(spec["env"]["DROPS_ARTIFACTS"]), show_progress=False)


def shared_targets(specs: list[dict]) -> list[str]:
    """The stages to run in one shared job before the ``specs`` (variants of one scene): uncached, same key in
    every spec, and needed by no other such stage. Empty for a single spec or a scene that does not load (each
    variant job then reports the error itself)."""
    if len(specs) < 2:
        return []
    try:
        runners = [runner_for(s) for s in specs]
        plans = [r.plan(until=s["until"]) for r, s in zip(runners, specs)]
    except Exception as e:  # a broken scene or pipeline: the jobs say why, with their logs
        log.info("batch: no shared-stages job for scene %s (%s)", specs[0]["scene"], e)
        return []
    first = runners[0]
    shared = [n for n in plans[0] if all(n in p and r.key(n) == first.key(n) for r, p in zip(runners, plans))]
    todo = [n for n in shared if not first.store.is_complete(first.scene.name, n, first.key(n))]
    return [n for n in todo if not any(n in first.config.upstream(m) for m in todo)]


def plan_tasks(specs: list[dict], todo: list[int]) -> list[Task]:
    """Tasks for the spec indices ``todo``: per scene, a shared-stages task (when its variants share uncached
    stages) first, then the variant tasks, which wait for it."""
    tasks: list[Task] = []
    scenes = list(dict.fromkeys(specs[i]["scene"] for i in todo))
    for scene in scenes:
        idx = [i for i in todo if specs[i]["scene"] == scene]
        targets = shared_targets([specs[i] for i in idx])
        base = None
        if targets:
            base = Task(
                {**specs[idx[0]], "variant": SHARED, "overrides": list(specs[idx[0]]["overrides"]), "targets": targets},
                row=None,
            )
            tasks.append(base)
            log.info(
                "batch: scene %s: shared stages %s run once, before its %d variant job(s)",
                scene,
                ", ".join(targets),
                len(idx),
            )
        for i in idx:
            t = Task(specs[i], row=i, after=base)
            if base is not None:
                base.dependents.append(t)
            tasks.append(t)
    return tasks

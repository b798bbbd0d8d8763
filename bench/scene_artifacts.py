"""The cached artifact of a stage for a scene under the current pipeline (shared by the bench scripts that tabulate
or plot per-scene figures from what `drops run` left in the store)."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from drops_core.pipeline import Runner, load_pipeline  # noqa: E402


def stage_artifact(scene: str, overrides: list[str], run: bool, stage: str) -> tuple[Runner, Path]:
    """(runner, artifact folder) of ``stage`` for ``scene`` with the cpu profile and ``overrides``; with ``run`` the
    pipeline runs up to ``stage`` first (cached stages reused). Exits naming the command when it is not cached."""
    r = Runner(load_pipeline(profile="cpu", overrides=overrides), scene, show_progress=False)
    if run:
        r.run(until=stage)
    folder = r.artifact(stage)
    if not (folder / "manifest.json").is_file():
        raise SystemExit(
            f"{scene}: no {stage} artifact for {overrides or 'the defaults'} ({folder}); run `drops run "
            f"{scene} --until {stage}` with them first, or pass --run"
        )
    return r, folder

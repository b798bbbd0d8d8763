"""pipeline.yaml: stages (module, needs, params, outs, publish, code) and profiles that override params.

Resolution order for a param: the stage's ``params`` → the profile's ``params.<stage>`` → ``--set stage.key=value``.
Dotted keys reach into nested dicts (``--set dmp_fit.losses.track=0``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from drops_core.errors import DropsError

DEFAULT_PIPELINE = Path(__file__).resolve().parents[2] / "pipeline.yaml"


@dataclass
class StageSpec:
    """One stage as declared in pipeline.yaml, with params already resolved for a profile."""

    name: str
    module: str  # dotted module path with a ``run(ctx)`` function, e.g. ``stages.tracks``
    needs: list[str]
    params: dict
    outs: list[str]  # files/folders the stage must leave in its artifact folder
    publish: list[str] = field(default_factory=list)  # outs copied to outputs/<scene name>/ after every run
    code: list[str] = field(default_factory=list)  # extra source globs (repo-relative) in the code version
    description: str = ""


@dataclass
class PipelineConfig:
    path: Path
    profile: str
    device: str
    stages: dict[str, StageSpec]  # in topological order

    @property
    def root(self) -> Path:
        return self.path.parent

    def upstream(self, name: str) -> list[str]:
        """All stages ``name`` depends on (transitively), topological order, ``name`` excluded."""
        seen: list[str] = []

        def visit(n):
            for d in self.stages[n].needs:
                if d not in seen:
                    visit(d)
                    seen.append(d)

        visit(name)
        return seen

    def downstream(self, name: str) -> list[str]:
        out = []
        for n in self.stages:
            if name in self.upstream(n):
                out.append(n)
        return out


def _set_dotted(d: dict, dotted: str, value, stage: str):
    keys = dotted.split(".")
    cur = d
    for k in keys[:-1]:
        if k not in cur or not isinstance(cur[k], dict):
            raise DropsError(f"--set {stage}.{dotted}: '{k}' is not a param group of stage '{stage}'")
        cur = cur[k]
    if keys[-1] not in cur:
        known = ", ".join(sorted(cur)) or "(none)"
        raise DropsError(f"--set {stage}.{dotted}: stage '{stage}' has no param '{keys[-1]}' (known: {known})")
    cur[keys[-1]] = value


def _deep_update(base: dict, over: dict, where: str):
    for k, v in over.items():
        if k not in base:
            raise DropsError(f"{where}: unknown param '{k}' (known: {', '.join(sorted(base)) or '(none)'})")
        if isinstance(v, dict) and isinstance(base[k], dict):
            _deep_update(base[k], v, f"{where}.{k}")
        else:
            base[k] = v


def parse_set(items) -> list[tuple[str, str, object]]:
    """``["stage.a.b=1", ...]`` → [(stage, "a.b", 1)] with YAML-typed values."""
    out = []
    for it in items or ():
        if "=" not in it or "." not in it.split("=", 1)[0]:
            raise DropsError(f"--set expects stage.param=value, got '{it}'")
        key, val = it.split("=", 1)
        stage, dotted = key.split(".", 1)
        out.append((stage, dotted, yaml.safe_load(val)))
    return out


def _toposort(raw: dict, path) -> list[str]:
    order, state = [], {}

    def visit(n, chain):
        if state.get(n) == 2:
            return
        if state.get(n) == 1:
            raise DropsError(f"{path}: dependency cycle {' -> '.join(chain + [n])}")
        state[n] = 1
        for d in raw[n].get("needs", []) or []:
            if d not in raw:
                raise DropsError(f"{path}: stage '{n}' needs unknown stage '{d}'")
            visit(d, chain + [n])
        state[n] = 2
        order.append(n)

    for n in raw:
        visit(n, [])
    return order


def load_pipeline(path=None, profile: str = "cpu", overrides=None) -> PipelineConfig:
    """Read pipeline.yaml, apply ``profile`` and ``--set`` overrides (list of "stage.key=value")."""
    path = Path(path) if path is not None else DEFAULT_PIPELINE
    if not path.is_file():
        raise DropsError(f"pipeline file not found: {path}")
    doc = yaml.safe_load(path.read_text()) or {}
    raw = doc.get("stages") or {}
    if not raw:
        raise DropsError(f"{path}: no stages declared")
    profiles = doc.get("profiles") or {}
    if profile not in profiles:
        raise DropsError(f"{path}: unknown profile '{profile}' (known: {', '.join(profiles) or '(none)'})")
    prof = profiles[profile] or {}
    order = _toposort(raw, path)
    stages: dict[str, StageSpec] = {}
    for n in order:
        s = raw[n]
        if "module" not in s:
            raise DropsError(f"{path}: stage '{n}' has no 'module'")
        params = copy.deepcopy(s.get("params") or {})
        stages[n] = StageSpec(name=n, module=s["module"], needs=list(s.get("needs") or []), params=params,
                              outs=list(s.get("outs") or []), publish=list(s.get("publish") or []),
                              code=list(s.get("code") or []), description=str(s.get("description", "")))
    for n, over in (prof.get("params") or {}).items():
        if n not in stages:
            raise DropsError(f"{path}: profile '{profile}' overrides unknown stage '{n}'")
        _deep_update(stages[n].params, over or {}, f"{path}: profile '{profile}' {n}")
    for stage, dotted, value in parse_set(overrides):
        if stage not in stages:
            raise DropsError(f"--set {stage}.{dotted}: unknown stage '{stage}' (known: {', '.join(stages)})")
        _set_dotted(stages[stage].params, dotted, value, stage)
    return PipelineConfig(path=path, profile=profile, device=str(prof.get("device", "auto")), stages=stages)

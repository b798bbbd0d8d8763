"""pipeline.yaml: stages (module, needs, params, outs, publish, code) and profiles that override params.

A stage module's ``Params`` dataclass (drops_core.pipeline.params) holds every default; resolution order for a
param: that default → the stage's ``params`` in pipeline.yaml → the profile's ``params.<stage>`` → ``--set
stage.key=value``. Dotted keys reach into param groups (``--set dmp_fit.weights.track=0``). A stage module without
``Params`` (a user's own stage) takes its pipeline.yaml ``params`` as its defaults instead.
"""

from __future__ import annotations

import copy
import importlib
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from drops_core.errors import DropsError
from drops_core.pipeline import params as typed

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
    params_class: type | None = None  # the module's ``Params`` dataclass (None: a stage without one)
    param_sources: dict = field(default_factory=dict)  # dotted param → "pipeline.yaml" | "profile X" | "--set"

    def typed_params(self):
        """The resolved params as the stage's ``Params`` instance (None for a stage without one)."""
        if self.params_class is None:
            return None
        return typed.build(self.params_class, self.params, f"stage '{self.name}'")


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

    def describe_params(self, name: str) -> list[dict]:
        """Every param of stage ``name`` (``drops params``): its resolved value, default, source (default,
        pipeline.yaml, profile, --set), type, help line and bounds (:func:`drops_core.pipeline.params.describe`)."""
        if name not in self.stages:
            raise DropsError(f"unknown stage '{name}' (known: {', '.join(self.stages)})")
        spec = self.stages[name]
        if spec.params_class is None:
            return [
                {"name": k, "value": v, "default": v, "source": "pipeline.yaml", "type": type(v).__name__, "help": ""}
                for k, v in spec.params.items()
            ]
        return typed.describe(spec.params_class, spec.params, spec.param_sources)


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
        try:
            value = yaml.safe_load(val)
        except yaml.YAMLError as e:
            raise DropsError(
                f"--set {key}={val!r}: the value is not valid YAML ({_yaml_reason(e)}); quote a string, "
                "e.g. --set 'stage.param=\"text\"', or write a number, true/false, null or [a, b]"
            ) from None
        out.append((stage, dotted, value))
    return out


def _yaml_reason(e: yaml.YAMLError) -> str:
    """A YAML error in one line: its problem (and where, for a file), without the quoted source excerpt."""
    problem = getattr(e, "problem", None) or str(e).splitlines()[0]
    mark = getattr(e, "problem_mark", None)
    return f"{problem} at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else problem


def _read_pipeline_doc(path: Path) -> dict:
    """pipeline.yaml parsed and its shape checked: a mapping with a non-empty mapping ``stages`` of mappings and an
    optional mapping ``profiles``; else one-line DropsError naming the file."""
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise DropsError(f"{path}: not valid YAML ({_yaml_reason(e)}); tags such as !!python/... are refused") from None
    except (OSError, UnicodeDecodeError) as e:
        raise DropsError(f"{path}: cannot be read ({e})") from None
    doc = {} if doc is None else doc
    if not isinstance(doc, dict):
        raise DropsError(f"{path}: expected a mapping with 'stages:' and 'profiles:', got a {type(doc).__name__}")
    for key in ("stages", "profiles"):
        value = doc.get(key)
        if value is not None and not isinstance(value, dict):
            raise DropsError(
                f"{path}: '{key}' must be a mapping of name: {{...}} (see docs/stage-interface.md), "
                f"got a {type(value).__name__}"
            )
        for name, entry in (value or {}).items():
            if entry is not None and not isinstance(entry, dict):
                raise DropsError(f"{path}: {key[:-1]} '{name}' must be a mapping, got a {type(entry).__name__}")
            _check_entry(path, f"{key[:-1]} '{name}'", entry or {})
    return doc


_LIST_KEYS = ("needs", "outs", "publish", "code")  # a stage's lists of names


def _check_entry(path: Path, what: str, entry: dict) -> None:
    """A stage's ``needs``/``outs``/``publish``/``code`` are lists of strings and its (or a profile's) ``params``
    a mapping (a profile's: of stage name → mapping); else one-line DropsError."""
    for key in _LIST_KEYS:
        v = entry.get(key)
        if v is not None and not (isinstance(v, list) and all(isinstance(x, str) for x in v)):
            raise DropsError(f"{path}: {what}: '{key}' must be a list of names, got {v!r}")
    params = entry.get("params")
    if params is not None and not isinstance(params, dict):
        raise DropsError(f"{path}: {what}: 'params' must be a mapping of name: value, got {params!r}")
    if what.startswith("profile"):
        for stage, over in (params or {}).items():
            if over is not None and not isinstance(over, dict):
                raise DropsError(f"{path}: {what}: params of '{stage}' must be a mapping, got {over!r}")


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


def _params_class(path, name: str, module: str):
    try:
        mod = importlib.import_module(module)
    except ImportError as e:
        raise DropsError(f"{path}: stage '{name}': cannot import its module '{module}' ({e})") from e
    cls = getattr(mod, "Params", None)
    return cls if typed.is_params_class(cls) else None


def _resolve_params(path, name: str, cls, layers: list[tuple[str, dict]], overrides) -> tuple[dict, dict]:
    """Defaults → pipeline.yaml → profile → --set for one stage: (resolved params, their sources)."""
    if cls is None:  # a stage without Params: pipeline.yaml's params are the defaults, later layers known keys only
        params = copy.deepcopy(layers[0][1] or {})
        for label, over in layers[1:]:
            _deep_update(params, over or {}, f"{path}: {label} {name}")
        for dotted, value in overrides:
            _set_dotted(params, dotted, value, name)
        return params, {}
    params = typed.default_dict(cls)
    for label, over in layers:
        typed.merge(params, copy.deepcopy(over or {}), cls, f"{path}: {label} {name}")
    set_layer: dict = {}
    for dotted, value in overrides:
        typed.set_dotted(params, cls, dotted, value, name)
        cur = set_layer
        keys = dotted.split(".")
        for k in keys[:-1]:
            cur = cur.setdefault(k, {})
        cur[keys[-1]] = value
    sources = typed.sources_of(layers + [("--set", set_layer)])
    origins = {k: v if v == "--set" else f"{v} of {path}" for k, v in sources.items()}  # (what errors name)
    resolved = typed.to_dict(typed.build(cls, params, f"{path}: stage '{name}'", origins, label=f"{name}."))
    return resolved, sources


def load_pipeline(path=None, profile: str = "cpu", overrides=None) -> PipelineConfig:
    """Read pipeline.yaml, apply ``profile`` and ``--set`` overrides (list of "stage.key=value")."""
    path = Path(path) if path is not None else DEFAULT_PIPELINE
    if not path.is_file():
        raise DropsError(f"pipeline file not found: {path}")
    doc = _read_pipeline_doc(path)
    raw = doc.get("stages") or {}
    if not raw:
        raise DropsError(f"{path}: no stages declared")
    profiles = doc.get("profiles") or {}
    if profile not in profiles:
        raise DropsError(f"{path}: unknown profile '{profile}' (known: {', '.join(profiles) or '(none)'})")
    prof = profiles[profile] or {}
    prof_params = prof.get("params") or {}
    sets = parse_set(overrides)
    for n in list(prof_params) + [s for s, _, _ in sets]:
        if n not in raw:
            what = f"profile '{profile}' overrides" if n in prof_params else "--set names"
            raise DropsError(f"{path}: {what} unknown stage '{n}' (known: {', '.join(raw)})")
    stages: dict[str, StageSpec] = {}
    for n in _toposort(raw, path):
        s = raw[n]
        if "module" not in s:
            raise DropsError(f"{path}: stage '{n}' has no 'module'")
        cls = _params_class(path, n, s["module"])
        layers = [("pipeline.yaml", s.get("params") or {}), (f"profile '{profile}'", prof_params.get(n) or {})]
        params, sources = _resolve_params(path, n, cls, layers, [(d, v) for st, d, v in sets if st == n])
        stages[n] = StageSpec(
            name=n,
            module=s["module"],
            needs=list(s.get("needs") or []),
            params=params,
            outs=list(s.get("outs") or []),
            publish=list(s.get("publish") or []),
            code=list(s.get("code") or []),
            description=str(s.get("description", "")),
            params_class=cls,
            param_sources=sources,
        )
    return PipelineConfig(path=path, profile=profile, device=str(prof.get("device", "auto")), stages=stages)


def stage_config(name: str, profile: str = "cpu", pipeline_path=None, **values):
    """The ``Params`` instance of stage ``name`` as pipeline.yaml and ``profile`` resolve it, with ``values``
    (top-level params or whole groups as dicts) overlaid: what a test or a bench script runs a stage with."""
    spec = load_pipeline(pipeline_path, profile).stages[name]
    if spec.params_class is None:
        raise DropsError(f"stage '{name}' ({spec.module}) has no Params dataclass")
    params = copy.deepcopy(spec.params)
    typed.merge(params, values, spec.params_class, f"stage_config('{name}')")
    return typed.build(spec.params_class, params, f"stage '{name}'")

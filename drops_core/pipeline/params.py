"""Typed stage params: one dataclass per stage is the only place a default is written.

A stage module exposes ``Params``, a dataclass (kept in ``drops_core/<concern>/config.py`` so it imports nothing
heavy). Its fields are the stage's params, written one per line as ``name: type = default  # meaning``; the comment
(or the comment lines directly above the field) is the one line ``drops params NAME`` prints. A field without a
default is one a user tunes: its value is written in ``pipeline.yaml`` (under the stage's ``params``) and nowhere
else. Nested dataclasses are param groups (``--set dmp_fit.weights.track=0``).

Resolution: the dataclass defaults → ``pipeline.yaml`` → the profile → ``--set``; each layer may only name fields
that exist (the error lists the known ones), and the result is type-checked field by field, then bound-checked:
every number must be finite, and a field declares its bounds once, beside it, as
``iterations: Annotated[int, ITERATIONS]  # meaning`` (a :class:`drops_core.bounds.Range`; numbers inside a list or
tuple are checked one by one). The error names the param, its value, the layer that set it and the allowed range.
"""

from __future__ import annotations

import dataclasses
import inspect
import io
import tokenize
import types
import typing
from functools import cache

from drops_core.bounds import FINITE, Range
from drops_core.errors import DropsError

MISSING = "<no default: set in pipeline.yaml>"


def is_params_class(obj) -> bool:
    return isinstance(obj, type) and dataclasses.is_dataclass(obj)


def default_dict(cls) -> dict:
    """The defaults of ``cls`` as a nested dict; fields without a default are absent."""
    out = {}
    for f in dataclasses.fields(cls):
        hint = _hints(cls)[f.name]
        if is_params_class(hint):
            out[f.name] = default_dict(hint)
        elif f.default is not dataclasses.MISSING:
            out[f.name] = _copy(f.default)
        elif f.default_factory is not dataclasses.MISSING:
            value = f.default_factory()
            out[f.name] = dataclasses.asdict(value) if dataclasses.is_dataclass(value) else value
    return out


def field_names(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


def merge(base: dict, over: dict, cls, where: str) -> None:
    """Overlay ``over`` on ``base`` in place; every key must be a field of ``cls`` (or of a key of a dict field)."""
    for key, value in (over or {}).items():
        known = field_names(cls) if cls is not None else list(base)
        if key not in known:
            raise DropsError(f"{where}: unknown param '{key}' (known: {', '.join(sorted(known)) or '(none)'})")
        sub = _hints(cls)[key] if cls is not None else None
        if is_params_class(sub) and value == {}:
            raise DropsError(
                f"{where}: '{key}' is a param group; an empty one changes nothing: set its fields instead "
                f"(known: {', '.join(field_names(sub))}), e.g. {key}.{field_names(sub)[0]}=..."
            )
        if isinstance(value, dict) and (is_params_class(sub) or isinstance(base.get(key), dict)):
            base.setdefault(key, {})
            merge(base[key], value, sub if is_params_class(sub) else None, f"{where}.{key}")
        else:
            base[key] = value


def set_dotted(base: dict, cls, dotted: str, value, stage: str) -> None:
    """``--set stage.a.b=value``: like :func:`merge` with one nested key, with --set's wording in errors."""
    keys = dotted.split(".")
    nested = value
    for k in reversed(keys):
        nested = {k: nested}
    merge(base, nested, cls, f"--set {stage}")


def build(cls, values: dict, where: str, sources: dict | None = None, prefix: str = "", label: str | None = None):
    """An instance of ``cls`` from resolved ``values``, each checked against its field's type and bounds
    (:func:`check_bounds`); ``sources`` (dotted name → layer, see :func:`sources_of`) names the layer and ``label``
    (e.g. ``"dmp_fit."``) the param in bound errors (default: ``where``)."""
    kwargs = {}
    for f in dataclasses.fields(cls):
        hint = _hints(cls)[f.name]
        if f.name not in values:
            raise DropsError(
                f"{where}: param '{f.name}' has no value; it has no default, so set it in "
                f"pipeline.yaml under the stage's params"
            )
        value = values[f.name]
        if is_params_class(hint):
            kwargs[f.name] = build(hint, value or {}, f"{where}.{f.name}", sources, f"{prefix}{f.name}.", label)
        else:
            kwargs[f.name] = check_type(value, hint, f"{where}.{f.name}")
            origin = (sources or {}).get(prefix + f.name, "default" if _has_default(f) else "pipeline.yaml")
            name = f"{label}{prefix}{f.name}" if label is not None else f"{where}.{f.name}"
            check_bounds(kwargs[f.name], bounds_of(cls)[f.name], name, origin)
    return cls(**kwargs)


def _has_default(f: dataclasses.Field) -> bool:
    return f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING


def check_bounds(value, rng: Range | None, where: str, origin: str = "") -> None:
    """Every number in ``value`` (itself, or the items of a list / tuple) is finite and, with ``rng``, inside it;
    else a one-line DropsError naming the param, the value, the layer that set it and the allowed range."""
    for item in value if isinstance(value, (list, tuple)) else (value,):
        if isinstance(item, bool) or not isinstance(item, (int, float)):
            continue  # strings, None, nested groups: type-checked, not bounded
        problem = (rng or FINITE).problem(item)
        if problem is not None:
            raise DropsError(f"{where} {problem}; fix the value in {origin or 'pipeline.yaml'}")


@cache
def bounds_of(cls) -> dict:
    """Field name → its declared :class:`~drops_core.bounds.Range`, or None: the ``Annotated[type, Range(...)]``
    of the field's type, also inside ``X | None`` or ``list[X]`` / ``tuple[X, X]``."""
    return {name: _range_in(hint) for name, hint in typing.get_type_hints(cls, include_extras=True).items()}


def _range_in(hint) -> Range | None:
    """The first Range annotated anywhere in ``hint``."""
    if typing.get_origin(hint) is typing.Annotated:
        found = next((x for x in hint.__metadata__ if isinstance(x, Range)), None)
        if found is not None:
            return found
    for arg in typing.get_args(hint):
        found = _range_in(arg)
        if found is not None:
            return found
    return None


def to_dict(instance) -> dict:
    """The resolved params as plain data (what the cache key and the manifest hold)."""
    return dataclasses.asdict(instance)


def check_type(value, hint, where: str):
    """``value`` if it fits ``hint`` (an int is accepted, and converted, where a float is expected)."""
    ok, converted = _fits(value, hint)
    if not ok:
        raise DropsError(f"{where}: {value!r} is not a {_type_name(hint)}")
    return converted


def _fits(value, hint):
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is typing.Any or hint is object:
        return True, value
    if origin in (typing.Union, types.UnionType):
        for a in args:
            ok, converted = _fits(value, a)
            if ok:
                return True, converted
        return False, value
    if origin is typing.Literal:
        return value in args, value
    if hint is type(None):
        return value is None, value
    if hint is float:
        if isinstance(value, int) and not isinstance(value, bool):
            return True, float(value)
        return isinstance(value, float), value
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool), value
    if origin in (list, tuple):
        return isinstance(value, (list, tuple)), value
    if origin is dict or hint is dict:
        return isinstance(value, dict), value
    if isinstance(hint, type):
        return isinstance(value, hint), value
    return True, value


def _type_name(hint) -> str:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in args)
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if hint is type(None):
        return "null"
    return getattr(hint, "__name__", str(hint))


def _copy(value):
    return list(value) if isinstance(value, (list, tuple)) else value


@cache
def _hints(cls) -> dict:
    return typing.get_type_hints(cls)


# -- the one line of meaning per field (its source comment) ------------------------------------------------------
@cache
def field_help(cls) -> dict[str, str]:
    """Field name → its comment in the class source: the trailing ``# ...`` on the field's line, else the comment
    lines directly above it."""
    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    names = set(field_names(cls))
    out: dict[str, str] = {}
    above: list[str] = []
    tokens = tokenize.generate_tokens(io.StringIO(source).readline)
    line_of_field: dict[int, str] = {}
    for tok in tokens:
        if (
            tok.type == tokenize.NAME
            and tok.start[1] == 4
            and tok.string in names
            and tok.line.strip().startswith(tok.string + ":")
        ):
            line_of_field[tok.start[0]] = tok.string
            if above:
                out[tok.string] = " ".join(above)
            above = []
        elif tok.type == tokenize.COMMENT:
            text = tok.string.lstrip("#").strip()
            row = tok.start[0]
            if row in line_of_field:
                out[line_of_field[row]] = text
            elif tok.line.strip().startswith("#"):
                above.append(text)
        elif tok.type not in (tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT):
            if tok.start[0] not in line_of_field:
                above = []
    return out


def describe(cls, resolved: dict, sources: dict[str, str] | None = None, prefix: str = "") -> list[dict]:
    """Rows ``{name, value, default, source, type, bounds, help}`` for every field of ``cls`` (param groups
    flattened); ``bounds`` is the declared range in words ('' when none)."""
    rows = []
    defaults = default_dict(cls)
    helps = field_help(cls)
    for f in dataclasses.fields(cls):
        hint = _hints(cls)[f.name]
        name = prefix + f.name
        if is_params_class(hint):
            rows += describe(hint, resolved.get(f.name, {}), sources, name + ".")
            continue
        rows.append(
            {
                "name": name,
                "value": resolved.get(f.name),
                "default": defaults.get(f.name, MISSING),
                "source": (sources or {}).get(name, "default" if f.name in defaults else "pipeline.yaml"),
                "type": _type_name(hint),
                "bounds": rng.describe() if (rng := bounds_of(cls)[f.name]) is not None else "",
                "help": helps.get(f.name, ""),
            }
        )
    return rows


def sources_of(layers: list[tuple[str, dict]], prefix: str = "") -> dict[str, str]:
    """Dotted param name → the last layer (``pipeline.yaml``, ``profile X``, ``--set``) that wrote it."""
    out: dict[str, str] = {}
    for label, values in layers:
        for key, value in (values or {}).items():
            if isinstance(value, dict):
                for sub, src in sources_of([(label, value)], f"{prefix}{key}.").items():
                    out[sub] = src
                out[prefix + key] = label
            else:
                out[prefix + key] = label
    return out

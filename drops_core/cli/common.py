"""What the command modules share: the pipeline options (``--profile`` / ``--set`` / ``--pipeline``) and the Runner
they make, logging set-up, and click options generated from a library dataclass's fields."""

from __future__ import annotations

import dataclasses
import logging
import sys
import types
import typing
from pathlib import Path

import click

WAIT_HELP = "When another run holds this scene's store lock, wait for it instead of refusing."


def setup_logging(verbose: bool, log_file: Path | None = None):
    root = logging.getLogger("drops")
    root.setLevel(logging.DEBUG if verbose else logging.INFO)
    if not root.handlers:
        h = logging.StreamHandler(sys.stderr)
        h.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s", "%H:%M:%S"))
        root.addHandler(h)
    if log_file is not None:
        from drops_core.pipeline.runlog import RunLogHandler
        from drops_core.pipeline.runner import outputs_root

        close_run_log()  # one run.log at a time
        fh = RunLogHandler(log_file, outputs_root())
        fh.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        root.addHandler(fh)


def close_run_log():
    """Detach and close the run.log handler of the last `drops run` in this process (if any)."""
    from drops_core.pipeline.runlog import RunLogHandler

    root = logging.getLogger("drops")
    for h in [h for h in root.handlers if isinstance(h, RunLogHandler)]:
        root.removeHandler(h)
        h.close()


def pipeline_options(f):
    f = click.option(
        "--pipeline",
        "pipeline_path",
        type=click.Path(dir_okay=False),
        default=None,
        help="pipeline.yaml to use (default: the project's).",
    )(f)
    f = click.option(
        "--set",
        "overrides",
        multiple=True,
        metavar="STAGE.PARAM=VALUE",
        help="Override a param (repeatable); values are YAML.",
    )(f)
    f = click.option("--profile", default="cpu", show_default=True, help="Params profile from pipeline.yaml.")(f)
    return f


def make_runner(seq, profile, overrides, pipeline_path, rehash_scene=False):
    from drops_core.pipeline import Runner, load_pipeline

    cfg = load_pipeline(pipeline_path, profile=profile, overrides=overrides)
    return Runner(cfg, seq, rehash_scene=rehash_scene)


def out_or_default(out, src) -> Path:
    from drops_core.scene.format import scenes_root

    return Path(out) if out else scenes_root() / Path(src).stem


def _click_type(hint):
    """The click type of a field's annotation: ``X | None`` is X."""
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        hint = args[0] if len(args) == 1 else hint
    if hint not in (int, float, str, bool):
        raise TypeError(f"no click type for {hint!r}: give one in the field's cli metadata")
    return hint


def dataclass_options(cls):
    """A decorator adding one click option per field of dataclass ``cls`` that has ``cli`` metadata, in field order:
    the option ``--field-name`` (or the metadata's ``flag``) into the parameter named as the field, its default and
    type the field's (``choices``: a click.Choice), the rest of the metadata (help, show_default, multiple, ...)
    passed to click.option as it is. So an option a library dataclass declares is never retyped with its default."""
    hints = typing.get_type_hints(cls)
    options = []
    for f in dataclasses.fields(cls):
        if "cli" not in f.metadata:
            continue
        kw = dict(f.metadata["cli"])
        flag = kw.pop("flag", "--" + f.name.replace("_", "-"))
        if f.default is not dataclasses.MISSING:
            kw["default"] = f.default
        if "choices" in kw:
            kw["type"] = click.Choice(list(kw.pop("choices")))
        elif "type" not in kw:
            kw["type"] = _click_type(hints[f.name])
        options.append(click.option(flag, f.name, **kw))

    def decorate(fn):
        for option in reversed(options):
            fn = option(fn)
        return fn

    return decorate

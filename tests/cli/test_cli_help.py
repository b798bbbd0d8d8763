"""Every command's ``--help`` text and parameters, snapshotted: a refactor of the CLI must leave each one as it is.

``tests/snapshots/cli_help.json`` maps each command path ("drops", "drops prepare demo", ...) to its help text, at
a fixed width (:data:`WIDTH`) so the terminal does not matter, and to its parameters as click describes them
(``to_info_dict``: names, flags, types, defaults, multiple, required — the defaults the help does not show too).
It was generated from the CLI before the issue-27 split of ``drops_core/cli.py`` into a package; after an
intended change of a command's help or options, regenerate it with

    .venv/bin/python -m tests.cli.test_cli_help --update

and commit the diff with the change that made it.
"""

from __future__ import annotations

import functools
import json
import sys
from pathlib import Path

import click
from click.testing import CliRunner

SNAPSHOT = Path(__file__).resolve().parents[1] / "snapshots" / "cli_help.json"
WIDTH = 120


def _paths(cmd: click.Command, path: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """Every command path under ``cmd`` (itself first), depth first, subcommands sorted by name."""
    out = [path]
    if isinstance(cmd, click.Group):
        for name in sorted(cmd.commands):
            out += _paths(cmd.commands[name], path + (name,))
    return out


def _command(cli: click.Group, path: tuple[str, ...]) -> click.Command:
    cmd = cli
    for name in path:
        cmd = cmd.commands[name]
    return cmd


def _params(cmd: click.Command) -> list[dict]:
    # through JSON, as the snapshot file holds them (tuples become lists, other values their repr)
    return json.loads(json.dumps([p.to_info_dict() for p in cmd.params], default=repr))


@functools.cache
def current() -> dict[str, dict]:
    """{"help": {command path: help text}, "params": {command path: [parameter descriptions]}}."""
    from drops_core.cli import cli

    runner = CliRunner()
    out = {"help": {}, "params": {}}
    for path in _paths(cli):
        res = runner.invoke(
            cli, [*path, "--help"], prog_name="drops", terminal_width=WIDTH, max_content_width=WIDTH, color=False
        )
        assert res.exit_code == 0, (path, res.output)
        name = " ".join(("drops",) + path)
        out["help"][name] = res.output
        out["params"][name] = _params(_command(cli, path))
    return out


def test_help_texts_unchanged():
    want = json.loads(SNAPSHOT.read_text())["help"]
    got = current()["help"]
    assert sorted(got) == sorted(want), "commands added or removed"
    for name in want:
        assert got[name] == want[name], f"`{name} --help` changed"


def test_parameters_unchanged():
    want = json.loads(SNAPSHOT.read_text())["params"]
    got = current()["params"]
    assert sorted(got) == sorted(want), "commands added or removed"
    for name in want:
        assert got[name] == want[name], f"the parameters of `{name}` changed"


def test_every_group_and_subcommand_covered():
    names = set(json.loads(SNAPSHOT.read_text())["help"])
    assert {"drops", "drops run", "drops prepare", "drops prepare demo", "drops batch"} <= names
    assert len(names) >= 20


if __name__ == "__main__":
    if sys.argv[1:] != ["--update"]:
        sys.exit("usage: python -m tests.cli.test_cli_help --update")
    SNAPSHOT.parent.mkdir(parents=True, exist_ok=True)
    SNAPSHOT.write_text(json.dumps(current(), indent=1, ensure_ascii=False) + "\n")
    print(f"wrote {SNAPSHOT}")

"""The CLI's layout (issue 27): one module per command group, each command one call into the library (no command
reaches into the artifact store), options a library dataclass declares generated from it, and the size limits of
``drops_core/`` (no module over 400 lines outside motion/ and preprocess/, no function over 60 lines)."""

from __future__ import annotations

import ast
import dataclasses
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CLI = ROOT / "drops_core" / "cli"
MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 60
UNLIMITED_MODULES = ("drops_core/motion/", "drops_core/preprocess/")  # reshaped by the motion-fit issue


def _sources():
    for p in sorted((ROOT / "drops_core").rglob("*.py")):
        yield p.relative_to(ROOT).as_posix(), p.read_text()


def test_no_module_over_400_lines():
    long = [
        f"{rel}: {len(src.splitlines())} lines"
        for rel, src in _sources()
        if len(src.splitlines()) > MAX_MODULE_LINES and not rel.startswith(UNLIMITED_MODULES)
    ]
    assert not long, long


def test_no_function_over_60_lines():
    long = []
    for rel, src in _sources():
        for node in ast.walk(ast.parse(src)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{rel}:{node.lineno} {node.name}: {n} lines")
    assert not long, long


def test_no_command_reaches_into_the_store():
    """Commands ask the Runner (``fitted_model()``, ``evaluate_artifact()``, ``store_root``, ...) or a library entry
    point (drops_core.fitted, suites, batch); ``r.store`` and its methods stay behind them."""
    hits = []
    for p in sorted(CLI.glob("*.py")):
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.Attribute) and node.attr in ("store", "is_complete", "read_manifest", "lock"):
                hits.append(f"{p.name}:{node.lineno} .{node.attr}")
    assert not hits, hits


def test_batch_options_are_generated_from_batch_options():
    from drops_core.batch import BatchOptions
    from drops_core.cli import cli

    params = {p.name: p for p in cli.commands["batch"].params}
    fields = [f for f in dataclasses.fields(BatchOptions) if "cli" in f.metadata]
    assert [f.name for f in fields] == [n for n in params if n not in ("suite_path", "no_skip_cached", "out_dir")]
    for f in fields:
        if f.default is not dataclasses.MISSING:
            assert params[f.name].default == f.default, f.name
        assert params[f.name].help == f.metadata["cli"]["help"], f.name
    # and the command's source retypes none of them
    src = (CLI / "batch.py").read_text()
    assert all(f'"--{f.name.replace("_", "-")}"' not in src for f in fields)


def test_python_dash_m_drops_core_cli():
    p = subprocess.run(
        [sys.executable, "-m", "drops_core.cli", "--help"], capture_output=True, text=True, cwd=ROOT, timeout=300
    )
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("Usage: drops [OPTIONS] COMMAND [ARGS]..."), p.stdout

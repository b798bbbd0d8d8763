"""The layers of drops_core (docs/architecture.md) as the import-linter contracts in pyproject.toml: the repository
keeps them, and a planted upward import breaks them (so the check can fail)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")
pytestmark = pytest.mark.skipif(not LINT_IMPORTS.exists(), reason="import-linter is not installed (make setup)")


def _lint(cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache"], cwd=cwd, capture_output=True, text=True, env={"PYTHONPATH": str(cwd)}
    )


def test_the_repository_keeps_its_layers():
    res = _lint(ROOT)
    assert res.returncode == 0, res.stdout[-3000:]
    assert "0 broken" in res.stdout


def _copy(tmp_path: Path) -> Path:
    for name in ("drops_core", "stages"):
        shutil.copytree(ROOT / name, tmp_path / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    return tmp_path


def test_planted_imports_break_the_contracts(tmp_path):
    """One copy, two planted imports: an upward one (render sits below motion) and the library importing a stage."""
    root = _copy(tmp_path)
    for rel, line in (
        ("drops_core/render/projection.py", "from drops_core.motion import losses  # planted"),
        ("drops_core/export.py", "import stages.export  # planted"),
    ):
        path = root / rel
        path.write_text(path.read_text() + "\n" + line + "\n")
    res = _lint(root)
    assert res.returncode == 1
    assert "drops_core.render is not allowed to import drops_core.motion" in res.stdout
    assert "the library never imports a stage" in res.stdout and "3 kept" not in res.stdout

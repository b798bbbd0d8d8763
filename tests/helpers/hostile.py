"""Helpers of the hostile-environment tests (issue 30): a toy pipeline project, the CLI in-process, the one-line
error check, and real mounts (a small tmpfs for a full disk, a read-only bind mount) where this machine allows them
(root); otherwise the test is skipped with the reason."""

from __future__ import annotations

import contextlib
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from click.testing import CliRunner

from drops_core.cli import cli


def make_project(root: Path, package: str, stages: dict[str, str], pipeline: str, monkeypatch) -> Path:
    """A pipeline project under ``root``: ``package/<name>.py`` per stage source, ``pipeline.yaml``; on sys.path."""
    pkg = root / package
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    for name, src in stages.items():
        (pkg / f"{name}.py").write_text(textwrap.dedent(src))
    (root / "pipeline.yaml").write_text(textwrap.dedent(pipeline))
    monkeypatch.syspath_prepend(str(root))
    for m in [k for k in sys.modules if k == package or k.startswith(package + ".")]:
        del sys.modules[m]
    return root / "pipeline.yaml"


def drops(*args):
    """``drops ARGS`` in this process (stdout and stderr together in ``.output``)."""
    return CliRunner().invoke(cli, [str(a) for a in args])


def assert_one_line_error(res, *fragments: str):
    """Exit 2, exactly one ``error:`` line that holds every fragment, no traceback."""
    out = res.output
    assert res.exit_code == 2, out
    assert "Traceback" not in out and "--- Logging error ---" not in out, out
    errors = [ln for ln in out.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1, out
    for f in fragments:
        assert f in errors[0], out
    return errors[0]


def tree(root: Path) -> dict[str, bytes | str]:
    """{relative path: bytes of a file / 'dir' / 'link -> target'} of everything under ``root`` (links not followed)."""
    out: dict[str, bytes | str] = {}
    for p in sorted(Path(root).rglob("*")):
        rel = str(p.relative_to(root))
        if p.is_symlink():
            out[rel] = f"link -> {p.readlink()}"
        elif p.is_dir():
            out[rel] = "dir"
        else:
            out[rel] = p.read_bytes()
    return out


def _mount(*args: str):
    r = subprocess.run(["mount", *args], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"mount {' '.join(args)} is not permitted here ({r.stderr.strip() or r.returncode})")


@contextlib.contextmanager
def tmpfs(path: Path, size: str):
    """A real file system of ``size`` (e.g. "64k") mounted at ``path``: writes past it fail with ENOSPC."""
    path.mkdir(parents=True, exist_ok=True)
    _mount("-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path))
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


@contextlib.contextmanager
def readonly(path: Path):
    """``path`` made read-only in place by a real read-only bind mount of itself."""
    _mount("--bind", str(path), str(path))
    try:
        r = subprocess.run(["mount", "-o", "remount,ro,bind", str(path)], capture_output=True, text=True)
        if r.returncode != 0:
            pytest.skip(f"a read-only bind mount is not permitted here ({r.stderr.strip()})")
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)

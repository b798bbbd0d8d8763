"""Content digests: files (with a stat-keyed cache so large scenes are hashed once), code, params.

Code is digested by meaning, not bytes: a Python source's digest is sha256 of its AST with docstrings removed (so
comment- and docstring-only edits keep every key), other sources (the C++ kernel, globs) by their bytes. Files are
named relative to their package root (``drops_core/preprocess/tracks.py``), wherever the pipeline file lives.
"""

from __future__ import annotations

import ast
import contextlib
import hashlib
import importlib.util
import json
import os
import time
from pathlib import Path

from drops_core.errors import DropsError

_CHUNK = 1 << 20


def sha256_file(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            b = f.read(_CHUNK)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


def sha256_json(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str).encode()).hexdigest()


class InputChangedError(DropsError):
    """A file a stage reads outside the store changed between the computing of its key and the commit."""


def file_stamp(path: Path) -> list[int]:
    """[size, mtime_ns, ctime_ns, inode]: any write, replacement or restore of a file changes it (ctime)."""
    st = Path(path).stat()
    return [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino]


RACY_WINDOW_NS = 2_000_000_000  # a file changed this close to its hashing may change again within the same stamp


class FileDigestCache:
    """sha256 of files keyed by (absolute path, size, mtime_ns, ctime_ns, inode), persisted as JSON next to the store.

    An entry is only trusted when the file's stamps are the ones recorded *and* the file was last changed well before
    it was hashed (a write within :data:`RACY_WINDOW_NS` of the hashing could leave the same size and mtime, so such
    entries are re-hashed). ctime cannot be set back by ``touch -r`` or a copy that keeps mtime, so an in-place edit
    that restores size and mtime still misses. ``rehash=True`` ignores the cache (``drops status --verify``)."""

    def __init__(self, path: Path | None, rehash: bool = False):
        self.path = path
        self.rehash = rehash
        self._data: dict[str, list] = {}
        self.seen: dict[str, list[int]] = {}  # absolute path -> the stamps it had when digested here
        self._dirty = False
        if path is not None and path.is_file():
            try:
                self._data = json.loads(path.read_text())
            except (json.JSONDecodeError, OSError):
                self._data = {}

    def digest(self, file) -> str:
        file = Path(file).resolve()
        stamp = file_stamp(file)
        key = str(file)
        self.seen[key] = stamp
        hit = self._data.get(key)
        if (
            not self.rehash
            and hit
            and len(hit) == 6
            and hit[:4] == stamp
            and max(stamp[1], stamp[2]) + RACY_WINDOW_NS < hit[4]
        ):
            return hit[5]
        d = sha256_file(file)
        if file_stamp(file) != stamp:  # written while it was hashed: the digest may be of neither version
            raise InputChangedError(f"{file} changed while drops hashed it: re-run once it stays put")
        self._data[key] = stamp + [time.time_ns(), d]
        self._dirty = True
        return d

    def changed(self, files) -> list[str]:
        """Those of ``files`` (digested here before) whose stamps differ now: written, replaced or removed since."""
        out = []
        for f in files:
            key = str(Path(f).resolve())
            try:
                now = file_stamp(Path(key))
            except OSError:
                now = None
            if now != self.seen.get(key):
                out.append(key)
        return out

    def save(self):
        if self.path is None or not self._dirty:
            return
        tmp = self.path.parent / f".{self.path.name}.{os.getpid()}-{time.time_ns()}.part"
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_text(json.dumps(self._data))
            os.replace(tmp, self.path)
        except OSError:  # only a cache: a full disk or read-only store costs a re-hash next time, not the run
            with contextlib.suppress(OSError):
                tmp.unlink(missing_ok=True)
        self._dirty = False


_SOURCE_MEMO: dict[tuple, str] = {}


def source_digest(path: Path) -> str:
    """sha256 of a Python source's AST without docstrings (comments and layout do not count); other files (and
    Python that does not parse) by their bytes. Memoised per process on the file's stat stamps."""
    path = Path(path)
    st = path.stat()
    memo = (str(path.resolve()), st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino)
    if memo not in _SOURCE_MEMO:
        _SOURCE_MEMO[memo] = _source_digest(path)
    return _SOURCE_MEMO[memo]


def _source_digest(path: Path) -> str:
    if path.suffix != ".py":
        return sha256_file(path)
    try:
        tree = ast.parse(path.read_bytes(), filename=str(path))
    except (SyntaxError, ValueError):
        return sha256_file(path)
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if (
                body
                and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)
            ):
                node.body = body[1:] or [ast.Pass()]
    return hashlib.sha256(ast.dump(tree, include_attributes=False).encode()).hexdigest()


def module_file(module: str) -> Path:
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:
        raise ModuleNotFoundError(f"stage module '{module}' not found")
    return Path(spec.origin)


PROJECT_PACKAGES = ("drops_core", "stages")
NATIVE_SOURCES = (".cpp", ".h", ".cu")


_IMPORTS_MEMO: dict[tuple, set[str]] = {}


def _imported_project_modules(path: Path, package: str, roots: tuple[str, ...]) -> set[str]:
    """Dotted names of project modules imported by the source file ``path`` (static, via the AST; memoised per
    process on the file's stat stamps)."""
    st = path.stat()
    memo = (str(path), package, roots, st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino)
    if memo not in _IMPORTS_MEMO:
        _IMPORTS_MEMO[memo] = _parse_imports(path, package, roots)
    return _IMPORTS_MEMO[memo]


def _parse_imports(path: Path, package: str, roots: tuple[str, ...]) -> set[str]:
    try:
        tree = ast.parse(path.read_text(), filename=str(path))
    except (OSError, SyntaxError):
        return set()
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative import: resolve against the module's package
                base = package.split(".")
                base = base[: len(base) - node.level + 1] if node.level > 1 else base
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names.add(mod)
            names.update(f"{mod}.{a.name}" for a in node.names)  # `from pkg import module`
    return {n for n in names if n.split(".")[0] in roots}


def module_closure(module: str) -> dict[str, Path]:
    """{dotted name: source file} of ``module`` and every project module it imports, transitively (project =
    drops_core, stages and the stage module's own top-level package)."""
    roots = PROJECT_PACKAGES + (module.split(".")[0],)
    seen: dict[str, Path] = {}
    todo = [module]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        try:
            spec = importlib.util.find_spec(name)
        except (ImportError, ValueError):
            spec = None
        if spec is None or spec.origin is None or not spec.origin.endswith(".py"):
            continue
        path = Path(spec.origin)
        seen[name] = path
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        parents = [".".join(name.split(".")[:i]) for i in range(1, name.count(".") + 1)]
        todo.extend(parents)  # package __init__ files run on import too
        todo.extend(_imported_project_modules(path, package, roots))
    return seen


def package_root(name: str, path: Path) -> Path:
    """The folder holding the top-level package of module ``name`` (whose source is ``path``)."""
    depth = name.count(".") + (1 if path.name == "__init__.py" else 0)
    return path.resolve().parents[depth]


# Modules whose code shapes every stage's result (how a stage is run and how a scene is read): in every stage's key.
CORE_MODULES = ("drops_core.pipeline.runner", "drops_core.pipeline.context", "drops_core.scene.format")


def code_digest(module: str, extra_globs: list[str], root: Path) -> dict[str, str]:
    """{file: digest} for the stage module, the runner and scene format (:data:`CORE_MODULES`), every project module
    they import (transitively, found statically), native sources (.cpp/.h/.cu) beside those modules, and every file
    matching the stage's ``code`` globs (relative to the pipeline file's folder ``root``; for anything else the stage
    reads at run time). Module files are named relative to their package root, glob matches relative to ``root``;
    Python sources are digested by :func:`source_digest`."""
    module_file(module)  # a clear error for a missing stage module
    named: dict[str, Path] = {}
    for m in (module,) + CORE_MODULES:
        for name, path in module_closure(m).items():
            base = package_root(name, path)
            named[path.resolve().relative_to(base).as_posix()] = path
            for ext in NATIVE_SOURCES:  # compiled-on-demand sources beside the modules (the C++ rasteriser)
                for p in path.parent.glob(f"*{ext}"):
                    named[p.resolve().relative_to(base).as_posix()] = p
    for g in extra_globs:
        for p in sorted(root.glob(g)):
            if p.is_file():
                named[p.relative_to(root).as_posix()] = p
    return {rel: source_digest(p) for rel, p in sorted(named.items())}

"""Content digests: files (with a size/mtime-keyed cache so large scenes are hashed once), code, params."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
from pathlib import Path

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


class FileDigestCache:
    """sha256 of files keyed by (absolute path, size, mtime_ns), persisted as JSON next to the store."""

    def __init__(self, path: Path | None):
        self.path = path
        self._data: dict[str, list] = {}
        self._dirty = False
        if path is not None and path.is_file():
            try:
                self._data = json.loads(path.read_text())
            except (json.JSONDecodeError, OSError):
                self._data = {}

    def digest(self, file) -> str:
        file = Path(file).resolve()
        st = file.stat()
        key = str(file)
        hit = self._data.get(key)
        if hit and hit[0] == st.st_size and hit[1] == st.st_mtime_ns:
            return hit[2]
        d = sha256_file(file)
        self._data[key] = [st.st_size, st.st_mtime_ns, d]
        self._dirty = True
        return d

    def save(self):
        if self.path is None or not self._dirty:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps(self._data))
        os.replace(tmp, self.path)
        self._dirty = False


def module_file(module: str) -> Path:
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:
        raise ModuleNotFoundError(f"stage module '{module}' not found")
    return Path(spec.origin)


PROJECT_PACKAGES = ("drops_core", "stages")
NATIVE_SOURCES = (".cpp", ".h", ".cu")


def _imported_project_modules(path: Path, package: str, roots: tuple[str, ...]) -> set[str]:
    """Dotted names of project modules imported by the source file ``path`` (static, via the AST)."""
    import ast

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


def module_closure(module: str) -> set[Path]:
    """Source files of ``module`` and every project module it imports, transitively (project = drops_core, stages
    and the stage module's own top-level package)."""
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
    return set(seen.values())


def code_digest(module: str, extra_globs: list[str], root: Path) -> dict[str, str]:
    """{file: sha256} for the stage module, every project module it imports (transitively, found statically),
    native sources (.cpp/.h/.cu) beside those modules, and every file matching the stage's ``code`` globs
    (repo-relative; for anything else the stage reads at run time)."""
    module_file(module)  # a clear error for a missing stage module
    closure = module_closure(module)
    files = {str(p) for p in closure}
    for d in {p.parent for p in closure}:  # compiled-on-demand sources beside the modules (the C++ rasteriser)
        files.update(str(p) for ext in NATIVE_SOURCES for p in d.glob(f"*{ext}"))
    for g in extra_globs:
        matches = sorted(root.glob(g))
        files.update(str(p) for p in matches if p.is_file())
    out = {}
    for f in sorted(files):
        p = Path(f)
        try:
            rel = str(p.resolve().relative_to(root.resolve()))
        except ValueError:
            rel = p.name
        out[rel] = sha256_file(p)
    return out

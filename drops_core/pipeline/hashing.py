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


def code_digest(module: str, extra_globs: list[str], root: Path) -> dict[str, str]:
    """{file: sha256} for the stage module and every file matching its ``code`` globs (repo-relative)."""
    files = {str(module_file(module))}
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

"""What a stage reads outside the store, for its cache key: the files its params name.

A param names a file when it is called ``path`` or ``checkpoint`` or ends in ``_path`` / ``_checkpoint`` (in any
param group) and its value is a non-empty string; the file (or every file of the folder) is in the stage's key by
content, so replacing it makes the stage stale, and the runner checks before the commit that it did not change
while the stage ran."""

from __future__ import annotations

import re
from pathlib import Path

from drops_core.pipeline.hashing import FileDigestCache, sha256_json

FILE_PARAM = re.compile(r"^(?:path|checkpoint)$|_(?:path|checkpoint)$")


def param_files(params: dict, prefix: str = "") -> dict[str, Path]:
    """{dotted param name: path} of the params in ``params`` (nested groups included) that name a file."""
    out: dict[str, Path] = {}
    for k, v in params.items():
        if isinstance(v, dict):
            out.update(param_files(v, f"{prefix}{k}."))
        elif isinstance(v, str) and v and FILE_PARAM.search(str(k)):
            out[f"{prefix}{k}"] = Path(v).expanduser()
    return out


def files_of(path: Path) -> list[Path]:
    """The file itself, or every regular file under a folder (sorted); [] when there is nothing there."""
    if path.is_file():
        return [path]
    if path.is_dir():
        return sorted(p for p in path.rglob("*") if p.is_file())
    return []


def param_file_digests(params: dict, digests: FileDigestCache) -> tuple[dict[str, str], list[Path]]:
    """({dotted param: content digest, "missing" when absent}, every file digested) for the params naming files."""
    out, read = {}, []
    for name, path in sorted(param_files(params).items()):
        files = files_of(path)
        read += files
        if not files:
            out[name] = "missing"
        elif files == [path]:
            out[name] = digests.digest(path)
        else:
            out[name] = sha256_json({str(f.relative_to(path)): digests.digest(f) for f in files})
    return out, read

"""Content-hashed artifact store.

Layout: ``<store>/<scene name>/<stage>/<key>/`` holds the stage's outputs plus ``manifest.json`` (files, sizes,
sha256, the key's ingredients and what the stage recorded). A folder is complete iff its manifest exists: stages write
into ``<stage>/.tmp-<key>-<pid>/`` and the finished folder is renamed into place, so an interrupted run (Ctrl-C or
``kill -9``) leaves only a ``.tmp-*`` folder, which the next run ignores and ``drops gc`` removes.
``<stage>/last.json`` remembers the ingredients of the last successful run so ``drops status`` can say why a stage
is stale.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

from drops_core.pipeline.hashing import sha256_file

MANIFEST = "manifest.json"


def default_store_root() -> Path:
    return Path(os.environ.get("DROPS_ARTIFACTS", "artifacts"))


class ArtifactStore:
    def __init__(self, root=None):
        self.root = Path(root) if root is not None else default_store_root()

    # -- paths ---------------------------------------------------------------------------------------------------
    def stage_dir(self, scene: str, stage: str) -> Path:
        return self.root / scene / stage

    def artifact_dir(self, scene: str, stage: str, key: str) -> Path:
        return self.stage_dir(scene, stage) / key

    def scratch_dir(self, scene: str, stage: str, key: str) -> Path:
        """Resumable work space of a run (``.scratch-<key>``): survives interruption, removed on commit."""
        d = self.stage_dir(scene, stage) / f".scratch-{key}"
        d.mkdir(parents=True, exist_ok=True)
        return d

    # -- queries -------------------------------------------------------------------------------------------------
    def is_complete(self, scene: str, stage: str, key: str) -> bool:
        """Manifest present and every listed file present with its recorded size (cheap; no re-hash)."""
        d = self.artifact_dir(scene, stage, key)
        m = self.read_manifest(d)
        if m is None:
            return False
        for rel, info in m.get("files", {}).items():
            p = d / rel
            if not p.is_file() or p.stat().st_size != info["size"]:
                return False
        return True

    @staticmethod
    def read_manifest(d: Path) -> dict | None:
        return _read_json(Path(d) / MANIFEST)

    def verify(self, scene: str, stage: str, key: str) -> list[str]:
        """Re-hash every file of an artifact; returns the altered/missing ones (empty list = intact)."""
        d = self.artifact_dir(scene, stage, key)
        m = self.read_manifest(d)
        if m is None:
            return [f"{d}: no manifest"]
        bad = []
        for rel, info in m["files"].items():
            p = d / rel
            if not p.is_file():
                bad.append(f"{rel}: missing")
            elif p.stat().st_size != info["size"] or sha256_file(p) != info["sha256"]:
                bad.append(f"{rel}: content changed")
        return bad

    def quarantine(self, scene: str, stage: str, key: str) -> Path:
        """Move an altered artifact aside (``.corrupt-<key>-<time>``) so the next run rebuilds it."""
        d = self.artifact_dir(scene, stage, key)
        dst = d.parent / f".corrupt-{key}-{int(time.time())}"
        os.replace(d, dst)
        return dst

    # -- writing -------------------------------------------------------------------------------------------------
    def begin(self, scene: str, stage: str, key: str) -> Path:
        """A fresh temporary folder for a stage run."""
        sd = self.stage_dir(scene, stage)
        sd.mkdir(parents=True, exist_ok=True)
        tmp = sd / f".tmp-{key}-{os.getpid()}-{time.time_ns()}"
        tmp.mkdir()
        return tmp

    def commit(self, tmp: Path, scene: str, stage: str, key: str, record: dict) -> Path:
        """Write the manifest (sha256 of every file) and atomically rename ``tmp`` into place."""
        files = {}
        for p in sorted(tmp.rglob("*")):
            if p.is_file():
                rel = str(p.relative_to(tmp))
                files[rel] = {"size": p.stat().st_size, "sha256": sha256_file(p)}
        manifest = dict(record)
        manifest["files"] = files
        manifest["created"] = time.strftime("%Y-%m-%dT%H:%M:%S")
        mtmp = tmp / (MANIFEST + ".part")
        mtmp.write_text(json.dumps(manifest, indent=2, default=str))
        os.replace(mtmp, tmp / MANIFEST)
        final = self.artifact_dir(scene, stage, key)
        if final.exists():  # --force over an existing artifact: move the old one aside first
            old = final.parent / f".old-{key}-{time.time_ns()}"
            os.replace(final, old)
            shutil.rmtree(old, ignore_errors=True)
        os.replace(tmp, final)
        (final.parent / "last.json.part").write_text(json.dumps({"key": key, **record}, indent=2, default=str))
        os.replace(final.parent / "last.json.part", final.parent / "last.json")
        refs = self.refs(scene, stage)
        refs[str(record.get("profile", "default"))] = key
        (final.parent / "refs.json.part").write_text(json.dumps(refs, indent=2))
        os.replace(final.parent / "refs.json.part", final.parent / "refs.json")
        return final

    def refs(self, scene: str, stage: str) -> dict[str, str]:
        """{profile: key} of the last successful run per profile (what ``drops gc`` keeps)."""
        return _read_json(self.stage_dir(scene, stage) / "refs.json") or {}

    def last(self, scene: str, stage: str) -> dict | None:
        return _read_json(self.stage_dir(scene, stage) / "last.json")

    def abort(self, tmp: Path):
        shutil.rmtree(tmp, ignore_errors=True)

    # -- garbage collection --------------------------------------------------------------------------------------
    def gc(self, keep: set[tuple[str, str, str]] = frozenset(), dry_run: bool = False) -> list[Path]:
        """Remove artifact folders that no profile's last run refers to (``refs.json``) and are not in ``keep``
        ((scene, stage, key) triples), plus leftover temporary and quarantined folders."""
        removed = []
        keep = set(keep)
        if self.root.is_dir():
            for scene_dir in (p for p in self.root.iterdir() if p.is_dir()):
                for stage_dir in (p for p in scene_dir.iterdir() if p.is_dir()):
                    for k in self.refs(scene_dir.name, stage_dir.name).values():
                        keep.add((scene_dir.name, stage_dir.name, k))
        if not self.root.is_dir():
            return removed
        for scene_dir in sorted(p for p in self.root.iterdir() if p.is_dir()):
            for stage_dir in sorted(p for p in scene_dir.iterdir() if p.is_dir()):
                for art in sorted(p for p in stage_dir.iterdir() if p.is_dir()):
                    if (scene_dir.name, stage_dir.name, art.name) in keep:
                        continue
                    removed.append(art)
                    if not dry_run:
                        shutil.rmtree(art, ignore_errors=True)
        return removed


def _read_json(path: Path) -> dict | None:
    """A JSON file's content, or None when it is missing or unreadable (an interrupted write)."""
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None

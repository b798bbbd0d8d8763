"""Content-hashed artifact store.

Layout: ``<store>/<scene name>/<stage>/<key>/`` holds the stage's outputs plus ``manifest.json`` (files, sizes,
sha256, the key's ingredients and what the stage recorded). A folder is complete when its manifest exists and every
file it lists is there with its recorded size (``is_complete``; ``drops status --verify`` re-hashes them): stages write
into ``<stage>/.tmp-<key>-<pid>/`` and the finished folder is renamed into place, so an interrupted run (Ctrl-C or
``kill -9``) leaves only a ``.tmp-*`` folder, which the next run ignores and ``drops gc`` removes.
``<stage>/last.json`` remembers the ingredients of the last successful run so ``drops status`` can say why a stage
is stale; ``<stage>/refs.json`` maps each profile to the key its last run *used* (built or found cached), which
``drops gc`` keeps.

Concurrency: a run holds its scene's lock (:class:`~drops_core.pipeline.lock.SceneLock`, ``<store>/<scene>/.lock``);
``gc`` takes the same lock per scene and skips a scene a live run holds. Every commit (rename into place, last.json,
refs.json) happens under a short per-stage lock, and every atomically replaced file is written to a temp name unique
to the process and moment first, so even unlocked concurrent commits never interleave.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

from drops_core.errors import DropsError
from drops_core.io.checked import disk_write_error
from drops_core.pipeline.hashing import sha256_file
from drops_core.pipeline.lock import SceneLock, StoreBusyError, short_lock
from drops_core.scene.format import check_safe_name

MANIFEST = "manifest.json"


def default_store_root() -> Path:
    return Path(os.environ.get("DROPS_ARTIFACTS", "artifacts"))


class ArtifactStore:
    def __init__(self, root=None):
        self.root = Path(root) if root is not None else default_store_root()

    # -- paths ---------------------------------------------------------------------------------------------------
    def stage_dir(self, scene: str, stage: str) -> Path:
        return self.root / check_safe_name(scene) / check_safe_name(stage, "stage name")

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
        dst = d.parent / f".corrupt-{key}-{time.time_ns()}"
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
        """Write the manifest (sha256 of every file) and atomically rename ``tmp`` into place (an existing artifact of
        the same key, e.g. under ``--force``, is replaced); then record the key in last.json and refs.json."""
        files = {}
        for p in sorted(tmp.rglob("*")):
            if p.is_file():
                rel = str(p.relative_to(tmp))
                files[rel] = {"size": p.stat().st_size, "sha256": sha256_file(p)}
        manifest = dict(record)
        manifest["files"] = files
        manifest["created"] = time.strftime("%Y-%m-%dT%H:%M:%S")
        write_json_atomic(tmp / MANIFEST, manifest)
        final = self.artifact_dir(scene, stage, key)
        with short_lock(final.parent):
            if final.exists():  # move the old one aside first (a rename cannot replace a non-empty folder)
                old = final.parent / f".old-{key}-{os.getpid()}-{time.time_ns()}"
                os.replace(final, old)
                shutil.rmtree(old, ignore_errors=True)
            os.replace(tmp, final)
            write_json_atomic(final.parent / "last.json", {"key": key, **record})
            self._set_ref(scene, stage, str(record.get("profile", "default")), key)
        return final

    def mark_used(self, scene: str, stage: str, key: str, profile: str):
        """Record that the last run of ``profile`` used the (cached) artifact ``key``, so ``gc`` keeps it."""
        if self.refs(scene, stage).get(profile) == key:
            return
        with short_lock(self.stage_dir(scene, stage)):
            self._set_ref(scene, stage, profile, key)

    def _set_ref(self, scene: str, stage: str, profile: str, key: str):
        """refs.json[profile] = key (call under the stage's short lock: read-modify-write)."""
        refs = self.refs(scene, stage)
        refs[profile] = key
        write_json_atomic(self.stage_dir(scene, stage) / "refs.json", refs)

    def lock(self, scene: str, what: str = "run") -> SceneLock:
        """The (not yet acquired) lock of ``scene``'s folder in this store."""
        return SceneLock(self.root / check_safe_name(scene), what=what)

    def refs(self, scene: str, stage: str) -> dict[str, str]:
        """{profile: key} of the last successful run per profile (what ``drops gc`` keeps)."""
        return _read_json(self.stage_dir(scene, stage) / "refs.json") or {}

    def last(self, scene: str, stage: str) -> dict | None:
        return _read_json(self.stage_dir(scene, stage) / "last.json")

    def abort(self, tmp: Path):
        shutil.rmtree(tmp, ignore_errors=True)

    # -- garbage collection --------------------------------------------------------------------------------------
    def gc(self, keep: set[tuple[str, str, str]] = frozenset(), dry_run: bool = False) -> GcReport:
        """Remove, per scene, the artifact folders no profile's last run used (``refs.json``) and not in ``keep``
        ((scene, stage, key) triples), plus leftover temporary, scratch and quarantined folders. A scene whose lock a
        live run holds is skipped whole (its temp and scratch folders are in use); the others are locked while
        they are cleaned, so a run cannot start on them meanwhile. ``dry_run`` lists exactly what would go."""
        report = GcReport()
        if not self.root.is_dir():
            return report
        for scene_dir in sorted(p for p in self.root.iterdir() if p.is_dir() and not p.name.startswith(".")):
            lock = SceneLock(scene_dir, what="gc")
            try:
                lock.acquire(wait=False)
            except StoreBusyError:
                report.skipped.append(lock.held_by())
                continue
            try:
                for stage_dir in sorted(p for p in scene_dir.iterdir() if p.is_dir()):
                    kept = set(self.refs(scene_dir.name, stage_dir.name).values())
                    kept |= {k for (sc, st, k) in keep if (sc, st) == (scene_dir.name, stage_dir.name)}
                    for art in sorted(p for p in stage_dir.iterdir() if p.is_dir() and p.name not in kept):
                        report.removed.append(art)
                        if not dry_run:
                            shutil.rmtree(art, ignore_errors=True)
            finally:
                lock.release()
        return report


class GcReport:
    """What ``gc`` removed (or would remove) and the scenes it skipped because a live run holds them."""

    def __init__(self):
        self.removed: list[Path] = []
        self.skipped: list[str] = []


def write_json_atomic(path: Path, obj):
    """Write ``obj`` as JSON to ``path`` through a temp file unique to this process and moment, then rename."""
    path = Path(path)
    tmp = path.parent / f".{path.name}.{os.getpid()}-{time.time_ns()}.part"
    try:
        tmp.write_text(json.dumps(obj, indent=2, default=str))
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise disk_write_error(path, e.strerror or str(e)) from e


def _read_json(path: Path) -> dict | None:
    """A JSON file's content, or None when it is missing or unreadable (an interrupted write)."""
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def claim_for_scene(folder: Path, name: str, scene_root: Path, env: str):
    """Mark ``folder`` (a scene's store or outputs folder, keyed by the scene's name) as belonging to the scene folder
    ``scene_root``; a second scene folder of the same name is refused while the first still exists (two scenes would
    share refs.json and outputs), a moved scene takes the claim over."""
    claim = Path(folder) / ".scene.json"
    mine = str(Path(scene_root).resolve())
    other = (_read_json(claim) or {}).get("root")
    if other and other != mine and (Path(other) / "scene.json").is_file():
        try:
            other_name = json.loads((Path(other) / "scene.json").read_text()).get("name")
        except (OSError, ValueError):
            other_name = None
        if other_name == name:
            raise DropsError(
                f"scene name '{name}' is already used in {folder.parent} by the scene {other} (this one "
                f'is {mine}): give one of them another "name" in scene.json, or set {env} to another '
                "folder"
            )
    if other != mine:
        write_json_atomic(claim, {"root": mine, "name": name})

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

import contextlib
import json
import os
import re
import shutil
import stat
import time
from pathlib import Path

from drops_core.errors import DropsError
from drops_core.io.checked import disk_write_error, is_disk_full, os_write_error
from drops_core.pipeline.hashing import sha256_file
from drops_core.pipeline.lock import SceneLock, StoreBusyError, short_lock
from drops_core.scene.spec import check_safe_name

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
        self.ensure_marker()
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

    # -- the store marker -----------------------------------------------------------------------------------------
    def ensure_marker(self):
        """Write ``<store>/.drops-store.json`` if it is absent (every run does, before it writes anything else):
        ``gc`` only ever cleans a folder that holds it."""
        marker = self.root / MARKER
        if not marker.is_file():
            self.root.mkdir(parents=True, exist_ok=True)
            write_json_atomic(marker, {"drops_store": STORE_FORMAT, "created": time.strftime("%Y-%m-%dT%H:%M:%S")})

    def check_is_store(self) -> bool:
        """Whether the root is a drops store: it has the marker, or (a store made before the marker existed) it holds
        artifact folders of the store's layout (``<scene>/<stage>/<key>/manifest.json`` whose ``key`` is the folder's
        name), in which case the marker is written now. Raise a DropsError for a folder that is neither; False when
        the root does not exist (nothing to clean)."""
        if not self.root.is_dir():
            return False
        if (self.root / MARKER).is_file():
            return True
        if _store_layout(self.root):
            self.ensure_marker()
            return True
        raise DropsError(
            f"{self.root} is not a drops artifact store (no {MARKER} and no <scene>/<stage>/<key>/manifest.json "
            "artifact folders): gc removes nothing there; check DROPS_ARTIFACTS"
        )

    # -- garbage collection --------------------------------------------------------------------------------------
    def gc(self, keep: set[tuple[str, str, str]] = frozenset(), dry_run: bool = False) -> GcReport:
        """Remove, per scene, the artifact folders no profile's last run used (``refs.json``) and not in ``keep``
        ((scene, stage, key) triples), plus leftover temporary, scratch and quarantined folders. Only what the store
        wrote is removed (:func:`_store_written`: names of its own pattern, artifacts with their manifest); links are
        never followed (``lstat``) and a root that is not a store is refused (:meth:`check_is_store`). A scene whose
        lock a live run holds is skipped whole (its temp and scratch folders are in use); the others are locked while
        they are cleaned, so a run cannot start on them meanwhile. ``dry_run`` lists exactly what would go."""
        report = GcReport()
        if not self.check_is_store():
            return report
        for scene_dir in _real_dirs(self.root):
            if not any((scene_dir / f).is_file() for f in SCENE_FILES):
                continue  # not a scene folder the store made (no lock was ever taken there): not gc's
            lock = SceneLock(scene_dir, what="gc")
            try:
                lock.acquire(wait=False)
            except StoreBusyError:
                report.skipped.append(lock.held_by())
                continue
            try:
                self._gc_scene(scene_dir, keep, dry_run, report)
            finally:
                lock.release()
        return report

    def _gc_scene(self, scene_dir: Path, keep, dry_run: bool, report: GcReport):
        for stage_dir in _real_dirs(scene_dir):
            kept = set(self.refs(scene_dir.name, stage_dir.name).values())
            kept |= {k for (sc, st, k) in keep if (sc, st) == (scene_dir.name, stage_dir.name)}
            for art in _real_dirs(stage_dir, hidden=True):
                if art.name in kept or not _store_written(art):
                    continue
                report.removed.append(art)
                if not dry_run:
                    _remove_tree(art)


MARKER = ".drops-store.json"
SCENE_FILES = (".lock", ".scene.json")  # every scene folder the store made holds these (a run's lock and claim)
STORE_FORMAT = 1
_KEY = r"[0-9a-f]{20}"
_STORE_NAMES = re.compile(rf"^(?:\.(?:tmp|old|corrupt)-{_KEY}-[0-9-]+|\.scratch-{_KEY})$")
_KEY_NAME = re.compile(rf"^{_KEY}$")


def _is_real_dir(p: Path) -> bool:
    """A folder, not a link to one (``lstat``: links are never followed)."""
    try:
        return stat.S_ISDIR(os.lstat(p).st_mode)
    except OSError:
        return False


def _real_dirs(folder: Path, hidden: bool = False) -> list[Path]:
    return sorted(p for p in folder.iterdir() if (hidden or not p.name.startswith(".")) and _is_real_dir(p))


def _store_written(d: Path) -> bool:
    """Whether the store made the folder ``d`` of a stage folder: a temporary, old, quarantined or scratch folder by
    its name, or an artifact (a key's name and a manifest recording that key)."""
    if _STORE_NAMES.match(d.name):
        return True
    if not _KEY_NAME.match(d.name):
        return False
    m = _read_json(d / MANIFEST)
    return isinstance(m, dict) and m.get("key") == d.name


def _store_layout(root: Path) -> bool:
    """Whether ``root`` holds at least one artifact folder of the store's layout (see :meth:`check_is_store`)."""
    for scene_dir in _real_dirs(root):
        for stage_dir in _real_dirs(scene_dir):
            if any(_KEY_NAME.match(a.name) and _store_written(a) for a in _real_dirs(stage_dir)):
                return True
    return False


def _remove_tree(d: Path):
    """Remove a folder the store wrote; links inside are removed, never followed (shutil's fd-based rmtree)."""
    if _is_real_dir(d):
        shutil.rmtree(d, ignore_errors=True)


class GcReport:
    """What ``gc`` removed (or would remove) and the scenes it skipped because a live run holds them."""

    def __init__(self):
        self.removed: list[Path] = []
        self.skipped: list[str] = []


def write_json_atomic(path: Path, obj, where: str = "DROPS_ARTIFACTS"):
    """Write ``obj`` as JSON to ``path`` through a temp file unique to this process and moment, then rename; a failed
    write is one line naming ``path`` (``where``: what to point elsewhere when the folder is read-only)."""
    path = Path(path)
    tmp = path.parent / f".{path.name}.{os.getpid()}-{time.time_ns()}.part"
    try:
        tmp.write_text(json.dumps(obj, indent=2, default=str))
        os.replace(tmp, path)
    except OSError as e:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        if is_disk_full(e):
            raise disk_write_error(path, e.strerror or str(e)) from e
        raise os_write_error(path, e, where) from e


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
        write_json_atomic(claim, {"root": mine, "name": name}, where=env)

"""The DAG runner: computes each stage's content key, tells what is cached / stale / missing and why, and runs
what is not cached, in dependency order.

A stage's key is sha256 over: its name, its code version (:func:`~drops_core.pipeline.hashing.code_digest`: its module,
the runner and scene format, everything they import, the native kernel sources and its ``code`` globs), its resolved
params, the keys of the stages it needs, the digest of the scene's files and the environment that changes numbers
(torch and numpy versions, device kind, and the thread count on the CPU, where runs are deterministic).

A run holds its scene's store lock for its whole length (a second run on the scene is refused, or waits with
``wait=True``) and records every stage it used, cached or built, in the stage's ``refs.json`` for ``drops gc``.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import os
import shutil
import sys
import time
from pathlib import Path

from drops_core.errors import DropsError, MissingArtifactError
from drops_core.io.checked import (
    ENVIRONMENT_ERRNOS,
    disk_write_error,
    is_disk_full,
    newest_file,
    os_write_error,
    torch_write_failed,
)
from drops_core.io.publish import ensure_dir, publish_file, publish_mirror, withdraw_stale
from drops_core.pipeline.config import PipelineConfig
from drops_core.pipeline.context import StageContext
from drops_core.pipeline.environment import numeric_environment, resolve_device
from drops_core.pipeline.hashing import FileDigestCache, InputChangedError, code_digest, sha256_json
from drops_core.pipeline.inputs import param_file_digests
from drops_core.pipeline.status import StageStatus, why_changed
from drops_core.pipeline.store import ArtifactStore, claim_for_scene
from drops_core.scene import Scene, load_scene
from drops_core.scene.spec import check_safe_name

log = logging.getLogger("drops")


def outputs_root() -> Path:
    return Path(os.environ.get("DROPS_OUTPUTS", "outputs"))


class Runner:
    """Runs the stages of ``config`` on one scene, caching in ``store``."""

    def __init__(
        self,
        config: PipelineConfig,
        scene: str | Path | Scene,
        store: ArtifactStore | None = None,
        show_progress: bool = True,
        rehash_scene: bool = False,
    ):
        self.config = config
        self.scene = scene if isinstance(scene, Scene) else load_scene(scene)
        self.scene_arg = self.scene.name if isinstance(scene, Scene) else str(scene)  # as the user named it
        self.store = store or ArtifactStore()
        self.show_progress = show_progress
        # per scene (two scenes run at once must not overwrite each other's cache)
        filehash = self.store.root / check_safe_name(self.scene.name) / ".filehash.json"
        self._digests = FileDigestCache(filehash, rehash=rehash_scene)
        self._env = numeric_environment(resolve_device(config.device))
        self._keys: dict[str, str] = {}
        self._ingredients: dict[str, dict] = {}
        self._reads: dict[str, list[Path]] = {}  # stage -> files outside the store its key covers
        self._scene_files: list[Path] = []
        self._scene_digest = self._digest_scene()
        for name in self.config.stages:
            self._compute_key(name)
        self._digests.save()

    # -- keys ----------------------------------------------------------------------------------------------------
    def _digest_scene(self) -> str:
        root = self.scene.root
        files = {"scene.json", "cameras.parquet"}
        if (root / "gt_tracks.parquet").is_file():
            files.add("gt_tracks.parquet")
        for v in self.scene.views:
            for p in (v.image, v.mask, v.depth):
                if p is not None:
                    files.add(str(Path(p).relative_to(root)))
        self._scene_files = [root / f for f in sorted(files)]
        return sha256_json({f: self._digests.digest(root / f) for f in sorted(files)})

    def _compute_key(self, name: str) -> str:
        spec = self.config.stages[name]
        files, read = param_file_digests(spec.params, self._digests)
        self._reads[name] = self._scene_files + read
        ingredients = {
            "stage": name,
            "code": code_digest(spec.module, spec.code, self.config.root),
            "params": spec.params,
            "files": files,
            "inputs": {d: self._keys[d] for d in spec.needs},
            "scene": self._scene_digest,
            "env": self._env,
        }
        self._ingredients[name] = ingredients
        self._keys[name] = sha256_json(ingredients)[:20]
        return self._keys[name]

    def key(self, name: str) -> str:
        return self._keys[name]

    def artifact(self, name: str) -> Path:
        return self.store.artifact_dir(self.scene.name, name, self._keys[name])

    def cached(self, name: str) -> bool:
        """Whether the store holds stage ``name``'s complete artifact for the current key."""
        return self.store.is_complete(self.scene.name, name, self._keys[name])

    @property
    def store_root(self) -> Path:
        return self.store.root

    @property
    def outputs_dir(self) -> Path:
        """``outputs/<scene>/``: the stages' published files, run.log, ``drops export``'s default folder."""
        return outputs_root() / self.scene.name

    def recorded_seconds(self, names) -> float:
        """The compute seconds the artifacts of stages ``names`` recorded in their manifests (what they cost when they
        were built, also when this run reused them from the cache)."""
        seconds = 0.0
        for name in names:
            seconds += float((self.store.read_manifest(self.artifact(name)) or {}).get("seconds", 0.0))
        return seconds

    def providers(self, name: str) -> list[str]:
        """The names in stage ``name``'s provider registry (its module's ``PROVIDERS``); [] for a stage without one."""
        registry = getattr(importlib.import_module(self.config.stages[name].module), "PROVIDERS", None)
        return registry.names() if registry is not None else []

    def fitted_model(self) -> Path:
        """The cached ``dmp_fit`` artifact (the fitted model) for the current key, or MissingArtifactError saying how
        to make it."""
        if "dmp_fit" not in self.config.stages:
            raise MissingArtifactError(f"{self.config.path} has no 'dmp_fit' stage, so there is no fitted model to use")
        if not self.cached("dmp_fit"):
            raise MissingArtifactError(
                f"no fitted model for scene '{self.scene.name}' with the current params/code "
                f"(profile {self.config.profile}): run `drops run {self.scene_arg}` first"
            )
        return self.artifact("dmp_fit")

    def evaluate_artifact(self) -> Path | None:
        """The cached ``evaluate`` artifact (metrics.json, the per-view tables) for the current key, else None."""
        if "evaluate" in self.config.stages and self.cached("evaluate"):
            return self.artifact("evaluate")
        return None

    # -- status --------------------------------------------------------------------------------------------------
    def status(self, verify: bool = False) -> list[StageStatus]:
        """Per stage: cached / stale / missing and why. With ``verify`` re-hash cached artifacts; altered ones are
        moved aside (the next run rebuilds them) and reported stale; that takes the scene's lock (no run may be in
        progress)."""
        if verify:
            with self.store.lock(self.scene.name, what="status --verify").acquire():
                return self._status(verify=True)
        return self._status(verify=False)

    def _status(self, verify: bool) -> list[StageStatus]:
        out = []
        states: dict[str, str] = {}
        for name in self.config.stages:
            key = self._keys[name]
            folder = self.artifact(name)
            reasons: list[str] = []
            info = {}
            if self.cached(name):
                state = "cached"
                m = self.store.read_manifest(folder) or {}
                info = m.get("info", {})
                if verify:
                    bad = self.store.verify(self.scene.name, name, key)
                    if bad:
                        moved = self.store.quarantine(self.scene.name, name, key)
                        state = "stale"
                        reasons = [
                            f"artifact altered on disk ({'; '.join(bad)}); moved to {moved.name}, "
                            "the next run rebuilds it"
                        ]
            else:
                last = self.store.last(self.scene.name, name)
                if last is None:
                    state, reasons = "missing", ["never run"]
                else:
                    state, reasons = "stale", why_changed(last, self._ingredients[name])
            if state != "cached":
                for d in self.config.stages[name].needs:
                    if states.get(d) != "cached":
                        reasons.append(f"upstream '{d}' is {states.get(d)}")
            states[name] = state
            out.append(StageStatus(name, state, key, reasons, folder if state == "cached" else None, info))
        return out

    # -- running -------------------------------------------------------------------------------------------------
    def plan(self, until: str | None = None, only: str | None = None) -> list[str]:
        if only is not None:
            self._check_stage(only)
            return [only]
        if until is None:
            return list(self.config.stages)
        self._check_stage(until)
        return self.config.upstream(until) + [until]

    def _check_stage(self, name):
        if name not in self.config.stages:
            raise DropsError(
                f"unknown stage '{name}' (stages in {self.config.path.name}: {', '.join(self.config.stages)})"
            )

    def run(
        self, until: str | None = None, force: tuple[str, ...] = (), only: str | None = None, wait: bool = False
    ) -> dict[str, dict]:
        """Run every stage not cached (``force`` re-runs the named ones). ``only`` runs one stage and requires its
        upstream artifacts to exist. Holds the scene's store lock throughout: when another run holds it, raise
        StoreBusyError naming it, or with ``wait`` queue behind it.
        Returns {stage: {"cached": bool, "seconds": float, "folder": str}}."""
        for f in force:
            self._check_stage(f)
        todo = self.plan(until=until, only=only)
        self.store.ensure_marker()
        with self.store.lock(self.scene.name).acquire(wait=wait):
            claim_for_scene(self.store.root / self.scene.name, self.scene.name, self.scene.root, "DROPS_ARTIFACTS")
            out_dir = ensure_dir(self.outputs_dir, outputs_root())
            claim_for_scene(out_dir, self.scene.name, self.scene.root, "DROPS_OUTPUTS")
            return self._run_locked(todo, force, only)

    def _run_locked(self, todo: list[str], force: tuple[str, ...], only: str | None) -> dict[str, dict]:
        if only is not None:
            for d in self.config.stages[only].needs:
                if not self.cached(d):
                    raise MissingArtifactError(
                        f"stage '{only}' needs the '{d}' artifact for the current params/code/scene, which is not "
                        f"in {self.store.root}; run `drops stage {d} {self.scene.name}` first or pass --with-deps"
                    )
        summary = {}
        out_dir = self.outputs_dir
        for name in todo:
            key = self._keys[name]
            cached = self.cached(name) and name not in force
            if cached:
                log.info("[%s] cached (%s)", name, key)
                self.store.mark_used(self.scene.name, name, key, self.config.profile)
                summary[name] = {"cached": True, "seconds": 0.0, "folder": str(self.artifact(name))}
            else:
                summary[name] = self._execute(name, out_dir)
            self._publish(name, out_dir)
        if all(s["cached"] for s in summary.values()):
            log.info(
                "nothing to do: all %d stage(s) cached for scene '%s' (profile %s)",
                len(summary),
                self.scene.name,
                self.config.profile,
            )
        return summary

    def _execute(self, name: str, out_dir: Path) -> dict:
        spec = self.config.stages[name]
        key = self._keys[name]
        inputs = {d: self.artifact(d) for d in spec.needs}
        for d, p in inputs.items():
            if not self.cached(d):
                raise MissingArtifactError(f"stage '{name}' needs '{d}' but its artifact {p} is missing")
        module = importlib.import_module(spec.module)
        if not hasattr(module, "run"):
            raise DropsError(f"stage module {spec.module} has no run(ctx) function")
        tmp = self.store.begin(self.scene.name, name, key)
        scratch = self.store.scratch_dir(self.scene.name, name, key)
        ctx = StageContext(
            stage=name,
            scene=self.scene,
            params=spec.params,
            config=spec.typed_params(),
            out=tmp,
            outputs_dir=out_dir,
            device=resolve_device(self.config.device),
            inputs=inputs,
            profile=self.config.profile,
            scratch=scratch,
            show_progress=self.show_progress and sys.stderr.isatty(),
        )
        log.info("[%s] start (key %s)", name, key)
        t0 = time.time()
        try:
            with _torch_state_for_stage(deterministic=ctx.device == "cpu"):
                module.run(ctx)
            missing = [o for o in spec.outs if not (tmp / o).exists()]
            if missing:
                raise DropsError(f"stage '{name}' did not write its declared outs: {', '.join(missing)}")
            self._check_reads_unchanged(name)
            seconds = time.time() - t0
            record = dict(self._ingredients[name])
            record.update({"key": key, "info": ctx.info, "seconds": seconds, "profile": self.config.profile})
            final = self.store.commit(tmp, self.scene.name, name, key, record)
        except BaseException as e:
            err = _write_error(e, tmp, scratch)  # before the abort: it names the file written last
            self.store.abort(tmp)
            log.error("[%s] failed after %.1f s; nothing was cached", name, time.time() - t0)
            if err is not None:
                raise err from e
            raise
        shutil.rmtree(scratch, ignore_errors=True)
        log.info("[%s] done in %.1f s -> %s", name, seconds, final)
        return {"cached": False, "seconds": seconds, "folder": str(final)}

    def _check_reads_unchanged(self, name: str):
        """Refuse to commit when a scene file or a file a param names changed (written, replaced, restored) since the
        key was computed from its content: what the stage read may not be what its key names."""
        changed = self._digests.changed(self._reads[name])
        if changed:
            more = f" (and {len(changed) - 1} more)" if len(changed) > 1 else ""
            raise InputChangedError(
                f"{changed[0]}{more} changed while stage '{name}' ran, after its cache key was computed from the "
                "content: nothing was cached; re-run once the files stay put"
            )

    def _publish(self, name: str, out_dir: Path):
        """Copy the stage's ``publish`` files (and folders) from its artifact to ``out_dir`` with the one safe
        publisher (:mod:`drops_core.io.publish`: no link followed, atomic, free space checked); a file the artifact
        records as left out (``mark_withdrawn``: skipped for size, turned off) is removed from ``out_dir``, and so is
        a file of a published folder that this artifact's folder does not have."""
        spec = self.config.stages[name]
        src = self.artifact(name)
        for rel in spec.publish:
            p = src / rel
            if p.is_dir():  # the folder's files and no others (an earlier run's extra files go)
                publish_mirror(p, out_dir / rel, outputs_root())
            elif p.is_file():
                publish_file(p, out_dir / rel, outputs_root())
        withdraw_stale(src, out_dir, outputs_root(), only=spec.publish)

    def referenced(self) -> set[tuple[str, str, str]]:
        return {(self.scene.name, n, k) for n, k in self._keys.items()}


def _write_error(e: BaseException, tmp: Path, scratch: Path) -> DropsError | None:
    """One line for a stage's failed write (full disk, read-only or forbidden store), naming the file: the error's
    own, else the file written last in the stage's folders (torch.save and some writers name none); None when
    ``e`` is not a failed write."""
    if is_disk_full(e) or torch_write_failed(e):  # torch.save wraps a full disk in a RuntimeError
        where = getattr(e, "filename", None) or newest_file(tmp, scratch) or tmp
        return disk_write_error(where, getattr(e, "strerror", None) or "write failed")
    if isinstance(e, OSError) and e.errno in ENVIRONMENT_ERRNOS:
        return os_write_error(e.filename or newest_file(tmp, scratch) or tmp, e, "DROPS_ARTIFACTS")
    return None


@contextlib.contextmanager
def _torch_state_for_stage(deterministic: bool):
    """Torch's process-wide state around one stage.

    * Threads: stages may set the intra-op thread count for themselves (``torch_threads`` params); the next stage
      run in the same process starts again from the count the process had (e.g. ``dmp_fit`` after
      ``canonical_refine``'s 1).
    * Determinism (``deterministic``, the CPU): torch's deterministic algorithms are on, so a stage re-run on the
      same inputs and thread count gives the same artifact. Without them the backward of an indexed gather
      (``x[idx]`` with repeated indices, e.g. the isometry losses' neighbour lookups) accumulates in thread order,
      and a 500-step motion fit drifted by ≈ 0.7 dB between two identical runs. On CUDA the flag stays as it is
      (gsplat's atomics are not deterministic anyway, and the deterministic kernels are slower there)."""
    import torch

    n = torch.get_num_threads()
    det, warn = torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled()
    if deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        yield
    finally:
        torch.set_num_threads(n)
        torch.use_deterministic_algorithms(det, warn_only=warn)

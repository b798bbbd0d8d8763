"""A scene's fitted model, as ``drops render`` and ``drops export`` use it: loaded from the runner's cached
``dmp_fit`` artifact (:meth:`~drops_core.pipeline.runner.Runner.fitted_model`: a clear error when there is none),
rendered from a camera table, or exported with the pipeline's export params."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

log = logging.getLogger("drops")


def load_fitted(r, path: Path | None = None):
    """The :class:`~drops_core.dynamic.DynamicModel` of runner ``r``'s cached fit (``path``: its folder, when the
    caller has it already), on the pipeline's device."""
    from drops_core.dynamic import DynamicModel
    from drops_core.pipeline.environment import resolve_device

    return DynamicModel.load(path or r.fitted_model(), device=resolve_device(r.config.device))


def render_cameras(r, cameras_path, out_dir) -> list[Path]:
    """``drops render``: every row of the camera table ``cameras_path`` rendered with runner ``r``'s fitted model
    into ``out_dir`` (:func:`drops_core.novel_view.render_camera_rows`); returns the files written."""
    from drops_core.novel_view import read_camera_table, render_camera_rows

    model = load_fitted(r)
    rows = read_camera_table(cameras_path)
    return render_camera_rows(model, rows, out_dir)


def export_params(r, per_frame_ply=None):
    """The pipeline's export params (profile and --set applied; a pipeline without an export stage: the project's),
    ``per_frame_ply`` replaced when given."""
    from drops_core.pipeline.config import stage_config

    spec = r.config.stages.get("export")
    cfg = spec.typed_params() if spec is not None and spec.params_class is not None else stage_config("export")
    if per_frame_ply is not None:
        cfg = dataclasses.replace(cfg, per_frame_ply=per_frame_ply)
    return cfg


def export_into(r, out: Path, per_frame_ply=None) -> list[Path]:
    """:func:`drops_core.export.export_all` of runner ``r``'s fitted model into ``out`` with the pipeline's export
    params; the report's metrics come from the cached evaluate artifact, if any."""
    from drops_core.export import export_all

    dmp = r.fitted_model()
    model = load_fitted(r, dmp)
    cfg = export_params(r, per_frame_ply)
    ev = r.evaluate_artifact()
    if ev is None:
        log.warning(
            "no cached evaluate artifact for '%s': the report has no metrics (run `drops run %s`)",
            r.scene.name,
            r.scene_arg,
        )
    return export_all(model, r.scene, out, cfg, eval_dir=ev, dmp_dir=dmp, log=log)


def export_fitted(r, out_dir=None, per_frame_ply=None, wait: bool = False) -> tuple[Path, list[Path]]:
    """``drops export``: :func:`export_into` ``out_dir`` (default ``outputs/<scene>/``) holding the scene's store lock
    (as a run does; ``wait`` queues behind a run that holds it); the files are written to a staging folder and
    published into the output folder one by one, atomically, through no link. Returns the folder and the files."""
    from drops_core.io.publish import staged
    from drops_core.pipeline.runner import outputs_root

    out = Path(out_dir) if out_dir else r.outputs_dir
    with r.store.lock(r.scene.name, what="export").acquire(wait=wait):
        with staged(out, out if out_dir else outputs_root()) as tmp:
            written = export_into(r, tmp, per_frame_ply)
    return out, written

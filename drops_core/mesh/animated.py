"""The export of ``animated.glb`` and ``animated.usdc``: the object's mesh (:mod:`.extract`) moved by the fitted
motion (:mod:`.skinning`), converted to the files' +Y-up axes (:mod:`.axes`), written by :mod:`.gltf` and
:mod:`.usd` — each only when its param is on and its estimated size is within ``animated_max_mb``.

A model with nothing to mesh (no foreground, an empty extraction, nothing left after cleaning) writes neither file
and logs one warning line with the reason; so does a file over the size bound (one info line, and the param to
raise). Colours: the canonical colours are fitted to the images' pixel values (sRGB-encoded); glTF's ``COLOR_0``
and USD's ``displayColor`` are linear, so they are converted (IEC 61966-2-1).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drops_core.mesh.axes import convert, to_y_up, up_axis
from drops_core.mesh.extract import ExtractConfig, Mesh, MeshError, extract_mesh, prescan_mesh, prescan_mesh_file
from drops_core.mesh.skinning import skin_mesh

GLB_NAME, USD_NAME = "animated.glb", "animated.usdc"
SOURCES = ("auto", "prescan", "extract")


@dataclass
class Animated:
    mesh: Mesh  # canonical pose, world
    frames: np.ndarray  # [T, V, 3] world positions per frame
    up: str  # the world's up axis (the files' +Y)


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(c, np.float64), 0, 1)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def object_mesh(model, scene, cfg) -> Mesh:
    """The mesh of ``mesh_source`` (auto: the scene's pre-scan mesh if it has one, else extracted)."""
    if cfg.mesh_source not in SOURCES:
        raise MeshError(f"export.mesh_source {cfg.mesh_source!r}: expected one of {', '.join(SOURCES)}")
    if cfg.mesh_source != "extract":
        m = prescan_mesh(scene, model.canonical, cfg.mesh_faces)
        if m is not None:
            return m
        info, _ = prescan_mesh_file(scene)
        if cfg.mesh_source == "prescan":
            raise MeshError(
                f"export.mesh_source prescan: the scene's pre-scan mesh {info['mesh']} is not there"
                if info
                else "export.mesh_source prescan: the scene names no pre-scan mesh (scene.json mesh_prescan)"
            )
        if info:
            logging.getLogger("drops").warning(
                "export: the scene's pre-scan mesh %s is not there; extracting the mesh from the canonical model",
                info["mesh"],
            )
    ex = ExtractConfig(
        max_faces=cfg.mesh_faces,
        resolution=cfg.mesh_resolution,
        views=cfg.mesh_views,
        view_size=cfg.mesh_view_size,
        fg_threshold=cfg.track_fg_threshold,
        backend=cfg.backend,
        min_views=cfg.mesh_consistent_views,
    )
    return extract_mesh(model.canonical, ex)


def animate_mesh(model, scene, cfg) -> Animated:
    """The mesh and its positions at every frame (``mesh_skinning`` with ``skin_neighbours`` drivers)."""
    mesh = object_mesh(model, scene, cfg)
    frames = skin_mesh(
        model,
        mesh.vertices,
        cfg.mesh_skinning,
        cfg.skin_neighbours,
        cfg.track_fg_threshold,
        cfg.bone_fraction,
        cfg.min_bones,
    )
    return Animated(mesh, frames, up_axis(cfg.world_up, scene))


def export_animated(model, scene, out: Path, cfg, log=None) -> tuple[list[Path], Animated | None]:
    """Write the files of the module docstring into ``out``: (paths written, the animated mesh or None). A file
    left out (its param off, over the size bound, nothing to mesh) is recorded with its reason in ``out``
    (:func:`drops_core.io.publish.mark_withdrawn`), so publishing ``out`` removes an earlier run's copy."""
    if not cfg.gltf:
        _withdraw(out, GLB_NAME, "export.gltf is false")
    if not cfg.usd:
        _withdraw(out, USD_NAME, "export.usd is false")
    if not (cfg.gltf or cfg.usd):
        return [], None
    try:
        anim = animate_mesh(model, scene, cfg)
    except MeshError as e:
        _say(log, "warning", "export: no %s / %s (%s)", GLB_NAME, USD_NAME, e)
        for name, on in ((GLB_NAME, cfg.gltf), (USD_NAME, cfg.usd)):
            if on:
                _withdraw(out, name, str(e))
        return [], None
    R = to_y_up(anim.up)
    frames = convert(anim.frames, R)
    colors = srgb_to_linear(anim.mesh.colors)
    fps = float(cfg.fps or scene.fps)
    V, F, T = len(anim.mesh.vertices), len(anim.mesh.faces), anim.frames.shape[0]
    written = []
    if cfg.gltf and _within(out, GLB_NAME, _glb_mb(T, V, F), cfg, log, "gltf"):
        from drops_core.mesh.gltf import write_glb

        written.append(write_glb(out / GLB_NAME, frames, anim.mesh.faces, colors, fps, name=scene.name))
    if cfg.usd:
        pts = _gaussian_points(model, cfg.track_fg_threshold, R)
        if _within(out, USD_NAME, _usd_mb(T, V, F, len(pts[1])), cfg, log, "usd"):
            from drops_core.mesh.usd import write_usd

            written.append(write_usd(out / USD_NAME, frames, anim.mesh.faces, colors, fps, *pts))
    _say(log, "info", "export: animated mesh (%s, %d vertices, %d faces, %d frames, world %s up → +Y)",
         anim.mesh.source, V, F, T, anim.up)  # fmt: skip
    return written, anim


def _withdraw(out: Path, name: str, why: str) -> None:
    """Record that ``out`` has no ``name`` this time, and why (an earlier export's copy is removed on publishing);
    nothing when ``out`` is not a folder (then nothing is published from it either)."""
    from drops_core.io.publish import mark_withdrawn

    if Path(out).is_dir():
        mark_withdrawn(out, name, why)


def _gaussian_points(model, fg_threshold: float, R: np.ndarray):
    """(centres [T, N, 3] in the file's axes, widths [N], linear colours [N, 3]) of the foreground Gaussians."""
    c = model.canonical
    fg = (c.fg >= fg_threshold).detach().cpu().numpy()
    means = model.means.detach().cpu().numpy()[:, fg]
    widths = 2.0 * c.scales.detach().cpu().numpy()[fg].max(1)
    return convert(means, R), widths.astype(np.float32), srgb_to_linear(c.colors.detach().cpu().numpy()[fg])


def _glb_mb(T, V, F) -> float:
    from drops_core.mesh.gltf import glb_size

    return glb_size(T, V, F) / 1e6


def _usd_mb(T, V, F, N) -> float:
    from drops_core.mesh.usd import usd_size

    return usd_size(T, V, F, N) / 1e6


def _within(out: Path, name: str, mb: float, cfg, log, param: str) -> bool:
    """Whether a file of ``mb`` MB is within ``animated_max_mb`` (else one info line says it is skipped, and it is
    recorded as left out of ``out``)."""
    if mb <= cfg.animated_max_mb:
        return True
    _say(log, "info", "export: no %s (%.3g MB > animated_max_mb %s; raise it, or --set export.%s=false to silence)",
         name, mb, cfg.animated_max_mb, param)  # fmt: skip
    _withdraw(out, name, f"{mb:.3g} MB > export.animated_max_mb {cfg.animated_max_mb}")
    return False


def _say(log, level: str, msg: str, *args) -> None:
    if log is not None:
        getattr(log, level)(msg, *args)

"""The pre-scan model's providers (``prescan_3dgs.provider``), registered in :data:`PRESCAN`.

* ``3dgs``: initialise (drops_core.prescan.init) and fit 3D Gaussians with a foreground channel to the training
  views (drops_core.prescan.trainer).
* ``ply``: a user's trained 3DGS PLY at ``path`` (INRIA layout, positions and sizes times the scene's scale), its
  foreground probability projected from the pre-scan masks (drops_core.prescan.from_ply); no fit.

A provider takes the stage's Params and a :class:`PrescanInputs` and returns a :class:`PrescanModel`; the stage
evaluates and writes it the same way for every provider.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drops_core.errors import InputError
from drops_core.gaussians import GaussianSet
from drops_core.params.prescan_3dgs import Params
from drops_core.prescan.from_ply import gaussians_from_ply
from drops_core.prescan.init import initialise
from drops_core.prescan.trainer import fit
from drops_core.prescan.views import PrescanView, camera_extent
from drops_core.registry import Registry

PRESCAN = Registry("prescan_3dgs")


@dataclass
class PrescanInputs:
    """What a provider may use besides the params."""

    views: list[PrescanView]  # every pre-scan view, sorted by (frame, view)
    train: list[PrescanView]  # the views a model may be fitted to (the held-out ones are not)
    background: tuple  # [3] the colour behind the Gaussians (the scene's, else black)
    plain_background: bool  # the scene declares a backdrop colour (a hull init needs no background points)
    scale: float  # the scene's metres per model unit (a PLY's positions and sizes are scaled)
    device: str
    progress: Callable | None  # wraps the fit's iteration range (a progress bar)
    log: logging.Logger


@dataclass
class PrescanModel:
    gaussians: GaussianSet
    facts: dict  # what the provider did, for metrics.json (init and fit, or the PLY read)
    record: dict  # the facts shown by ``drops status`` (the manifest's info)
    history: list[dict]  # the loss curve, rows {it, loss, l1, fg_bce, n} ([] without a fit)


@PRESCAN.register("3dgs")
def fit_3dgs(cfg: Params, inputs: PrescanInputs) -> PrescanModel:
    """Initial Gaussians (``cfg.init``, ``cfg.init_points``, seeded by ``cfg.seed``) fitted to the training views;
    the position learning rate scales with the radius of all pre-scan cameras."""
    t0 = time.time()
    _, extent = camera_extent([v.camera for v in inputs.views])
    rng = np.random.default_rng(cfg.seed)
    init, mode = initialise(
        inputs.train,
        cfg.init,
        cfg.init_points,
        rng,
        plain_background=inputs.plain_background,
        hull_resolution=cfg.hull_resolution,
        hull_min_fraction=cfg.hull_min_fraction,
    )
    inputs.log.info("prescan_3dgs: init %s with %d Gaussians, extent %.3f m", mode, len(init), extent)
    g, history = fit(
        inputs.train, init, cfg, inputs.background, extent=extent, device=inputs.device, progress=inputs.progress
    )
    facts = {
        "init": mode,
        "init_gaussians": len(init),
        "iterations": cfg.iterations,
        "extent_m": extent,
        "fit_s": time.time() - t0,
    }
    return PrescanModel(g, facts, {"init": mode}, history)


@PRESCAN.register("ply")
def read_3dgs_ply(cfg: Params, inputs: PrescanInputs) -> PrescanModel:
    """The PLY at ``cfg.path`` (times ``inputs.scale``) with its foreground from the masks of every pre-scan view;
    SH bands above degree 0 are dropped (with a warning)."""
    if not cfg.path:
        raise InputError("prescan_3dgs.provider=ply needs the PLY: --set prescan_3dgs.path=/path/point_cloud.ply")
    g, degree = gaussians_from_ply(
        cfg.path, [v.camera for v in inputs.views], [v.mask for v in inputs.views], inputs.scale
    )
    note = None
    if degree > 0:
        note = f"SH degree {degree} in the PLY: the DC colour is used, bands 1..{degree} are dropped"
        inputs.log.warning("prescan_3dgs: %s (drops' Gaussians are view-independent)", note)
    inputs.log.info("prescan_3dgs: PLY %s, %d Gaussians", cfg.path, len(g))
    facts = {"provider": "ply", "path": str(cfg.path), "sh_degree_source": degree, "note": note, "scale": inputs.scale}
    return PrescanModel(g, facts, {"sh_degree": degree}, [])

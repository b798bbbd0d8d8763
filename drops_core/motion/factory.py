"""``build_motion_model(kind, grids, num_frames, **cfg)`` for dmp | mlp | direct."""

from __future__ import annotations

from .base import DMPMotion, MotionModel
from .direct import DirectMotion
from drops_core.formats.grids import CanonicalGrids
from .mlp import MotionMLP

MOTION_KINDS = ("dmp", "mlp", "direct")


def build_motion_model(kind: str, canonical_grids: CanonicalGrids, num_frames: int,
                       **cfg) -> MotionModel:
    """Build a motion model over the grids' N valid Gaussians.

    dmp:    cfg num_freqs=4, enc=(16,32,128,128), skip=4, negative_slope=0.2,
            time_film=True (FiLM time conditioning after each BatchNorm; False = paper-literal)
    mlp:    cfg hidden=256, depth=4, pos_freqs=6, num_freqs=4, chunk=None
    direct: no cfg
    All: center / scale (default: canonical bbox centre and half diagonal).
    """
    g = canonical_grids
    c, diag = g.bbox()
    cfg.setdefault("center", c)
    cfg.setdefault("scale", 0.5 * diag)
    if kind == "dmp":
        if "enc" in cfg:
            cfg["enc"] = tuple(cfg["enc"])
        return DMPMotion(g, num_frames, **cfg)
    if kind == "mlp":
        return MotionMLP(g.flat_positions(), num_frames, **cfg)
    if kind == "direct":
        return DirectMotion(g.flat_positions(), num_frames, **cfg)
    raise ValueError(f"unknown motion kind {kind!r}; expected one of {MOTION_KINDS}")

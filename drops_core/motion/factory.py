"""The motion variants of stage dmp_fit (``MOTION_MODELS``: dmp | mlp | direct) and ``build_motion_model``.

Each variant is a function ``(grids, num_frames, options, center, scale) -> MotionModel`` registered under its
name; ``options`` is that variant's group of the stage's ``model`` params (drops_core.params.dmp_fit).
"""

from __future__ import annotations

from torch import Tensor

from drops_core.canonical_grids import CanonicalGrids
from drops_core.params.dmp_fit import DirectOptions, DMPOptions, MLPOptions, ModelOptions
from drops_core.registry import Registry

from .base import MotionModel
from .direct import DirectMotion
from .dmp import DMPMotion
from .mlp import MotionMLP

MOTION_MODELS = Registry("motion model")


@MOTION_MODELS.register("dmp")
def dmp_motion(
    grids: CanonicalGrids, num_frames: int, options: DMPOptions, center: Tensor, scale: float
) -> MotionModel:
    """The Deep Motion Prior: a partial-convolution U-Net over the virtual-view grids."""
    return DMPMotion(grids, num_frames, options, center=center, scale=scale)


@MOTION_MODELS.register("mlp")
def mlp_motion(
    grids: CanonicalGrids, num_frames: int, options: MLPOptions, center: Tensor, scale: float
) -> MotionModel:
    """Ablation: a per-Gaussian MLP on (PE(position), gamma(t))."""
    return MotionMLP(grids.flat_positions(), num_frames, options, center=center, scale=scale)


@MOTION_MODELS.register("direct")
def direct_motion(
    grids: CanonicalGrids, num_frames: int, options: DirectOptions, center: Tensor, scale: float
) -> MotionModel:
    """Ablation: free per-Gaussian, per-frame rotations and translations (``options`` has no fields)."""
    return DirectMotion(grids.flat_positions(), num_frames, center=center, scale=scale)


def build_motion_model(
    kind: str, canonical_grids: CanonicalGrids, num_frames: int, options: ModelOptions
) -> MotionModel:
    """The motion model ``kind`` (a name in ``MOTION_MODELS``) over the grids' N valid Gaussians, with the options
    of that variant (``options.<kind>``). Rotations act about the canonical bbox centre; the networks' positions
    and translations are normalised by half its diagonal."""
    build = MOTION_MODELS.get(kind)
    center, diag = canonical_grids.bbox()
    return build(canonical_grids, num_frames, getattr(options, kind), center=center, scale=0.5 * diag)

"""drops_core.motion: the motion fit of stage dmp_fit (paper Sec. 3.2-3.3).

The motion variants (``factory.MOTION_MODELS``: the DMP U-Net, the mlp and direct ablations), the DRoPS motion
losses (``losses``) and the objective that weights them (``objective``), the supervision of each frame (``frames``),
the set-up of a fit (``setup``), the engine (``trainer``: Adam, schedules, RNG, checkpoint state), the fit loop with
its checkpoints and export (``fit``), its health figures (``health``), and the warm start from the lifted 2D tracks
(``rigid``, ``warm_start``). Their settings are the stage's params (drops_core.params.dmp_fit).

The names below are imported lazily (PEP 562): ``import drops_core.motion.<module>`` loads only that module and
what it imports, so code that needs one piece (e.g. the losses) does not depend on (and is not invalidated by) the
trainer or the networks.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "base": ("MotionModel",),
    "dmp": ("DMPMotion",),
    # (the function ``deform`` shares its submodule's name: import it as drops_core.motion.deform.deform;
    # the quaternion helpers are in drops_core.quaternion)
    "direct": ("DirectMotion",),
    "encoding": ("positional_encoding", "time_encoding"),
    "factory": ("MOTION_MODELS", "build_motion_model"),
    "losses": (
        "anchor_loss",
        "coarse_isometry_loss",
        "dense_isometry_loss",
        "depth_loss",
        "neighbour_distances",
        "photometric_loss",
        "reprojected_depth_loss",
        "rigidity_loss",
        "sample_depth",
        "sample_map",
        "track_loss",
    ),
    "mlp": ("MotionMLP",),
    "neighbours": (
        "Neighbours",
        "build_coarse_neighbours",
        "build_dense_neighbours",
        "build_neighbours",
        "coarse_subset",
        "knn",
    ),
    "pconv": ("MaskedBatchNorm2d", "PartialConv2d"),
    "frames": ("FrameData", "build_frames", "depth_edges"),
    "health": ("fit_health", "grid_spacing"),
    "objective": ("MotionObjective", "cosine_ramp", "track_scale_pixels"),
    "setup": ("FitInputs", "FitSetup", "NeighbourSets", "Splats", "load_fit_inputs", "make_trainer", "prepare_fit"),
    "trainer": ("MotionTrainer",),
    "tracks": ("predicted_tracks", "project", "render_track_features", "world_to_camera"),
    "unet": ("DeepMotionPrior",),
}
_WHERE = {name: mod for mod, names in _EXPORTS.items() for name in names}
__all__ = sorted(_WHERE) + ["ssim", "ssim_map"]


def __getattr__(name):
    if name in ("ssim", "ssim_map"):
        return getattr(importlib.import_module("drops_core.metrics.image"), name)
    if name in _WHERE:
        return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

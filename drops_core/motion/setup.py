"""Everything the motion fit needs before its first step: :func:`prepare_fit` (inputs, params) -> :class:`FitSetup`.

The stage dmp_fit (and the bench scripts) read the upstream artifacts with :func:`load_fit_inputs`, then
:func:`prepare_fit` builds the supervision of every frame (drops_core.motion.frames), the grids the fit renders, the
splats, the regularisers' neighbour structures, the motion model, its objective (drops_core.motion.objective) and its
trainer (drops_core.motion.trainer), then warm-starts the model (drops_core.motion.warm_start) unless the fit
resumes from a checkpoint.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from drops_core.cameras import Camera
from drops_core.canonical_grids import CanonicalGrids, nominal_splats
from drops_core.errors import DropsError
from drops_core.formats.cameras import read_cameras
from drops_core.formats.depth import read_depth
from drops_core.formats.grids import load_canonical
from drops_core.formats.masks import read_masks
from drops_core.formats.tracks import Tracks2D, read_tracks
from drops_core.params.dmp_fit import Params
from drops_core.render import rasterize

from .base import MotionModel
from .factory import build_motion_model
from .frames import FrameData, build_frames
from .losses import neighbour_distances
from .neighbours import Neighbours, build_coarse_neighbours, build_dense_neighbours
from .objective import MotionObjective
from .trainer import MotionTrainer
from .warm_start import warm_start_fit

log = logging.getLogger("drops")


@dataclass
class FitInputs:
    """The upstream artifacts of the fit, read (:func:`load_fit_inputs`); frame t of the video at index t."""

    grids: CanonicalGrids  # the canonical model (canonical_refine)
    views: list[Camera]  # its virtual cameras
    images: list[np.ndarray]  # [H, W, 3] float in [0, 1]
    masks: list[np.ndarray | None]  # [H, W] or None
    depths: dict[int, np.ndarray]  # frame -> [H, W] metres (0 = invalid); empty: no video depth
    cameras: list[Camera]  # the video camera of each frame
    tracks: Tracks2D | None  # 2D tracks
    background: tuple[float, float, float] | None  # the scene's background colour
    info: dict = field(default_factory=dict)  # depth / tracks providers, for fit.json


@dataclass
class Splats:
    """What the fit renders of each of the N Gaussians besides its pose."""

    colors: Tensor  # [N, 3] in [0, 1]
    scales: Tensor  # [N, 3] metres (isotropic: the three equal)
    opacities: Tensor  # [N]


@dataclass
class NeighbourSets:
    """The regularisers' neighbour structures (None where no weight needs one) and their canonical distances."""

    coarse: Neighbours | None  # coarse isometry, rigidity
    dense: Neighbours | None  # dense isometry
    d0: dict[str, Tensor]  # "coarse" / "dense" -> canonical neighbour distances (constant: computed once)


@dataclass
class FitSetup:
    """What the fit loop needs (:func:`prepare_fit`)."""

    trainer: MotionTrainer  # with .objective and .model
    frames: list[FrameData]
    grids: CanonicalGrids  # the canonical grids as refined (the export's splats)
    render_fn: Callable
    info: dict  # depth / tracks providers, for fit.json


def load_fit_inputs(scene, inputs: dict[str, Path], input_info: dict[str, dict]) -> FitInputs:
    """Read the fit's upstream artifacts: ``inputs`` / ``input_info`` map the stage names canonical_refine,
    cameras, masks, depth, tracks to their artifact folders / recorded facts."""
    T = scene.num_frames
    grids, views = load_canonical(inputs["canonical_refine"])
    cams = read_cameras(inputs["cameras"])
    video = [scene.video_frame(t) for t in range(T)]
    masks = read_masks(inputs["masks"], "video")
    depth = read_depth(inputs["depth"])
    depth_provider = input_info["depth"].get("provider", "unknown")
    if not depth:
        log.warning(
            "dmp_fit: no video depth (depth provider %r): the depth and reprojected-depth losses are DISABLED",
            depth_provider,
        )
    tracks_info = input_info["tracks"]
    if tracks_info.get("oracle"):
        log.warning("dmp_fit: using ORACLE 2D tracks (projected ground truth) - for ablations only")
    return FitInputs(
        grids=grids,
        views=views,
        images=[v.load_image_float() for v in video],
        masks=[masks.get(("video", t, v.view)) for t, v in enumerate(video)],
        depths=depth,
        cameras=[cams[("video", t, v.view)] for t, v in enumerate(video)],
        tracks=read_tracks(inputs["tracks"], T),
        background=scene.background,
        info={
            "depth_provider": depth_provider,
            "tracks_provider": tracks_info.get("provider"),
            "oracle_tracks": bool(tracks_info.get("oracle")),
        },
    )


WARM_START_RECORD = "warm_start.json"  # in the fit's scratch folder: what the warm start reported


def keep_warm_start_record(info: dict, scratch: Path | None, resumed: bool) -> dict:
    """``info`` with the ``warm_start*`` facts of the fit: written to ``scratch`` when the warm start ran, read back
    from there when the fit resumed from a checkpoint (which holds the warm-started model but skipped the warm
    start), so a resumed fit reports what the uninterrupted one did."""
    if scratch is None:
        return info
    path = Path(scratch) / WARM_START_RECORD
    if resumed:
        if path.is_file():
            return {**info, **json.loads(path.read_text())}
        return info
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({k: v for k, v in info.items() if k.startswith("warm_start")}))
    return info


def build_splats(grids: CanonicalGrids, num_gaussians: int, opacity: float, length_scale: float, device) -> Splats:
    """The grids' own colours, scales and opacities, else fixed ones: grey, 1 % of ``length_scale``, ``opacity``."""
    colors = grids.flat_colors() if grids.colors is not None else torch.full((num_gaussians, 3), 0.5)
    flat_scales = grids.flat_scales() if grids.scales is not None else torch.full((num_gaussians,), 0.01 * length_scale)
    flat_opacities = grids.flat_opacities()  # refined per Gaussian, or None
    return Splats(
        colors=colors.to(device),
        scales=flat_scales.to(device)[:, None].expand(-1, 3).contiguous(),
        opacities=(
            flat_opacities.to(device).contiguous()
            if flat_opacities is not None
            else torch.full((num_gaussians,), opacity, device=device)
        ),
    )


def build_neighbour_sets(means: Tensor, grids: CanonicalGrids, cfg: Params, length_scale: float) -> NeighbourSets:
    """The coarse (DINO-feature-weighted subset; seed ``cfg.seed`` + 1) and dense neighbours of the canonical
    ``means`` [N, 3] that the weights need."""
    w, dev = cfg.weights, means.device
    coarse = dense = None
    if w.coarse_iso or w.rigid:
        coarse = build_coarse_neighbours(
            means,
            features=grids.flat_features(),
            fraction=cfg.coarse_fraction,
            min_points=cfg.coarse_min_points,
            k_fraction=cfg.coarse_k_fraction,
            min_k=cfg.coarse_min_k,
            length_scale=length_scale,
            generator=torch.Generator().manual_seed(cfg.seed + 1),
        ).to(dev)
    if w.dense_iso:
        dense = build_dense_neighbours(means, k=cfg.dense_k, beta=cfg.beta, length_scale=length_scale).to(dev)
    d0 = {name: neighbour_distances(means, nb) for name, nb in (("coarse", coarse), ("dense", dense)) if nb is not None}
    return NeighbourSets(coarse, dense, d0)


def make_trainer(
    model: MotionModel,
    grids: CanonicalGrids,
    cfg: Params,
    image_size: tuple[int, int] | None = None,
    *,
    length_scale: float | None = None,
    **objective_options,
) -> MotionTrainer:
    """The objective of ``model`` on ``grids`` (their splats, the neighbour sets; ``length_scale``: default the
    canonical bbox diagonal) and its trainer; ``objective_options`` go to :class:`MotionObjective`."""
    scale = float(length_scale) if length_scale is not None else grids.bbox()[1]
    means = model.canon_means
    splats = build_splats(grids, means.shape[0], float(cfg.opacity), scale, means.device)
    neighbours = build_neighbour_sets(means, grids, cfg, scale)
    objective = MotionObjective(model, grids, splats, neighbours, cfg, scale, image_size, **objective_options)
    return MotionTrainer(objective, cfg)


def prepare_fit(inputs: FitInputs, cfg: Params, device, *, warm_start: bool = True, progress=None) -> FitSetup:
    """The fit of ``cfg.motion`` on ``inputs`` (seeded with ``cfg.seed``), warm-started when ``cfg.warm_start``
    and ``warm_start`` (False for a fit that resumes from a checkpoint, which holds its warm start); ``progress``:
    the progress-bar factory of the warm start."""
    if cfg.checkpoint_every % cfg.reference_refresh:
        raise DropsError(
            f"dmp_fit.checkpoint_every ({cfg.checkpoint_every}) must be a multiple of "
            f"dmp_fit.reference_refresh ({cfg.reference_refresh}) so a resumed fit is exact"
        )
    torch.manual_seed(cfg.seed)
    grids = inputs.grids
    fit_grids = (nominal_splats(grids, inputs.views) if cfg.fit_splats == "nominal" else grids).to(device)
    edges = cfg.depth_edge_footprints
    frames = build_frames(
        inputs.images,
        inputs.masks,
        inputs.depths,
        inputs.cameras,
        inputs.tracks,
        background=inputs.background,
        device=device,
        depth_edge_footprints=None if edges is None else float(edges),
    )
    model = build_motion_model(cfg.motion, fit_grids, len(frames), cfg.model).to(device)
    trainer = make_trainer(model, fit_grids, cfg, tuple(frames[0].image.shape[:2]))
    backend = cfg.backend

    def render_fn(means, quats, scales, opacities, colors, K, w2c, W, H, background=None):
        return rasterize(means, quats, scales, opacities, colors, K, w2c, W, H, background=background, backend=backend)

    info = {**inputs.info, "warm_start": cfg.warm_start or False}
    if cfg.warm_start and warm_start:
        info.update(warm_start_fit(model, frames, trainer.objective.length_scale, cfg, progress))
    return FitSetup(trainer, frames, grids.to(device), render_fn, info)

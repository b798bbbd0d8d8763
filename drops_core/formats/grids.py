"""The canonical artifact (stage ``canonical_refine``, read by ``dmp_fit`` and the bench scripts): the writer and
reader of :class:`drops_core.canonical_grids.CanonicalGrids` (the type itself, its flat order and ``depth_of`` live
there).

On disk, one folder: ``views.parquet`` (one row per virtual left camera, the virtual_stereo views table),
``grid_{j:02d}.exr`` per view j with the channels ``GRID_CHANNELS``: X,Y,Z (world metres), R,G,B, mask, scale
(isotropic std, metres), depth (camera z, metres) and, when opacity was refined per Gaussian, ``opacity`` (absent:
every Gaussian has the fixed opacity); optional ``features_{j:02d}.exr`` (channels f000..); ``dedup_{s:02d}.exr``
per de-duplication set s with one channel per view ``v00``, ``v01``, … (1 = keep).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from drops_core.cameras import Camera
from drops_core.canonical_grids import CanonicalGrids, depth_of
from drops_core.errors import InputError
from drops_core.formats.views import read_view_channels, read_views, write_views
from drops_core.io import write_exr
from drops_core.io.exr import read_exr_channels

GRID_CHANNELS = ("X", "Y", "Z", "R", "G", "B", "mask", "scale", "depth")
OPACITY_CHANNEL = "opacity"


def feature_channels(num_features: int) -> tuple[str, ...]:
    """The channel names of a ``features_{j:02d}.exr`` file: f000, f001, …"""
    return tuple(f"f{k:03d}" for k in range(num_features))


def dedup_channels(num_views: int) -> tuple[str, ...]:
    """The channel names of a ``dedup_{s:02d}.exr`` file: one per view, v00, v01, …"""
    return tuple(f"v{j:02d}" for j in range(num_views))


def save_canonical(folder, grids: CanonicalGrids, cams: list[Camera], baseline: float = 0.0) -> Path:
    """Write views.parquet, grid_XX.exr, features_XX.exr (if any) and dedup_XX.exr (if any) into ``folder``."""

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_views(folder / "views.parquet", cams, baseline)
    depth = depth_of(grids, cams)
    for j in range(grids.num_views):
        m = grids.mask[j].float()
        arr = torch.cat(
            [grids.positions[j], grids.colors[j], m[..., None], grids.scales[j][..., None], depth[j][..., None]], -1
        )
        names = GRID_CHANNELS
        if grids.opacities is not None:
            arr, names = torch.cat([arr, grids.opacities[j][..., None]], -1), GRID_CHANNELS + (OPACITY_CHANNEL,)
        write_exr(folder / f"grid_{j:02d}.exr", arr.detach().numpy(), names)
        if grids.features is not None:
            write_exr(
                folder / f"features_{j:02d}.exr",
                grids.features[j].detach().numpy(),
                feature_channels(grids.features.shape[-1]),
            )
    if grids.dedup_masks is not None:
        names = dedup_channels(grids.num_views)
        for s in range(grids.num_dedup_sets):
            write_exr(folder / f"dedup_{s:02d}.exr", grids.dedup_masks[s].permute(1, 2, 0).float().numpy(), names)
    return folder


def load_canonical(folder) -> tuple[CanonicalGrids, list[Camera]]:
    """Read a canonical artifact folder → (CanonicalGrids, virtual left cameras)."""

    folder = Path(folder)
    if not (folder / "views.parquet").is_file():
        raise InputError(
            f"{folder} is not a canonical artifact (no views.parquet); run `drops run <scene> --until canonical_refine`"
        )
    cams, _ = read_views(folder / "views.parquet")
    chans, feats = read_view_channels(folder, "grid", len(cams))
    pos = [np.stack([ch["X"], ch["Y"], ch["Z"]], -1) for ch in chans]
    col = [np.stack([ch["R"], ch["G"], ch["B"]], -1) for ch in chans]
    mask = [ch["mask"] > 0.5 for ch in chans]
    scale = [ch["scale"] for ch in chans]
    has_opacity = all(OPACITY_CHANNEL in ch for ch in chans)
    opacity = np.stack([ch[OPACITY_CHANNEL] for ch in chans]) if has_opacity else None
    dedup = read_dedup_sets(folder, len(cams))
    grids = CanonicalGrids.from_tensors(
        np.stack(pos), np.stack(mask), np.stack(col), np.stack(scale), feats, dedup, opacity
    )
    return grids, cams


def read_dedup_sets(folder: Path, num_views: int) -> np.ndarray | None:
    """[S, V, H, W] bool from dedup_00.exr, dedup_01.exr, … (as many as there are in a row); None without any."""
    names = dedup_channels(num_views)
    sets = []
    while (folder / f"dedup_{len(sets):02d}.exr").is_file():
        a, channels = read_exr_channels(folder / f"dedup_{len(sets):02d}.exr")
        sets.append(np.moveaxis(a, -1, 0)[[channels.index(n) for n in names]] > 0.5)
    return np.stack(sets) if sets else None

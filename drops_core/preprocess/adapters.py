"""Adapters for learned preprocessing models, loaded from a user-given local checkpoint (nothing is downloaded).

Each adapter checks its checkpoint path first and raises :class:`~drops_core.errors.MissingCheckpointError`
naming the missing file and how to provide it; then it imports the model's own package (an error says which
package to install) and runs it. Outputs follow the same conventions as the classical providers: masks
[H, W] float32 in [0, 1], tracks (x, y) pixels with OpenCV pixel centres, depth metric z in metres.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drops_core import checkpoints
from drops_core.errors import DropsError, MissingCheckpointError

# name → (what the file is, where it comes from, the --set key that takes its path)
CHECKPOINTS = {
    "sam2": (
        "a SAM2 checkpoint (e.g. sam2.1_hiera_large.pt)",
        "https://github.com/facebookresearch/sam2",
        "masks.sam2_checkpoint",
    ),
    "cotracker": (
        "a CoTracker3 checkpoint (e.g. scaled_offline.pth)",
        "https://github.com/facebookresearch/co-tracker",
        "tracks.checkpoint",
    ),
    "alltracker": (
        "an AllTracker checkpoint (e.g. alltracker.pth)",
        "https://github.com/aharley/alltracker",
        "tracks.checkpoint",
    ),
    "foundationstereo": (
        "a FoundationStereo checkpoint folder or model_best_bp2.pth (with its cfg.yaml beside it)",
        "https://github.com/NVlabs/FoundationStereo",
        "depth.checkpoint",
    ),
}


def require_checkpoint(name: str, path) -> Path:
    """The checkpoint path for adapter ``name``, or MissingCheckpointError naming the file and how to provide it."""
    what, where, key = CHECKPOINTS[name]
    return checkpoints.require_checkpoint(
        path, f"provider '{name}'", what, where, f"--set {key}=/path/to/file (or set {key} in pipeline.yaml)"
    )


def _import(module: str, name: str):
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as e:
        where = CHECKPOINTS[name][1]
        raise DropsError(
            f"provider '{name}' needs the Python package providing '{module}' (install it from {where}, "
            f"e.g. `pip install -e <clone>`): {e}"
        ) from e


def _torch_load(p: Path):
    return checkpoints.safe_torch_load(p, what="checkpoint")


# --- masks --------------------------------------------------------------------------------------------------------
def sam2_video_masks(
    frames, first_mask: np.ndarray, checkpoint, config: str | None = None, device: str = "cpu"
) -> np.ndarray:
    """SAM2 video predictor prompted with frame 0's mask → [T, H, W] float32. ``config``: the model's yaml name
    (default inferred from the checkpoint file name, e.g. ``configs/sam2.1/sam2.1_hiera_l.yaml``)."""
    import tempfile

    import cv2
    import torch

    p = require_checkpoint("sam2", checkpoint)
    build = _import("sam2.build_sam", "sam2")
    if config is None:
        size = next((s for s in ("tiny", "small", "base_plus", "large") if s in p.name), "large")
        short = {"tiny": "t", "small": "s", "base_plus": "b+", "large": "l"}[size]
        config = f"configs/sam2.1/sam2.1_hiera_{short}.yaml"
    predictor = build.build_sam2_video_predictor(config, str(p), device=device)
    with tempfile.TemporaryDirectory() as d:
        for t, f in enumerate(frames):  # the predictor reads a folder of JPEG frames
            cv2.imwrite(f"{d}/{t:05d}.jpg", f[:, :, ::-1])
        with torch.inference_mode():
            state = predictor.init_state(video_path=d)
            predictor.add_new_mask(state, frame_idx=0, obj_id=1, mask=np.asarray(first_mask) > 0.5)
            out = np.zeros((len(frames),) + first_mask.shape, np.float32)
            for t, _, logits in predictor.propagate_in_video(state):
                out[t] = torch.sigmoid(logits[0, 0]).float().cpu().numpy()
    return out


# --- tracks -------------------------------------------------------------------------------------------------------
def cotracker_tracks(frames, queries: np.ndarray, checkpoint, device: str = "cpu", query_frame: int = 0):
    """CoTracker (offline predictor) from a local checkpoint, queries [K, 2] at frame ``query_frame`` (CoTracker's
    (t, x, y) queries; tracked backward too when t > 0) → (xy [T, K, 2], visible [T, K], confidence [T, K])."""
    import torch

    p = require_checkpoint("cotracker", checkpoint)
    pred_mod = _import("cotracker.predictor", "cotracker")
    model = pred_mod.CoTrackerPredictor(checkpoint=str(p)).to(device)
    video = torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2)[None].float().to(device)  # [1, T, 3, H, W]
    q = np.concatenate([np.full((len(queries), 1), float(query_frame)), queries], 1)  # (t, x, y)
    with torch.inference_mode():
        q_t = torch.from_numpy(q)[None].float().to(device)
        xy, vis = model(video, queries=q_t, backward_tracking=query_frame > 0)
    vis = vis[0].cpu().numpy()
    return xy[0].cpu().numpy().astype(np.float32), vis > 0.5, vis.astype(np.float32)


def alltracker_tracks(frames, queries: np.ndarray, checkpoint, device: str = "cpu", query_frame: int = 0):
    """AllTracker (dense flow-style tracker from its first frame) from a local checkpoint; tracks are its dense
    field sampled at the queries [K, 2] of frame ``query_frame``, run on the video from there and on the reversed
    video back to frame 0 → (xy [T, K, 2], visible [T, K], confidence [T, K])."""
    p = require_checkpoint("alltracker", checkpoint)
    nets = _import("nets.alltracker", "alltracker")
    model = nets.Net(16)
    state = _torch_load(p)
    model.load_state_dict(state.get("model", state), strict=True)
    model = model.to(device).eval()
    q = int(query_frame)
    xy, vis, conf = _alltracker_from_first(model, frames[q:], queries, device)
    if q > 0:
        bxy, bvis, bconf = _alltracker_from_first(model, frames[q::-1], queries, device)
        xy, vis, conf = (np.concatenate([b[:0:-1], f]) for b, f in ((bxy, xy), (bvis, vis), (bconf, conf)))
    return xy, vis, conf


def _alltracker_from_first(model, frames, queries: np.ndarray, device: str):
    """AllTracker's dense field from frames[0] sampled at ``queries`` → (xy, visible, confidence) over ``frames``."""
    import torch

    from drops_core.preprocess.flow import sample

    video = torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2)[None].float().to(device)  # [1, T, 3, H, W]
    with torch.inference_mode():
        flows, visconfs, _, _ = model.forward_sliding(video, iters=4, sw=None, is_training=False)
    flows = flows[0].cpu().numpy().transpose(0, 2, 3, 1)  # [T, H, W, 2] frame 0 → t
    vc = torch.sigmoid(visconfs[0]).cpu().numpy().transpose(0, 2, 3, 1)  # [T, H, W, 2] (visible, confident)
    xy = np.stack([queries + sample(f, queries) for f in flows]).astype(np.float32)
    vis = np.stack([sample(v, queries) for v in vc])
    return xy, vis[..., 0] > 0.5, (vis[..., 0] * vis[..., 1]).astype(np.float32)


# --- depth --------------------------------------------------------------------------------------------------------
def foundationstereo_disparity(left: np.ndarray, right: np.ndarray, checkpoint, device: str = "cpu") -> np.ndarray:
    """FoundationStereo disparity [H, W] (pixels, left view) for a rectified pair of [H, W, 3] uint8 images."""
    import torch

    p = require_checkpoint("foundationstereo", checkpoint)
    ckpt = p / "model_best_bp2.pth" if p.is_dir() else p
    cfg_path = ckpt.parent / "cfg.yaml"
    if not ckpt.is_file() or not cfg_path.is_file():
        raise MissingCheckpointError(
            f"provider 'foundationstereo': expected {ckpt} and {cfg_path} (the release "
            "folder holds both); pass --set depth.checkpoint=<that folder>"
        )
    mod = _import("core.foundation_stereo", "foundationstereo")
    import yaml
    from omegaconf import OmegaConf

    args = OmegaConf.create(yaml.safe_load(cfg_path.read_text()))
    model = mod.FoundationStereo(args)
    state = _torch_load(ckpt)
    model.load_state_dict(state.get("model", state))
    model = model.to(device).eval()
    to_t = lambda im: torch.from_numpy(im).permute(2, 0, 1)[None].float().to(device)  # noqa: E731
    with torch.inference_mode():
        disp = model.forward(to_t(left), to_t(right), iters=32, test_mode=True)
    return disp[0, 0].cpu().numpy().astype(np.float32)

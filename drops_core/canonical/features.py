"""DINOv2 features of the virtual views through a local checkpoint (nothing is downloaded).

Configure ``checkpoint`` (a DINOv2 state dict, e.g. ``dinov2_vits14_pretrain.pth``) and ``hub_dir`` (a local
checkout of github.com/facebookresearch/dinov2, loaded with ``torch.hub.load(..., source="local")``). Without a
checkpoint the features are absent (``None``) and every later weight w_ij that uses them is 1.
Output: [V, H, W, F] float32 at the view resolution (patch tokens bilinearly upsampled, then reduced to F
dimensions by a PCA shared by all views, unit-normalised per pixel).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch

from drops_core.checkpoints import safe_torch_load
from drops_core.errors import MissingCheckpointError

NO_FEATURES_MESSAGE = "no DINO checkpoint: feature weights w_ij = 1"
_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)


def load_dino(checkpoint, hub_dir=None, model: str = "dinov2_vits14", device="cpu"):
    ckpt = Path(checkpoint).expanduser()
    if not ckpt.is_file():
        raise MissingCheckpointError(
            f"DINOv2 checkpoint not found: {ckpt} (download {model}_pretrain.pth and set "
            f"virtual_stereo.dino_checkpoint, or leave it empty to run without features)"
        )
    hub = Path(hub_dir).expanduser() if hub_dir else ckpt.parent
    if not (hub / "hubconf.py").is_file():
        raise MissingCheckpointError(
            f"DINOv2 code not found: {hub}/hubconf.py (clone facebookresearch/dinov2 and "
            f"set virtual_stereo.dino_hub_dir)"
        )
    net = torch.hub.load(str(hub), model, source="local", pretrained=False)
    net.load_state_dict(safe_torch_load(ckpt, what="DINOv2 checkpoint"))
    return net.to(device).eval()


@torch.no_grad()
def dino_features(
    images: np.ndarray,
    masks: np.ndarray,
    checkpoint,
    hub_dir,
    dim: int,
    model: str = "dinov2_vits14",
    device="cpu",
    log: logging.Logger | None = None,
):
    """images [V, H, W, 3] in [0, 1], masks [V, H, W] bool → features [V, H, W, dim] or None (no ``checkpoint``);
    ``hub_dir``: the local DINOv2 code (None: the checkpoint's folder)."""
    log = log or logging.getLogger("drops")
    if not checkpoint:
        log.info(NO_FEATURES_MESSAGE)
        return None
    net = load_dino(checkpoint, hub_dir, model, device)
    V, H, W, _ = images.shape
    patch = 14
    size = (max(patch, (H * 2) // patch * patch), max(patch, (W * 2) // patch * patch))
    x = torch.from_numpy(np.asarray(images, np.float32)).permute(0, 3, 1, 2).to(device)
    x = torch.nn.functional.interpolate(x, size=size, mode="bilinear", align_corners=False)
    x = (x - torch.tensor(_MEAN, device=device)[:, None, None]) / torch.tensor(_STD, device=device)[:, None, None]
    tok = net.forward_features(x)["x_norm_patchtokens"]  # [V, h*w, D]
    h, w = size[0] // patch, size[1] // patch
    f = tok.reshape(V, h, w, -1).permute(0, 3, 1, 2)
    f = torch.nn.functional.interpolate(f, size=(H, W), mode="bilinear", align_corners=False).permute(0, 2, 3, 1)
    m = torch.from_numpy(np.asarray(masks, bool)).to(device)
    fg = f[m]  # [M, D]
    mu = fg.mean(0)
    _, _, vt = torch.linalg.svd(fg - mu, full_matrices=False)
    red = (f - mu) @ vt[:dim].T  # [V, H, W, dim]
    red = torch.nn.functional.normalize(red, dim=-1) * m[..., None]
    return red.cpu().numpy().astype(np.float32)

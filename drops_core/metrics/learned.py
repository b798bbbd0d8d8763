"""Learned metrics from user-supplied local checkpoints: LPIPS (AlexNet, v0.1) and CLIP score.

Nothing is downloaded. A checkpoint param left empty (``None`` / ``""``) makes the metric ``"unavailable"`` (the
string ``UNAVAILABLE`` is what metrics.json records: never a number, never an estimate); a path that does not exist
raises :class:`drops_core.errors.MissingCheckpointError` naming it.

* ``lpips_checkpoint``: a torch state dict (``.pth``/``.pt``; or ``.safetensors``) of LPIPS-AlexNet, e.g.
  ``torch.save(lpips.LPIPS(net="alex").state_dict(), "lpips_alex.pth")``. Backbone keys ``net.slice{s}.{i}.*`` (the
  lpips package) or ``features.{i}.*`` (torchvision AlexNet) and linear heads ``lin{k}.model.1.weight`` are accepted.
  Masked LPIPS = mean of the spatial LPIPS map (each layer's distance map bilinearly upsampled to the image size, then
  summed over layers) over the mask pixels; unmasked LPIPS = mean over all pixels. Images are RGB in [0, 1].
* ``clip_checkpoint``: an OpenAI CLIP TorchScript archive (e.g. ``ViT-B-32.pt`` as released) or any TorchScript module
  with ``encode_image(x [B, 3, S, S])``. CLIP score = cosine similarity of the image embeddings of the render and the
  ground truth (full images; CLIP preprocessing: bicubic resize of the short side to S, centre crop, CLIP mean/std).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from drops_core.checkpoints import safe_torch_load
from drops_core.errors import MissingCheckpointError

UNAVAILABLE = "unavailable"

_ALEX_CH = (64, 192, 384, 256, 256)
_SLICES = {0: 1, 1: 1, 2: 2, 3: 2, 4: 2, 5: 3, 6: 3, 7: 3, 8: 4, 9: 4, 10: 5, 11: 5}  # features index → slice
_CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
_CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


def resolve_checkpoint(value, param: str) -> Path | None:
    """The checkpoint path of param ``param``, None when not configured; MissingCheckpointError if absent on disk."""
    if value is None or str(value).strip() == "":
        return None
    p = Path(str(value)).expanduser()
    if not p.is_file():
        raise MissingCheckpointError(
            f"{param}: checkpoint {p} does not exist (set it to a local file, or leave it "
            f"empty to report the metric as '{UNAVAILABLE}')"
        )
    return p


def _load_state(path: Path) -> dict:
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(path))
    sd = safe_torch_load(path, what="LPIPS checkpoint")
    return sd.get("state_dict", sd) if isinstance(sd, dict) else sd


def _image_tensor(img, device) -> torch.Tensor:
    """[H, W, 3] in [0, 1] (numpy or tensor) → [1, 3, H, W] float32."""
    t = torch.as_tensor(np.asarray(img) if not isinstance(img, torch.Tensor) else img)
    return t.detach().to(device=device, dtype=torch.float32).permute(2, 0, 1)[None]


class LPIPS(nn.Module):
    """LPIPS v0.1 with the AlexNet backbone (the lpips package's layout, re-implemented without torchvision)."""

    def __init__(self):
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv2d(3, 64, 11, 4, 2),
            nn.ReLU(),
            nn.MaxPool2d(3, 2),
            nn.Conv2d(64, 192, 5, padding=2),
            nn.ReLU(),
            nn.MaxPool2d(3, 2),
            nn.Conv2d(192, 384, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(384, 256, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(256, 256, 3, padding=1),
            nn.ReLU(),
        )
        self.lins = nn.ModuleList([nn.Conv2d(c, 1, 1, bias=False) for c in _ALEX_CH])
        self.register_buffer("shift", torch.tensor([-0.030, -0.088, -0.188]).view(1, 3, 1, 1))
        self.register_buffer("scale", torch.tensor([0.458, 0.448, 0.450]).view(1, 3, 1, 1))

    @classmethod
    def from_checkpoint(cls, path, device="cpu") -> LPIPS:
        sd = _load_state(Path(path))
        mine = {}
        for k, v in sd.items():
            parts = k.split(".")
            if parts[0] == "net" and parts[1].startswith("slice"):  # lpips: net.slice2.3.weight
                mine[f"features.{parts[2]}.{parts[3]}"] = v
            elif parts[0] == "features":  # torchvision alexnet
                mine[k] = v
            elif parts[0].startswith("lin") and parts[0][3:].isdigit():  # lin0.model.1.weight
                mine[f"lins.{parts[0][3:]}.weight"] = v
        m = cls()
        missing = [k for k in m.state_dict() if k not in mine and k not in ("shift", "scale")]
        if missing:
            raise MissingCheckpointError(
                f"lpips_checkpoint {path} is not an LPIPS-AlexNet state dict (missing {', '.join(missing[:4])}...)"
            )
        m.load_state_dict(mine, strict=False)
        return m.to(device).eval()

    def _taps(self, x):
        out, cur = [], x
        for i, layer in enumerate(self.features):
            cur = layer(cur)
            if isinstance(layer, nn.ReLU) and (i + 1 not in _SLICES or _SLICES[i + 1] != _SLICES[i]):
                out.append(cur)
        return out  # 5 × [B, C_k, h_k, w_k]

    @torch.no_grad()
    def distance_map(self, a, b) -> torch.Tensor:
        """a, b [B, 3, H, W] in [0, 1] → spatial LPIPS [B, H, W]."""
        H, W = a.shape[-2:]
        fa = self._taps(((a * 2 - 1) - self.shift) / self.scale)
        fb = self._taps(((b * 2 - 1) - self.shift) / self.scale)
        total = 0
        for lin, xa, xb in zip(self.lins, fa, fb):
            na = xa / (xa.pow(2).sum(1, keepdim=True).sqrt() + 1e-10)
            nb = xb / (xb.pow(2).sum(1, keepdim=True).sqrt() + 1e-10)
            d = lin((na - nb) ** 2)  # [B, 1, h, w]
            total = total + F.interpolate(d, size=(H, W), mode="bilinear", align_corners=False)
        return total[:, 0]

    def score(self, pred, gt, mask=None) -> float:
        """LPIPS of [H, W, 3] images; with ``mask`` [H, W] the mean of the map over the mask pixels."""
        dev = self.shift.device
        d = self.distance_map(_image_tensor(pred, dev), _image_tensor(gt, dev))[0]
        if mask is None:
            return float(d.mean())
        m = torch.as_tensor(np.asarray(mask), device=dev).bool()
        return float(d[m].mean()) if bool(m.any()) else float("nan")


class ClipScorer:
    """Cosine similarity of CLIP image embeddings (TorchScript checkpoint with ``encode_image``)."""

    def __init__(self, model, size: int = 224, device="cpu"):
        self.model, self.size, self.device = model, int(size), device
        self.mean = torch.tensor(_CLIP_MEAN, device=device).view(1, 3, 1, 1)
        self.std = torch.tensor(_CLIP_STD, device=device).view(1, 3, 1, 1)

    @classmethod
    def from_checkpoint(cls, path, device="cpu") -> ClipScorer:
        try:
            model = torch.jit.load(str(path), map_location=device).eval()
        except RuntimeError as e:
            raise MissingCheckpointError(
                f"clip_checkpoint {path} is not a TorchScript CLIP archive (an OpenAI CLIP .pt): {e}"
            ) from e
        if str(device) == "cpu":
            model = model.float()
        size = getattr(getattr(model, "visual", None), "input_resolution", 224)
        return cls(model, int(size), device)

    def _prep(self, img) -> torch.Tensor:
        x = _image_tensor(img, self.device)
        H, W = x.shape[-2:]
        s = self.size / min(H, W)
        x = F.interpolate(
            x, size=(max(self.size, round(H * s)), max(self.size, round(W * s))), mode="bicubic", align_corners=False
        ).clamp(0, 1)
        h, w = x.shape[-2:]
        t, l = (h - self.size) // 2, (w - self.size) // 2
        x = x[..., t : t + self.size, l : l + self.size]
        return (x - self.mean) / self.std

    @torch.no_grad()
    def score(self, pred, gt) -> float:
        e = self.model.encode_image(torch.cat([self._prep(pred), self._prep(gt)])).float()
        e = F.normalize(e, dim=-1)
        return float((e[0] * e[1]).sum())


def load_learned(lpips_checkpoint, clip_checkpoint, device="cpu"):
    """(LPIPS or None, ClipScorer or None) from the evaluate params ``lpips_checkpoint`` / ``clip_checkpoint``
    (None or empty: not configured; :func:`resolve_checkpoint`)."""
    lp = resolve_checkpoint(lpips_checkpoint, "lpips_checkpoint")
    cp = resolve_checkpoint(clip_checkpoint, "clip_checkpoint")
    return (
        None if lp is None else LPIPS.from_checkpoint(lp, device),
        None if cp is None else ClipScorer.from_checkpoint(cp, device),
    )

"""LPIPS / CLIP adapters: 'unavailable' without a checkpoint, a clear error for a missing one, and working scores
from (synthetic) local checkpoints in the documented formats."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from drops_core.errors import MissingCheckpointError
from drops_core.metrics.learned import LPIPS, UNAVAILABLE, ClipScorer, load_learned, resolve_checkpoint

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # torch.jit is deprecated, still the format


def test_unconfigured_is_none_and_missing_path_raises(tmp_path):
    assert load_learned(None, "") == (None, None)
    with pytest.raises(MissingCheckpointError, match="nope.pth"):
        resolve_checkpoint(tmp_path / "nope.pth", "lpips_checkpoint")
    assert UNAVAILABLE == "unavailable"


def _lpips_package_state_dict():
    """A state dict in the lpips package's key layout (random weights)."""
    torch.manual_seed(0)
    ref = LPIPS()
    slice_of = {0: 1, 1: 1, 2: 2, 3: 2, 4: 2, 5: 3, 6: 3, 7: 3, 8: 4, 9: 4, 10: 5, 11: 5}
    sd = {}
    for k, v in ref.features.state_dict().items():
        i, p = k.split(".")
        sd[f"net.slice{slice_of[int(i)]}.{i}.{p}"] = v
    for j, lin in enumerate(ref.lins):
        sd[f"lin{j}.model.1.weight"] = lin.weight.detach().abs()
    sd["scaling_layer.shift"] = ref.shift
    return sd


def test_lpips_from_lpips_layout_checkpoint(tmp_path):
    path = tmp_path / "lpips_alex.pth"
    torch.save(_lpips_package_state_dict(), path)
    lp = LPIPS.from_checkpoint(path)
    rng = np.random.default_rng(0)
    a = rng.random((64, 64, 3)).astype(np.float32)
    b = np.clip(a + 0.3 * rng.standard_normal(a.shape), 0, 1).astype(np.float32)
    assert lp.score(a, a) == pytest.approx(0.0, abs=1e-6)
    d = lp.score(a, b)
    assert d > 0
    mask = np.zeros((64, 64), bool)
    mask[:32] = True
    dm = lp.distance_map(torch.from_numpy(a).permute(2, 0, 1)[None], torch.from_numpy(b).permute(2, 0, 1)[None])[0]
    assert lp.score(a, b, mask) == pytest.approx(float(dm[:32].mean()), rel=1e-5)
    assert lp.score(a, b, np.ones((64, 64), bool)) == pytest.approx(d, rel=1e-5)


def test_lpips_rejects_wrong_checkpoint(tmp_path):
    path = tmp_path / "bad.pth"
    torch.save({"foo": torch.zeros(1)}, path)
    with pytest.raises(MissingCheckpointError, match="not an LPIPS"):
        LPIPS.from_checkpoint(path)


class _ToyClip(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.proj = torch.nn.Linear(3, 8)

    @torch.jit.export
    def encode_image(self, x):
        return self.proj(x.mean(dim=(2, 3)))

    def forward(self, x):
        return self.encode_image(x)


def test_clip_from_torchscript_checkpoint(tmp_path):
    torch.manual_seed(0)
    path = tmp_path / "clip.pt"
    torch.jit.save(torch.jit.script(_ToyClip()), str(path))
    clip = ClipScorer.from_checkpoint(path)
    rng = np.random.default_rng(0)
    a = rng.random((30, 50, 3)).astype(np.float32)
    assert clip.score(a, a) == pytest.approx(1.0, abs=1e-5)
    assert -1.0 <= clip.score(a, 1 - a) < 1.0
    bad = tmp_path / "notclip.pt"
    bad.write_bytes(b"garbage")
    with pytest.raises(MissingCheckpointError):
        ClipScorer.from_checkpoint(bad)

"""Params of stage ``evaluate`` (stages/evaluate.py, drops_core.evaluation.evaluate)."""

from __future__ import annotations

from dataclasses import dataclass

from drops_core.bounds import Count, Fraction


@dataclass(frozen=True, kw_only=True)
class Params:
    split: str  # the scene split whose views are rendered at their frames and scored (test)
    lpips_checkpoint: str | None  # LPIPS-AlexNet v0.1 weights, a local file (none: lpips is "unavailable")
    clip_checkpoint: str | None  # CLIP image encoder, a local file (none: clip is "unavailable")
    track_fg_threshold: Fraction = 0.5  # Gaussians with foreground probability >= this are matched to the GT tracks
    num_previews: Count = 6  # views saved as previews/<split>_<view>_<frame>_{render,gt}.png, evenly spread
    backend: str = "auto"  # rasteriser: auto | cpp | torch | gsplat
    ceilings: bool = True  # also score the static and motion-oracle reference models (metrics.json "ceilings")

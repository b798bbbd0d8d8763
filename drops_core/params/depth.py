"""Params of stage ``depth`` (stages/depth.py): metric depth of every video frame."""

from __future__ import annotations

from dataclasses import dataclass

from drops_core.bounds import Pixels


@dataclass(frozen=True, kw_only=True)
class Params:
    provider: str  # scene | stereo (SGBM on the video's stereo pairs) | foundationstereo | none | auto
    max_disparity: Pixels  # provider stereo: the largest disparity searched, pixels
    checkpoint: str | None  # provider foundationstereo: its checkpoint folder or model_best_bp2.pth

"""Params of stage ``masks`` (stages/masks.py): foreground masks of the pre-scan and video images."""

from __future__ import annotations

from dataclasses import dataclass, field

from drops_core.bounds import PixelCoordinate


@dataclass(frozen=True, kw_only=True)
class Params:
    provider: str  # scene | flow (frame 0's mask propagated by optical flow + GrabCut) | sam2 | auto
    # providers flow/sam2: frame 0's object box [x0, y0, x1, y1] pixels (null: mask)
    first_box: list[PixelCoordinate] | None
    sam2_checkpoint: str | None  # provider sam2: the SAM2 checkpoint file
    sam2_config: str | None = None  # provider sam2: the model's yaml name (null: from the checkpoint's file name)
    splits: list[str] = field(default_factory=lambda: ["prescan", "video"])  # the splits that get masks
    flow_method: str = "dis"  # provider flow: dense optical flow, dis | farneback
    refine: bool = True  # provider flow: snap each propagated mask to the image with GrabCut

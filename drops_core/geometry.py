"""Small geometry types shared across layers (no imports beyond numpy): the axis-aligned box."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BBox:
    """Axis-aligned box (metres)."""

    min: tuple
    max: tuple

    @property
    def lo(self) -> np.ndarray:
        return np.asarray(self.min, np.float64)

    @property
    def hi(self) -> np.ndarray:
        return np.asarray(self.max, np.float64)

    @property
    def centre(self) -> np.ndarray:
        return 0.5 * (self.lo + self.hi)

    @property
    def diagonal(self) -> float:
        return float(np.linalg.norm(self.hi - self.lo))

    def expanded(self, fraction: float) -> BBox:
        """The box grown by ``fraction`` × diagonal on every side."""
        d = fraction * self.diagonal
        return BBox(tuple(self.lo - d), tuple(self.hi + d))

    def corners(self) -> np.ndarray:  # [8, 3]
        lo, hi = self.lo, self.hi
        return np.array(
            [[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)]
        )

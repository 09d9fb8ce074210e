"""The ``none`` filter: measurements out as they came in, with the missing-data rule applied."""
from __future__ import annotations

import numpy as np

from .base import HoldLast, JointFilter, check_frame, measured_mask


class NoFilter(JointFilter):
    name = "none"
    causal = True

    def __init__(self) -> None:
        self._hold = HoldLast()

    def reset(self) -> None:
        self._hold.reset()

    def update(self, t_s, positions_mm, confidence) -> np.ndarray:
        p, c = check_frame(positions_mm, confidence)
        return self._hold.apply(p, measured_mask(p, c))

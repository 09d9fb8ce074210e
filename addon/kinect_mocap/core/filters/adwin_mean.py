"""The thesis's filter (§3.2.1): one ADWIN2 window per joint coordinate (15 x 3 = 45), output the
window mean. Faithful, and measured for what it is: the mean of a window that only shrinks when a
change is proven lags continuous motion by several frames (see the validation report).
"""
from __future__ import annotations

import numpy as np

from ..joints import JOINT_COUNT
from .adwin import Adwin
from .base import HoldLast, JointFilter, check_frame, measured_mask


class AdwinFilter(JointFilter):
    name = "adwin"
    causal = True

    def __init__(self, delta: float = 0.002, bound: str = "variance", clock: int = 1,
                 value_range_mm: float = 1000.0, reset_on_drift: bool = False) -> None:
        self.params = dict(delta=delta, bound=bound, clock=clock, value_range=value_range_mm,
                           reset_on_drift=reset_on_drift)
        Adwin(**self.params)  # validate once, with Adwin's own messages
        self._hold = HoldLast()
        self.reset()

    def reset(self) -> None:
        self._windows = [[Adwin(**self.params) for _ in range(3)] for _ in range(JOINT_COUNT)]
        self._hold.reset()

    def update(self, t_s, positions_mm, confidence) -> np.ndarray:
        z, c = check_frame(positions_mm, confidence)
        seen = measured_mask(z, c)
        estimate = np.full((JOINT_COUNT, 3), np.nan)
        for j in np.flatnonzero(seen):
            row = self._windows[j]
            for a in range(3):
                w = row[a]
                w.update(z[j, a])
                estimate[j, a] = w.estimation
        return self._hold.apply(estimate, seen)

"""The One Euro filter (Casiez, Roussel & Vogel, CHI 2012), per coordinate, vectorised over joints.

A first-order low-pass whose cutoff rises with the signal's speed: slow motion is smoothed hard
(jitter), fast motion passes with little lag. Units are millimetres and seconds, so ``beta`` is in
Hz per mm/s; each joint uses its own actual time step (a joint back after a gap gets the whole gap
as its step, which makes the smoothing factor close to 1: it snaps back instead of drifting in).
The speed is differenced from the previous raw sample, as the authors' reference code does.
"""
from __future__ import annotations

import math

import numpy as np

from ..joints import JOINT_COUNT
from .base import HoldLast, JointFilter, check_frame, measured_mask


def smoothing_factor(cutoff_hz, dt_s):
    """alpha of an exponential smoother equivalent to a first-order low-pass at ``cutoff_hz``."""
    tau = 1.0 / (2.0 * math.pi * np.asarray(cutoff_hz, float))
    return 1.0 / (1.0 + tau / dt_s)


class OneEuroFilter(JointFilter):
    name = "one_euro"
    causal = True

    def __init__(self, mincutoff: float = 3.0, beta: float = 0.01, dcutoff: float = 1.0) -> None:
        if not (mincutoff > 0 and dcutoff > 0 and beta >= 0):
            raise ValueError(f"one_euro: mincutoff and dcutoff must be > 0 and beta >= 0, got "
                             f"mincutoff={mincutoff}, beta={beta}, dcutoff={dcutoff}")
        self.mincutoff, self.beta, self.dcutoff = float(mincutoff), float(beta), float(dcutoff)
        self._hold = HoldLast()
        self.reset()

    def reset(self) -> None:
        self._x = np.zeros((JOINT_COUNT, 3))        # filtered position
        self._dx = np.zeros((JOINT_COUNT, 3))       # filtered speed, mm/s
        self._raw = np.zeros((JOINT_COUNT, 3))      # previous raw sample
        self._t = np.zeros(JOINT_COUNT)
        self._started = np.zeros(JOINT_COUNT, bool)
        self._hold.reset()

    def update(self, t_s, positions_mm, confidence) -> np.ndarray:
        z, c = check_frame(positions_mm, confidence)
        t = float(t_s)
        seen = measured_mask(z, c)
        first = seen & ~self._started
        dt = t - self._t
        # A repeated or backwards timestamp carries no new information about speed: skip it.
        step = seen & self._started & (dt > 0)
        if first.any():
            self._x[first] = z[first]
            self._raw[first] = z[first]
            self._dx[first] = 0.0
            self._t[first] = t
            self._started |= first
        if step.any():
            d = dt[step, None]
            speed = (z[step] - self._raw[step]) / d
            a_d = smoothing_factor(self.dcutoff, d)
            self._dx[step] += a_d * (speed - self._dx[step])
            cutoff = self.mincutoff + self.beta * np.abs(self._dx[step])
            a = smoothing_factor(cutoff, d)
            self._x[step] += a * (z[step] - self._x[step])
            self._raw[step] = z[step]
            self._t[step] = t
        return self._hold.apply(self._x, first | step)

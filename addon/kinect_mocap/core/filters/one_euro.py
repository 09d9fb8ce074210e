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


_TWO_PI = 2.0 * math.pi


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
        self._tau_d = 1.0 / (_TWO_PI * self.dcutoff)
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
        seen = measured_mask(z, c)
        updated = self.step(float(t_s), np.where(seen[:, None], z, 0.0), seen)
        return self._hold.apply(self._x, updated)

    def step(self, t: float, z: np.ndarray, seen: np.ndarray) -> np.ndarray:
        """Feed the measured joints of one frame (``z`` finite where ``seen``); returns the mask of
        joints whose estimate (``self.estimate``) this frame updated."""
        first = seen & ~self._started
        dt = t - self._t
        # A repeated or backwards timestamp carries no new information about speed: skip it.
        step = seen & self._started & (dt > 0)
        d = np.where(step, dt, 1.0)[:, None]
        speed = (z - self._raw) / d
        dx = self._dx + (speed - self._dx) / (1.0 + self._tau_d / d)
        cutoff = self.mincutoff + self.beta * np.abs(dx)
        x = self._x + (z - self._x) / (1.0 + 1.0 / (_TWO_PI * cutoff * d))
        if step.all():      # the usual frame: every joint measured and under way
            self._dx, self._x, self._raw = dx, x, z
            self._t[:] = t
            return step
        s3, f3 = step[:, None], first[:, None]
        self._dx = np.where(s3, dx, np.where(f3, 0.0, self._dx))
        self._x = np.where(s3, x, np.where(f3, z, self._x))
        updated = step | first
        self._raw = np.where(updated[:, None], z, self._raw)
        self._t = np.where(updated, t, self._t)
        self._started |= first
        return updated

    @property
    def estimate(self) -> np.ndarray:
        return self._x

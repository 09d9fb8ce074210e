"""Kinect SDK v1's skeleton smoothing: Holt double-exponential smoothing with a jitter radius and a
maximum-deviation clamp (``NUI_TRANSFORM_SMOOTH_PARAMETERS`` and Microsoft's "Skeletal Joint
Smoothing" white paper code), vectorised over the 15 joints.

Per frame and joint: a jitter filter pulls a raw point that moved less than ``jitter_radius`` toward
the previous estimate; Holt's smoothing/trend update follows; the output is the estimate pushed
``prediction`` frames ahead along the trend, clamped to within ``max_deviation_radius`` of the raw
point. Radii are in millimetres here (the SDK's metres x 1000). As in the SDK, an inferred joint
(NiTE confidence below 1) gets twice the radii, and a joint that was not measured restarts its
history when it comes back (the SDK's reset; here without ever reading the missing sample).
"""
from __future__ import annotations

import numpy as np

from ..joints import JOINT_COUNT
from .base import HoldLast, JointFilter, check_frame, measured_mask


class HoltFilter(JointFilter):
    name = "holt"
    causal = True

    def __init__(self, smoothing: float = 0.5, correction: float = 0.5, prediction: float = 0.5,
                 jitter_radius_mm: float = 50.0, max_deviation_radius_mm: float = 40.0) -> None:
        for label, v in (("smoothing", smoothing), ("correction", correction)):
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"holt: {label} must be in [0, 1], got {v}")
        if prediction < 0 or jitter_radius_mm <= 0 or max_deviation_radius_mm <= 0:
            raise ValueError("holt: prediction >= 0 and both radii > 0 required")
        self.smoothing, self.correction, self.prediction = float(smoothing), float(correction), float(prediction)
        self.jitter_radius, self.max_deviation = float(jitter_radius_mm), float(max_deviation_radius_mm)
        self._hold = HoldLast()
        self.reset()

    def reset(self) -> None:
        self._raw = np.zeros((JOINT_COUNT, 3))
        self._filtered = np.zeros((JOINT_COUNT, 3))
        self._trend = np.zeros((JOINT_COUNT, 3))
        self._count = np.zeros(JOINT_COUNT, np.int64)
        self._hold.reset()

    def update(self, t_s, positions_mm, confidence) -> np.ndarray:
        z, c = check_frame(positions_mm, confidence)
        seen = measured_mask(z, c)
        self._count[~seen] = 0
        inferred = (c < 1.0)[:, None]
        jitter = np.where(inferred, 2.0 * self.jitter_radius, self.jitter_radius)
        max_dev = np.where(inferred, 2.0 * self.max_deviation, self.max_deviation)

        filtered = self._filtered.copy()
        trend = self._trend.copy()
        first = seen & (self._count == 0)
        second = seen & (self._count == 1)
        later = seen & (self._count >= 2)
        zz = np.where(seen[:, None], z, 0.0)

        filtered[first] = zz[first]
        trend[first] = 0.0

        filtered[second] = 0.5 * (zz[second] + self._raw[second])
        trend[second] = (self.correction * (filtered[second] - self._filtered[second])
                         + (1.0 - self.correction) * self._trend[second])

        if later.any():
            prev_f, prev_t = self._filtered[later], self._trend[later]
            raw = zz[later]
            dist = np.linalg.norm(raw - prev_f, axis=1, keepdims=True)
            w = np.minimum(dist / jitter[later], 1.0)
            dejittered = np.where(dist <= jitter[later], raw * w + prev_f * (1.0 - w), raw)
            f = dejittered * (1.0 - self.smoothing) + (prev_f + prev_t) * self.smoothing
            filtered[later] = f
            trend[later] = self.correction * (f - prev_f) + (1.0 - self.correction) * prev_t

        predicted = filtered + self.prediction * trend
        dev = predicted - zz
        dev_len = np.linalg.norm(dev, axis=1, keepdims=True)
        too_far = dev_len > max_dev
        scale = np.where(too_far, max_dev / np.where(too_far, dev_len, 1.0), 1.0)
        predicted = zz + dev * scale

        self._raw[seen] = zz[seen]
        self._filtered[seen] = filtered[seen]
        self._trend[seen] = trend[seen]
        self._count[seen] += 1
        return self._hold.apply(predicted, seen)

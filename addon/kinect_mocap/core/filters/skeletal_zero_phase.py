"""``skeletal_zero_phase``: the offline smoother for baking (non-causal, sees the whole take).

1. The ``skeletal`` filter's glitch test runs forward in time and again backward: a glitch is a jump
   in and a jump out, so whichever end one pass confirms too early the other pass still holds back.
   A sample either pass held back is an outlier.
2. Outliers and gaps are bridged by linear interpolation in time.
3. A zero-phase Butterworth low-pass (filtfilt) smooths the bridged signal: no lag at all.
4. Frames where a joint was not measured at all stay missing (NaN, confidence untouched), like the
   ``butterworth`` filter; bridged outliers get the smoothed value, since they were measured.
"""
from __future__ import annotations

import numpy as np

from .base import OfflineJointFilter, check_track_arrays, measured_mask
from .butterworth import zero_phase_lowpass
from .skeletal import SkeletalFilter


def held_back_mask(time_s: np.ndarray, positions_mm: np.ndarray, confidence: np.ndarray,
                   reverse: bool = False, **params) -> np.ndarray:
    """(F, 15) bool: the samples the skeletal glitch test held back, run forward or backward in time."""
    f = SkeletalFilter(**params)
    order = np.arange(len(time_s))[::-1] if reverse else np.arange(len(time_s))
    clock = -time_s if reverse else time_s
    held = np.zeros(confidence.shape, bool)
    for i in order:
        f.update(clock[i], positions_mm[i], confidence[i])
        held[i] = f.held_back
    return held


class SkeletalZeroPhaseFilter(OfflineJointFilter):
    name = "skeletal_zero_phase"

    # 3 Hz (was 4): the cutoff chosen on two of Bandai / CMU / the real Kinect recordings and held
    # out on the third, in every split (make validate, "Cross-dataset split").
    def __init__(self, cutoff_hz: float = 3.0, order: int = 2, accel_mm_s2: float = 6000.0) -> None:
        if not cutoff_hz > 0 or int(order) < 1:
            raise ValueError(f"skeletal_zero_phase: cutoff_hz > 0 and order >= 1 required, got {cutoff_hz}, {order}")
        self.cutoff_hz, self.order = float(cutoff_hz), int(order)
        self.glitch_params = dict(accel_mm_s2=accel_mm_s2)
        SkeletalFilter(**self.glitch_params)  # validate now, not on the first track

    def outliers(self, time_s, positions_mm, confidence) -> np.ndarray:
        """(F, 15) bool: measured samples held back by the forward or the backward glitch test."""
        t, p, c = check_track_arrays(time_s, positions_mm, confidence)
        forward = held_back_mask(t, p, c, **self.glitch_params)
        backward = held_back_mask(t, p, c, reverse=True, **self.glitch_params)
        return (forward | backward) & measured_mask(p, c)

    def filter_arrays(self, time_s, positions_mm, confidence) -> np.ndarray:
        t, p, c = check_track_arrays(time_s, positions_mm, confidence)
        measured = measured_mask(p, c)
        usable = measured & ~self.outliers(t, p, c)
        out = zero_phase_lowpass(t, p, usable, self.cutoff_hz, self.order, keep_bridged=True)
        from .robust_zero_phase import hold_span_ends
        hold_span_ends(out, measured)
        out[~measured] = np.nan
        return out

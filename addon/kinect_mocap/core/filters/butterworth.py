"""Offline zero-phase Butterworth low-pass (scipy.signal.filtfilt), the usual biomechanics smoother.

Forward-backward filtering cancels the phase (no lag) and squares the magnitude response. Gaps are
bridged by linear interpolation only so the filter has a continuous signal to run on; the bridged
samples are put back as missing (NaN) in the output. Samples are treated as evenly spaced at the
track's median frame rate.
"""
from __future__ import annotations

import numpy as np

from .base import OfflineJointFilter, check_track_arrays, measured_mask


def fill_gaps(t: np.ndarray, values: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """(F, J, 3) with each joint's unmeasured frames linearly interpolated in time (ends held)."""
    out = values.copy()
    for j in range(values.shape[1]):
        ok = seen[:, j]
        if ok.all() or not ok.any():
            continue
        for a in range(3):
            out[~ok, j, a] = np.interp(t[~ok], t[ok], values[ok, j, a])
    return out


def median_frame_rate(t: np.ndarray) -> float:
    dt = np.diff(t)
    dt = dt[dt > 0]
    return float(1.0 / np.median(dt)) if len(dt) else 30.0


def zero_phase_lowpass(t: np.ndarray, values: np.ndarray, seen: np.ndarray, cutoff_hz: float,
                       order: int, keep_bridged: bool = False) -> np.ndarray:
    """filtfilt of each joint coordinate over its measured span; NaN where not ``seen`` (unless
    ``keep_bridged``: then the smoothed bridge inside the span is kept)."""
    from scipy.signal import butter, filtfilt  # scipy only where an offline filter is asked for

    fs = median_frame_rate(t)
    filled = fill_gaps(t, values, seen)
    out = np.full_like(values, np.nan)
    nyquist = 0.5 * fs
    if cutoff_hz >= nyquist:
        out = fill_gaps(t, values, seen) if keep_bridged else out
        out[seen] = values[seen]      # nothing to remove below Nyquist: pass through
        return out
    b, a = butter(order, cutoff_hz / nyquist)
    pad = 3 * max(len(a), len(b))
    for j in range(values.shape[1]):
        ok = seen[:, j]
        if not ok.any():
            continue
        lo, hi = np.flatnonzero(ok)[[0, -1]]
        span = filled[lo:hi + 1, j]
        if len(span) > pad:
            smoothed = filtfilt(b, a, span, axis=0)
        else:
            smoothed = filtfilt(b, a, span, axis=0, padlen=len(span) - 1) if len(span) > 1 else span
        out[lo:hi + 1, j] = smoothed
    if not keep_bridged:
        out[~seen] = np.nan
    return out


class ButterworthFilter(OfflineJointFilter):
    name = "butterworth"

    def __init__(self, cutoff_hz: float = 6.0, order: int = 2) -> None:
        if not cutoff_hz > 0 or int(order) < 1:
            raise ValueError(f"butterworth: cutoff_hz > 0 and order >= 1 required, got {cutoff_hz}, {order}")
        self.cutoff_hz, self.order = float(cutoff_hz), int(order)

    def filter_arrays(self, time_s, positions_mm, confidence) -> np.ndarray:
        t, p, c = check_track_arrays(time_s, positions_mm, confidence)
        return zero_phase_lowpass(t, p, measured_mask(p, c), self.cutoff_hz, self.order)

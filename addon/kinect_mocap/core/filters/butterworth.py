"""Offline zero-phase Butterworth low-pass (scipy.signal.filtfilt), the usual biomechanics smoother.

Forward-backward filtering cancels the phase (no lag) and squares the magnitude response. Gaps are
bridged by linear interpolation only so the filter has a continuous signal to run on; the bridged
samples are put back as missing (NaN) in the output. A track with irregular steps (dropped frames)
is filtered on its base-step grid, dropped frames bridged the same way, and read back at its times.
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


def sampling_step(t: np.ndarray) -> tuple[float, bool]:
    """The track's base time step (its finest regular step) and whether every step is that one.

    A sensor that drops frames (UTKinect's 30 Hz stream logged at 7-30 Hz) has steps that are
    multiples of its base step: the filter then runs on that base grid with the drops bridged.
    """
    dt = np.diff(t)
    dt = dt[dt > 0]
    if not len(dt):
        return 1.0 / 30.0, True
    base = float(np.median(dt))
    finest = float(np.percentile(dt, 2))   # a stray near-duplicate timestamp is not a step
    if finest < 0.6 * base:                # most steps skip frames: the base is the finest step
        near = dt[(dt >= finest) & (dt <= 1.5 * finest)]
        base = float(np.median(near)) if len(near) else float(dt.min())
    # Logging jitter (MSRC-12's 21-47 ms around 33 ms) is not a dropped frame.
    return base, bool(np.all(np.abs(dt - base) <= 0.5 * base))


# The highest cut-off a take's own rate allows, as a share of its Nyquist frequency (half its
# median sample rate): a 6 Hz cut-off on a 7.5 Hz take (Nyquist 3.75 Hz) becomes 3 Hz.
NYQUIST_SHARE = 0.8


def effective_cutoff(t: np.ndarray, cutoff_hz: float) -> float:
    """``cutoff_hz`` lowered to NYQUIST_SHARE of the take's Nyquist frequency when above it. The
    take's rate is its median sample rate, not the finer grid it may be filtered on: content above
    half the rate the samples arrive at is not in the data."""
    dt = np.diff(np.asarray(t, float))
    dt = dt[dt > 0]
    if not len(dt):
        return float(cutoff_hz)
    return float(min(cutoff_hz, NYQUIST_SHARE * 0.5 / float(np.median(dt))))


def _line_end(span: np.ndarray, frames: int) -> np.ndarray:
    """The least-squares line through the first ``frames`` samples of ``span``, at its first sample."""
    x = np.arange(frames, dtype=float)
    x -= x.mean()
    y = span[:frames]
    slope = (x @ (y - y.mean(axis=0))) / (x @ x)
    return y.mean(axis=0) + slope * x[0]


def _filtfilt_span(b, a, span: np.ndarray, edge_frames: int = 0) -> np.ndarray:
    """filtfilt over one span. filtfilt's own padding (odd extension about the end samples) pins
    each end to its raw sample, noise and all: the first and last frames of a take kept their full
    sensor noise, the largest errors of the smoothed take. With ``edge_frames`` >= 2 the span is
    extended instead by point reflection about a least-squares line's value over its first (last)
    ``edge_frames`` samples: the ends keep the local slope, not the end sample's noise."""
    from scipy.signal import filtfilt

    n = len(span)
    pad = 3 * max(len(a), len(b))
    if edge_frames >= 2 and n > 3:
        m = min(n, int(edge_frames))
        k = min(n - 1, max(pad, 2 * m))
        head, tail = _line_end(span, m), _line_end(span[::-1], m)
        ext = np.concatenate([2.0 * head - span[k:0:-1], span, 2.0 * tail - span[-2:-k - 2:-1]], axis=0)
        return filtfilt(b, a, ext, axis=0, padlen=0)[k:k + n]
    if n > pad:
        return filtfilt(b, a, span, axis=0)
    return filtfilt(b, a, span, axis=0, padlen=n - 1) if n > 1 else span


def zero_phase_lowpass(t: np.ndarray, values: np.ndarray, seen: np.ndarray, cutoff_hz: float,
                       order: int, keep_bridged: bool = False, edge_periods: float = 0.0) -> np.ndarray:
    """filtfilt of each joint coordinate over its measured span; NaN where not ``seen`` (unless
    ``keep_bridged``: then the smoothed bridge inside the span is kept). Irregular time steps are
    filtered on the base-step grid and read back at the track's own times. ``edge_periods`` > 0:
    each span's ends are estimated by a line over that many periods of the cut-off (see
    ``_filtfilt_span``) instead of being pinned to their raw samples."""
    from scipy.signal import butter  # scipy only where an offline filter is asked for

    step, regular = sampling_step(t)
    nyquist = 0.5 / step
    cutoff_hz = effective_cutoff(t, cutoff_hz)
    if cutoff_hz >= nyquist:          # nothing to remove below Nyquist: pass through
        out = fill_gaps(t, values, seen) if keep_bridged else np.full_like(values, np.nan)
        out[seen] = values[seen]
        return out
    b, a = butter(order, cutoff_hz / nyquist)
    edge = int(round(edge_periods / (cutoff_hz * step))) if edge_periods > 0 else 0
    out = np.full_like(values, np.nan)
    filled = fill_gaps(t, values, seen) if regular else None
    for j in range(values.shape[1]):
        ok = seen[:, j]
        if not ok.any():
            continue
        lo, hi = np.flatnonzero(ok)[[0, -1]]
        if regular:
            out[lo:hi + 1, j] = _filtfilt_span(b, a, filled[lo:hi + 1, j], edge)
            continue
        grid = np.arange(t[lo], t[hi] + 0.5 * step, step)
        on_grid = np.stack([np.interp(grid, t[ok], values[ok, j, k]) for k in range(3)], axis=1)
        smoothed = _filtfilt_span(b, a, on_grid, edge)
        out[lo:hi + 1, j] = np.stack([np.interp(t[lo:hi + 1], grid, smoothed[:, k]) for k in range(3)], axis=1)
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

"""``robust_zero_phase``: the offline smoother for baking, with a glitch test that sees the whole take.

A tracker glitch is one joint thrown 150-400 mm off for a few frames (1-5 in the documented noise
model, ``validation/noise.py``) and then back. Offline, both its ends are visible, so three tests
vote, and a sample any of them flags is an outlier:

1. **Hampel test.** Each joint coordinate's centred running median over ``window`` frames (11: a
   glitch of up to 5 frames is a minority of any window, so the median ignores it) is the
   reference; a sample whose distance from it (the depth axis divided by ``depth_factor``) is past
   ``hampel_sigma`` robust scales and ``min_jump_mm`` is an outlier. The scale is the joint's own
   (the median of those distances over the take, as a Gaussian sigma), so a hand's faster motion
   and the noise of a far performer set it, not a constant.
2. **Bone lengths.** Each segment of ``skeletal.LENGTH_PAIRS`` has a length fitted over the whole
   take (its median) and a spread (its MAD). A segment off its length by more than
   ``bone_sigma`` spreads (and ``bone_floor_mm``) names a culprit: of its two ends, the one
   further from its running median. That end is an outlier when it is also past
   ``bone_hampel_sigma`` (a lower bar: two tests agree).
3. The ``skeletal`` filter's causal glitch test, run forward and backward in time (the
   ``skeletal_zero_phase`` filter's test).

Outliers and gaps are bridged by linear interpolation, a zero-phase Butterworth low-pass
(filtfilt) smooths the bridged signal (no lag at all), and frames where a joint was not measured
at all stay missing (NaN), as with ``skeletal_zero_phase``.
"""
from __future__ import annotations

import warnings

import numpy as np

from .base import check_track_arrays, measured_mask
from .butterworth import zero_phase_lowpass
from .skeletal import LENGTH_PAIRS
from .skeletal_zero_phase import EDGE_PERIODS, SkeletalZeroPhaseFilter, hold_span_ends  # noqa: F401

_MEDIAN_NORM_TO_SIGMA = 1.5382   # median length of a 3-D standard normal vector
_MAD_TO_SIGMA = 1.4826


def running_median(values: np.ndarray, seen: np.ndarray, window: int) -> np.ndarray:
    """(F, J, 3): each joint coordinate's median over the centred ``window`` frames, of the
    measured samples only (NaN where a window has none)."""
    from numpy.lib.stride_tricks import sliding_window_view

    half = window // 2
    v = np.where(seen[..., None], values, np.nan)
    padded = np.pad(v, ((half, half), (0, 0), (0, 0)), constant_values=np.nan)
    windows = sliding_window_view(padded, window, axis=0)        # (F, J, 3, window)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)          # all-NaN windows: NaN
        return np.nanmedian(windows, axis=-1)


def hampel_scores(values: np.ndarray, reference: np.ndarray, seen: np.ndarray, depth_factor: float,
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(F, J) distance of each sample from its reference (mm, the depth axis divided by
    ``depth_factor``) and the same in robust scales of its joint (0 where not measured)."""
    gain = np.array([1.0, 1.0, 1.0 / float(depth_factor)])
    d = (values - reference) * gain
    dist = np.sqrt(np.einsum("fjk,fjk->fj", d, d))
    dist = np.where(seen & np.isfinite(dist), dist, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        scale = np.nanmedian(dist, axis=0) / _MEDIAN_NORM_TO_SIGMA      # (J,)
    scale = np.where(np.isfinite(scale) & (scale > 0), scale, np.inf)
    dist = np.nan_to_num(dist, nan=0.0)
    return dist, dist / scale


def bone_culprits(values: np.ndarray, seen: np.ndarray, score: np.ndarray, bone_sigma: float,
                  bone_floor_mm: float) -> np.ndarray:
    """(F, J) bool: the joint is the end further from its running median (higher ``score``) of a
    segment measured off its whole-take length by more than ``bone_sigma`` spreads and the floor."""
    a, b = LENGTH_PAIRS[:, 0], LENGTH_PAIRS[:, 1]
    both = seen[:, a] & seen[:, b]
    length = np.linalg.norm(values[:, a] - values[:, b], axis=-1)
    length = np.where(both, length, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(length, axis=0)
        mad = np.nanmedian(np.abs(length - med), axis=0)
    tol = np.maximum(bone_sigma * _MAD_TO_SIGMA * mad, bone_floor_mm)
    with np.errstate(invalid="ignore"):
        broken = both & (np.abs(length - med) > tol)
    a_worse = score[:, a] >= score[:, b]
    out = np.zeros(seen.shape, bool)
    frames, pairs = np.nonzero(broken)
    culprit = np.where(a_worse[frames, pairs], a[pairs], b[pairs])
    out[frames, culprit] = True
    return out


class RobustZeroPhaseFilter(SkeletalZeroPhaseFilter):
    name = "robust_zero_phase"

    def __init__(self, cutoff_hz: float = 3.0, order: int = 2, accel_mm_s2: float = 6000.0,
                 window: int = 11, hampel_sigma: float = 4.0, bone_hampel_sigma: float = 2.5,
                 min_jump_mm: float = 60.0, bone_sigma: float = 3.0, bone_floor_mm: float = 25.0,
                 depth_factor: float = 1.5, reference: str = "smooth", depth_cutoff_ratio: float = 1.0,
                 trunk_cutoff_ratio: float = 0.5, passes: int = 1, edge_periods: float = EDGE_PERIODS,
                 length_passes: int = 3) -> None:
        super().__init__(cutoff_hz, order, accel_mm_s2, depth_cutoff_ratio, trunk_cutoff_ratio, edge_periods,
                         length_passes)
        if int(window) < 3 or int(window) % 2 == 0:
            raise ValueError(f"robust_zero_phase: window must be an odd number of frames >= 3, got {window}")
        if not (hampel_sigma > 0 and bone_hampel_sigma > 0 and bone_sigma > 0 and depth_factor > 0
                and min_jump_mm >= 0 and bone_floor_mm >= 0):
            raise ValueError("robust_zero_phase: the sigmas and depth_factor must be > 0, "
                             "min_jump_mm and bone_floor_mm >= 0")
        if reference not in ("smooth", "median"):
            raise ValueError(f"robust_zero_phase: reference must be 'smooth' or 'median', got {reference!r}")
        if int(passes) < 1:
            raise ValueError(f"robust_zero_phase: passes must be >= 1, got {passes}")
        self.window, self.reference, self.passes = int(window), reference, int(passes)
        self.hampel_sigma, self.bone_hampel_sigma = float(hampel_sigma), float(bone_hampel_sigma)
        self.min_jump_mm, self.bone_sigma = float(min_jump_mm), float(bone_sigma)
        self.bone_floor_mm, self.depth_factor = float(bone_floor_mm), float(depth_factor)

    def outliers(self, time_s, positions_mm, confidence) -> np.ndarray:
        """(F, 15) bool: measured samples any of the three tests flags."""
        t, p, c = check_track_arrays(time_s, positions_mm, confidence)
        seen = measured_mask(p, c)
        values = np.where(seen[..., None], p, 0.0)
        flagged = skeletal = super().outliers(t, p, c)
        for _ in range(self.passes if self.reference == "smooth" else 1):
            if self.reference == "median":
                reference = running_median(values, seen, self.window)
            else:   # the take smoothed without the outliers so far: it follows fast limbs a median clips
                reference = zero_phase_lowpass(t, values, seen & ~flagged, self.cutoff_hz, self.order,
                                               keep_bridged=True)
            dist, score = hampel_scores(values, reference, seen, self.depth_factor)
            big = dist > self.min_jump_mm
            hampel = big & (score > self.hampel_sigma)
            bones = big & (score > self.bone_hampel_sigma) & bone_culprits(
                values, seen, score, self.bone_sigma, self.bone_floor_mm)
            flagged = skeletal | hampel | bones
        return flagged & seen


"""``skeletal_zero_phase``: the offline smoother for baking (non-causal, sees the whole take).

1. The ``skeletal`` filter's glitch test runs forward in time and again backward: a glitch is a jump
   in and a jump out, so whichever end one pass confirms too early the other pass still holds back.
   A sample either pass held back is an outlier.
   A glitch longer than the causal test holds back is taken by both passes, the forward one
   jumping into it and the backward one out of it: such a pair of jumps at most 12 frames apart
   whose span leaves one of the joint's segments off its take length by more than 1.5 robust
   spreads on average is an outlier too (``excursions``; at 1x / 1.5x the documented noise the
   bake's p99.9/raw after the solver 0.254 / 0.330 -> 0.225 / 0.303, Bandai 0.247 / 0.326 ->
   0.212 / 0.294, CMU unchanged; at 2x most glitches are taken inside the gate, no jump at all:
   unchanged).
2. Outliers and gaps are bridged by linear interpolation in time.
3. A zero-phase Butterworth low-pass (filtfilt) smooths the bridged signal: no lag at all. The
   trunk's joints (head, neck, shoulders, torso, hips) at ``trunk_cutoff_ratio`` x the cutoff
   (0.5): they move slower than the limbs' ends, and their short bones turn most per mm of noise.
   Each span's ends are estimated from a least-squares line over its first (last) 0.7 periods
   of the cut-off, the span extended by point reflection about that line's end value: filtfilt's
   own odd extension about the end sample left the first and last frames their raw noise.
   Measured samples outside the bridged span (a take that starts or ends on an outlier) take the
   span's nearest value.
4. The smoothed joints are moved onto the take's segment lengths (``onto_take_lengths``: the
   median over the take of each segment of ``skeletal.LENGTH_PAIRS``, ``length_passes`` (3)
   Jacobi sweeps): the smoothed noise along the segments goes. After the solver, at 1x / 1.5x /
   2x the documented noise over the 19 DEV clips, p99.9/raw 0.260 / 0.348 / 0.391 -> 0.254 /
   0.330 / 0.380 and bone direction/raw 0.570 / 0.576 / 0.589 -> 0.540 / 0.545 / 0.558.
5. Frames where a joint was not measured at all stay missing (NaN, confidence untouched), like the
   ``butterworth`` filter; bridged outliers get the smoothed value, since they were measured.
"""
from __future__ import annotations

import warnings

import numpy as np

from .base import OfflineJointFilter, check_track_arrays, measured_mask
from .butterworth import zero_phase_lowpass
from .skeletal import LENGTH_PAIRS, MOBILITY, SkeletalFilter


def held_back_mask(time_s: np.ndarray, positions_mm: np.ndarray, confidence: np.ndarray,
                   reverse: bool = False, with_jumps: bool = False, **params):
    """(F, 15) bool: the samples the skeletal glitch test held back, run forward or backward in time;
    ``with_jumps``: also the (F, 15) mask of the samples where it took a held-back jump as real."""
    f = SkeletalFilter(**params)
    order = np.arange(len(time_s))[::-1] if reverse else np.arange(len(time_s))
    clock = -time_s if reverse else time_s
    held = np.zeros(confidence.shape, bool)
    jumped = np.zeros(confidence.shape, bool)
    for i in order:
        f.update(clock[i], positions_mm[i], confidence[i])
        held[i] = f.held_back
        jumped[i] = f.jumped
    if with_jumps:
        return held, jumped
    return held


def excursions(p: np.ndarray, measured: np.ndarray, fh: np.ndarray, fj: np.ndarray, bh: np.ndarray,
               bj: np.ndarray, max_frames: int = 12, sigmas: float = 1.5) -> np.ndarray:
    """(F, 15) bool: the spans both passes took as real motion although they are one excursion: the
    forward pass took a jump into it (``fj``, after holding back ``fh``) and the backward pass took
    one out of it (``bj`` after ``bh``), at most ``max_frames`` apart, and one of the joint's
    segments is off its take length (median) by more than ``sigmas`` robust spreads on average
    over the span. A glitch longer than the causal test holds back is a jump in and a jump out
    with the bones broken in between; a real move that goes out and comes back keeps its bones."""
    a_, b_ = LENGTH_PAIRS[:, 0], LENGTH_PAIRS[:, 1]
    both = measured[:, a_] & measured[:, b_]
    length = np.where(both, np.linalg.norm(p[:, a_] - p[:, b_], axis=-1), np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(length, axis=0)
        sd = 1.4826 * np.nanmedian(np.abs(length - med), axis=0)
    dev = np.abs(length - med) / np.maximum(sd, 1e-6)
    out = np.zeros(measured.shape, bool)
    F, J = measured.shape
    for j in range(J):
        segs = np.flatnonzero((a_ == j) | (b_ == j))
        jf = np.flatnonzero(fj[:, j])
        jb = np.flatnonzero(bj[:, j])
        if not len(jf) or not len(jb):
            continue
        for i in jf:
            a = i
            while a > 0 and fh[a - 1, j]:
                a -= 1
            later = jb[jb >= i - 1]
            if not len(later):
                continue
            k = later[0]
            b = k
            while b + 1 < F and bh[b + 1, j]:
                b += 1
            if b - a + 1 > max_frames or b < a:
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                m = np.nanmean(dev[a:b + 1][:, segs], axis=0) if len(segs) else np.array([np.nan])
            if np.isfinite(m).any() and np.nanmax(m) > sigmas:
                out[a:b + 1, j] = True
    return out & measured


# Each span's ends from a line over 0.7 periods of the cut-off (7 frames at 3 Hz and 30 fps, 14 for
# the trunk) instead of filtfilt's odd extension about the end sample, which left the first and
# last frames their raw noise (they were most clips' largest bake errors at 2x the noise). Chosen
# on Bandai (0.5 / 0.7 / 1 periods: p99.9 after the solver 0.242 / 0.253 / 0.273 of raw at 1x,
# 0.426 / 0.383 / 0.385 at 2x; the odd extension 0.245 / 0.411), held out on CMU: 0.311 -> 0.298,
# 0.359 -> 0.351, 0.445 -> 0.433 at 1x / 1.5x / 2x, bone direction 0.576 -> 0.575 ... 0.571 -> 0.570.
EDGE_PERIODS = 0.7


class SkeletalZeroPhaseFilter(OfflineJointFilter):
    name = "skeletal_zero_phase"

    # 3 Hz (was 4): the cutoff chosen on two of Bandai / CMU / the real Kinect recordings and held
    # out on the third, in every split (make validate, "Cross-dataset split").
    # The trunk (head, neck, shoulders, torso, hips) at half of it: it moves slower than the limbs,
    # and its short bones (clavicles, pelvis, neck) turn most per mm of noise. Chosen on the Bandai
    # clips (0.4 / 0.5 / 0.67 / 1), held out on CMU: bone direction after the solver 0.61 -> 0.58
    # of raw at 1x, 0.62 -> 0.57 at 2x (python -m kinect_mocap.validation.limits_tables --part cmu).
    def __init__(self, cutoff_hz: float = 3.0, order: int = 2, accel_mm_s2: float = 6000.0,
                 depth_cutoff_ratio: float = 1.0, trunk_cutoff_ratio: float = 0.5,
                 edge_periods: float = EDGE_PERIODS, length_passes: int = 3) -> None:
        if not cutoff_hz > 0 or int(order) < 1 or not depth_cutoff_ratio > 0 or not edge_periods >= 0:
            raise ValueError(f"skeletal_zero_phase: cutoff_hz > 0, order >= 1, depth_cutoff_ratio > 0 and "
                             f"edge_periods >= 0 required, got {cutoff_hz}, {order}, {depth_cutoff_ratio}, "
                             f"{edge_periods}")
        self.edge_periods = float(edge_periods)
        if int(length_passes) < 0:
            raise ValueError(f"skeletal_zero_phase: length_passes must be >= 0, got {length_passes}")
        self.length_passes = int(length_passes)
        self.cutoff_hz, self.order = float(cutoff_hz), int(order)
        self.depth_cutoff_ratio, self.trunk_cutoff_ratio = float(depth_cutoff_ratio), float(trunk_cutoff_ratio)
        self.glitch_params = dict(accel_mm_s2=accel_mm_s2)
        SkeletalFilter(**self.glitch_params)  # validate now, not on the first track

    def outliers(self, time_s, positions_mm, confidence) -> np.ndarray:
        """(F, 15) bool: measured samples held back by the forward or the backward glitch test."""
        t, p, c = check_track_arrays(time_s, positions_mm, confidence)
        forward, fj = held_back_mask(t, p, c, with_jumps=True, **self.glitch_params)
        backward, bj = held_back_mask(t, p, c, reverse=True, with_jumps=True, **self.glitch_params)
        m = measured_mask(p, c)
        return (forward | backward | excursions(p, m, forward, fj, backward, bj)) & m

    def filter_arrays(self, time_s, positions_mm, confidence) -> np.ndarray:
        t, p, c = check_track_arrays(time_s, positions_mm, confidence)
        measured = measured_mask(p, c)
        usable = measured & ~self.outliers(t, p, c)
        out = smooth_bridged(t, p, usable, measured, self.cutoff_hz, self.order, self.depth_cutoff_ratio,
                             self.trunk_cutoff_ratio, self.edge_periods)
        return onto_take_lengths(out, measured, self.length_passes) if self.length_passes else out


def onto_take_lengths(out: np.ndarray, measured: np.ndarray, passes: int) -> np.ndarray:
    """(F, 15, 3): the smoothed take with each segment of ``skeletal.LENGTH_PAIRS`` moved toward its
    length over the take (the median over the frames where both ends were measured), each end by
    half the difference along the segment, a joint's moves averaged over its segments, ``passes``
    Jacobi sweeps; the segments' lengths are constant, the smoothed noise along them is not.
    Unmeasured frames stay as they are (missing)."""
    a, b = LENGTH_PAIRS[:, 0], LENGTH_PAIRS[:, 1]
    both = measured[:, a] & measured[:, b]
    length = np.linalg.norm(out[:, a] - out[:, b], axis=-1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)          # a segment never measured: NaN
        take = np.nanmedian(np.where(both, length, np.nan), axis=0)
    use = both & np.isfinite(take)[None]
    if not use.any():
        return out
    pairs = np.arange(len(a))
    signed = np.zeros((len(a), out.shape[1]))
    signed[pairs, a], signed[pairs, b] = 1.0, -1.0
    ends = signed[None] * use[..., None]                          # (F, pairs, 15)
    share = 0.5 / np.maximum(np.abs(ends).sum(axis=1), 1.0)[..., None]
    target = np.nan_to_num(take)[None]
    x = np.where(measured[..., None], out, 0.0)
    for _ in range(int(passes)):
        diff = np.einsum("pj,fjk->fpk", signed, x)
        length = np.sqrt(np.einsum("fpk,fpk->fp", diff, diff))
        stretch = np.where(use, (target - length) / np.maximum(length, 1e-6), 0.0)
        x = x + share * np.einsum("fpj,fpk->fjk", ends, diff * stretch[..., None])
    return np.where(measured[..., None], x, out)


def smooth_bridged(t, p, usable, measured, cutoff_hz: float, order: int, depth_cutoff_ratio: float = 1.0,
                   trunk_cutoff_ratio: float = 1.0, edge_periods: float = 0.0):
    """The zero-phase low-pass of the usable samples, outliers and gaps bridged; the sensor's depth
    axis (Z, its noisiest: a depth camera is least sure along its rays) at ``depth_cutoff_ratio`` x
    the cutoff; the ends of each span from a line over ``edge_periods`` periods of the cut-off
    (``butterworth.zero_phase_lowpass``). Measured samples outside the bridged span take its
    nearest value (left NaN, the solver would read a joint it was given as unseen); unmeasured
    ones stay missing."""
    out = zero_phase_lowpass(t, p, usable, cutoff_hz, order, keep_bridged=True, edge_periods=edge_periods)
    if depth_cutoff_ratio != 1.0:
        out[..., 2] = zero_phase_lowpass(t, p, usable, cutoff_hz * depth_cutoff_ratio, order,
                                         keep_bridged=True, edge_periods=edge_periods)[..., 2]
    if trunk_cutoff_ratio != 1.0:
        trunk = MOBILITY <= 1.5
        slow = smooth_bridged(t, p[:, trunk], usable[:, trunk], measured[:, trunk], cutoff_hz * trunk_cutoff_ratio,
                              order, depth_cutoff_ratio, edge_periods=edge_periods)
        out[:, trunk] = slow
    hold_span_ends(out, measured, t)
    out[~measured] = np.nan
    return out


def hold_span_ends(out: np.ndarray, measured: np.ndarray, t: np.ndarray | None = None,
                   extrapolate_s: float = 0.1) -> None:
    """In place: measured samples outside the smoothed span (outliers at a take's start or end,
    which interpolation cannot bridge) continue the span's end at half its end velocity (over its
    outermost three frames; up to ``extrapolate_s`` seconds out, then held): a fast limb keeps
    moving where a held value stays behind, and half is what the noisy ends of a zero-phase
    filter's output bear (the full velocity was worse at 2x the noise; on the Bandai clips half
    took the bake's p99.9 from 0.28 / 0.36 / 0.40 of raw at 1x / 1.5x / 2x to 0.24 / 0.34 / 0.41).
    Without times, the nearest value is held."""
    hole = measured & ~np.isfinite(out).all(axis=-1)
    for j in np.flatnonzero(hole.any(axis=0)):
        ok = np.flatnonzero(np.isfinite(out[:, j]).all(axis=-1))
        if not len(ok):
            continue
        rows = np.flatnonzero(hole[:, j])
        after = ok[np.clip(np.searchsorted(ok, rows), 0, len(ok) - 1)]
        before = ok[np.clip(np.searchsorted(ok, rows) - 1, 0, len(ok) - 1)]
        nearest = np.where(np.abs(before - rows) < np.abs(after - rows), before, after)
        out[rows, j] = out[nearest, j]
        if t is None or len(ok) < 2:
            continue
        k = min(3, len(ok) - 1)
        for edge, inner, side in ((ok[0], ok[k], rows < ok[0]), (ok[-1], ok[-1 - k], rows > ok[-1])):
            if not side.any() or t[edge] == t[inner]:
                continue
            r = rows[side]
            velocity = (out[edge, j] - out[inner, j]) / (t[edge] - t[inner])
            reach = np.clip(t[r] - t[edge], -extrapolate_s, extrapolate_s)
            out[r, j] = out[edge, j] + 0.5 * reach[:, None] * velocity

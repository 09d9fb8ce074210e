"""``skeletal_zero_phase``: the offline smoother for baking (non-causal, sees the whole take).

1. The ``skeletal`` filter's glitch test runs forward in time and again backward: a glitch is a jump
   in and a jump out, so whichever end one pass confirms too early the other pass still holds back.
   A sample either pass held back is an outlier.
   A glitch longer than the causal test holds back is taken by both passes, the forward one
   jumping into it and the backward one out of it: such a pair of jumps at most 12 frames apart
   whose span leaves one of the joint's segments off its take length by more than 1.5 robust
   spreads on average is an outlier too, unless one of the jumps is the return from a glitch the
   take began or ended on, which the other pass held back (``excursions``; at 1x / 1.5x the documented noise the
   bake's p99.9/raw after the solver 0.254 / 0.330 -> 0.225 / 0.303, Bandai 0.247 / 0.326 ->
   0.212 / 0.294, CMU unchanged; at 2x most glitches are taken inside the gate, no jump at all:
   unchanged). The glitch test runs without the live filter's young-joint mirror rules
   (``mirror_start``).
   A glitch the causal gate took as motion (at 2x the noise most of them: the gate is wider than
   the glitch) leaves no jump to pair; it is found by its shape with both ends in view
   (``span_glitches``): 1-6 samples of one joint off a quadratic through the samples around them
   by one offset, many noise scales and more than twice the path the joint travels there, the
   joint's segments fitting the body once the offset is taken off (at 1x / 1.5x / 2x the noise,
   p99.9/raw after the solver on Bandai 0.212 / 0.294 / 0.368 -> 0.212 / 0.290 / 0.338, CMU
   held out unchanged).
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
   median over the take of each segment of ``skeletal.LENGTH_PAIRS``, ``length_passes`` (30)
   Jacobi sweeps): the smoothed noise along the segments goes. After the solver, at 1x / 1.5x /
   2x the documented noise over the 19 DEV clips, p99.9/raw 0.260 / 0.348 / 0.391 -> 0.254 /
   0.330 / 0.380 and bone direction/raw 0.570 / 0.576 / 0.589 -> 0.540 / 0.545 / 0.558 (3 sweeps).
   30 sweeps, not 3: a joint's move is averaged over its segments (a shoulder has four), so 3
   Jacobi sweeps left segments up to 59 mm off their length at 2x the noise; a clavicle shrunk
   to 40 % of its length let the smoothed noise swing the shoulder round the neck, where the
   clavicle's limit held it for four frames and let go in one (``walk-left`` at 2x: bake jitter
   +6.3 % against ``--limits off``). 30 sweeps leave them within 5-15 mm (Bandai, tuned on 3 /
   10 / 30: bake p99.9/raw after the solver 0.190 / 0.311 / 0.321 -> 0.188 / 0.308 / 0.318 at 1x / 1.5x / 2x,
   direction 0.537 / 0.548 / 0.557 -> 0.527 / 0.538 / 0.545; the limits against off within
   +0.0 % on every clip after the bake; CMU held out 0.293 / 0.349 / 0.441 -> 0.292 / 0.349 /
   0.439). On the 12 real Kinect recordings bone-length spread 0.309 -> 0.030 of raw, but jitter
   0.300 -> 0.309: a real tracker's segments are not rigid.
5. Frames where a joint was not measured at all stay missing (NaN, confidence untouched), like the
   ``butterworth`` filter; bridged outliers get the smoothed value, since they were measured.
"""
from __future__ import annotations

import warnings

import numpy as np

from .base import OfflineJointFilter, check_track_arrays, measured_mask
from .butterworth import zero_phase_lowpass
from .skeletal import LENGTH_PAIRS, MOBILITY, SkeletalFilter, length_projection, onto_lengths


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


def take_lengths(p: np.ndarray, measured: np.ndarray):
    """Each segment of ``skeletal.LENGTH_PAIRS`` over a take: (F, pairs) bool measured end to end,
    (F, pairs) its length (NaN where not), (pairs,) the take's median length (NaN: never measured)
    and (pairs,) its robust spread (1.4826 x the median absolute deviation, at least 1e-6 mm)."""
    a_, b_ = LENGTH_PAIRS[:, 0], LENGTH_PAIRS[:, 1]
    both = measured[:, a_] & measured[:, b_]
    length = np.where(both, np.linalg.norm(p[:, a_] - p[:, b_], axis=-1), np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)          # a segment never measured: NaN
        med = np.nanmedian(length, axis=0)
        sd = np.maximum(1.4826 * np.nanmedian(np.abs(length - med), axis=0), 1e-6)
    return both, length, med, sd


def excursions(p: np.ndarray, measured: np.ndarray, fh: np.ndarray, fj: np.ndarray, bh: np.ndarray,
               bj: np.ndarray, max_frames: int = 12, sigmas: float = 1.5, take_ends: bool = True) -> np.ndarray:
    """(F, 15) bool: the spans both passes took as real motion although they are one excursion: the
    forward pass took a jump into it (``fj``, after holding back ``fh``) and the backward pass took
    one out of it (``bj`` after ``bh``), at most ``max_frames`` apart, and one of the joint's
    segments is off its take length (median) by more than ``sigmas`` robust spreads on average
    over the span. A glitch longer than the causal test holds back is a jump in and a jump out
    with the bones broken in between; a real move that goes out and comes back keeps its bones.
    ``take_ends``: a forward jump whose earlier samples the backward pass held back all the way to
    the joint's first frame is the return from a glitch the take began on, not a jump into an
    excursion (and a backward jump whose later samples the forward pass held to the last frame);
    it is not paired (docs/joint_limits.md, "The bake, session 7")."""
    a_, b_ = LENGTH_PAIRS[:, 0], LENGTH_PAIRS[:, 1]
    _both, length, med, sd = take_lengths(p, measured)
    dev = np.abs(length - med) / sd
    out = np.zeros(measured.shape, bool)
    F, J = measured.shape
    for j in range(J):
        segs = np.flatnonzero((a_ == j) | (b_ == j))
        jf = np.flatnonzero(fj[:, j])
        jb = np.flatnonzero(bj[:, j])
        if not len(jf) or not len(jb):
            continue
        seen = np.flatnonzero(measured[:, j])
        first, last = (seen[0], seen[-1]) if len(seen) else (0, F - 1)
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
            if take_ends and ((a > first and bh[first:a, j][measured[first:a, j]].all())
                              or (b < last and fh[b + 1:last + 1, j][measured[b + 1:last + 1, j]].all())):
                continue   # a jump out of a glitch the take began (ended) on, which the other pass held
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                m = np.nanmean(dev[a:b + 1][:, segs], axis=0) if len(segs) else np.array([np.nan])
            if np.isfinite(m).any() and np.nanmax(m) > sigmas:
                out[a:b + 1, j] = True
    return out & measured


_MEDIAN_NORM_TO_SIGMA = 1.5382   # median length of a 3-D standard normal vector (chi, 3 dof)


def _local_scale(size: np.ndarray, valid: np.ndarray, frames: int) -> np.ndarray:
    """(F,) a joint's one-sample residual scale as a Gaussian sigma: the running median over
    ``frames`` of the residual sizes, never under the take's median (fast motion raises it where
    it happens; a quiet stretch does not make a glitch out of the noise elsewhere)."""
    from numpy.lib.stride_tricks import sliding_window_view

    v = np.where(valid, size, np.nan)
    half = int(frames) // 2
    windows = sliding_window_view(np.pad(v, half, constant_values=np.nan), 2 * half + 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        local = np.nanmedian(windows, axis=-1)
        whole = np.nanmedian(v)
    return np.maximum(np.where(np.isfinite(local), local, whole), whole) / _MEDIAN_NORM_TO_SIGMA


def span_glitches(p: np.ndarray, measured: np.ndarray, usable: np.ndarray, sigmas: float = 8.0,
                  travel_ratio: float = 2.0, max_frames: int = 6, context: int = 5, bone_sigmas: float = 1.0,
                  min_mm: float = 100.0, edge: float = 0.7, scale_frames: int = 31,
                  passes: int = 2) -> np.ndarray:
    """(F, 15) bool: spans of 1 to ``max_frames`` samples of one joint that sit off the motion around
    them by one constant offset: the shape of a tracker glitch, found with both of its ends in view.
    No jump is needed (a glitch smaller than the causal gate is taken as motion and leaves no jump
    to pair, ``excursions``), nor a broken bone (a glitch can keep a bone's length by chance).

    For each span a quadratic in time through the nearest ``context`` usable samples on each side
    (at most ``context + max_frames`` frames away) predicts it; ``d``, the mean of the measured
    samples minus the prediction, is the span's offset. Its evidence is ``sqrt(n) |d| / s`` (a
    constant offset's likelihood ratio in white noise), ``s`` the joint's one-sample residual scale
    (``_local_scale`` over ``scale_frames``). A span past ``sigmas`` is a glitch when also:

    * ``|d|`` is at least ``min_mm`` and more than ``travel_ratio`` times the joint's travel over
      the span: the path the prediction takes from the frame before the span to the frame after
      it, or the joint's speed on either side (a line through each side's context) times the
      span's steps, the larger. A quadratic misses a fast limb by a good part of its travel (a
      kick's hand: 100-150 mm a frame), never by twice it, while a glitch on a slow or still joint
      is off by far more than the joint moved. The speed counts where the gate held back a fast
      stretch next to the span (a walking foot, CMU 131_01): the quadratic then spans a wide gap
      and misses the turn the foot takes in it;
    * the offset is a step (``n`` >= 2): the residual along ``d`` at the span's first and last
      samples is more than ``edge`` times its mean, where a smooth miss is small at the span's
      ends and largest inside;
    * with ``d`` taken off, the joint's segments are within ``bone_sigmas`` robust spreads of their
      take lengths (medians) on average over the span: the corrected joint fits the body.

    The strongest span of a joint is taken first, spans overlapping it dropped; ``passes`` rounds,
    each predicting without the spans found."""
    F, J = measured.shape
    out = np.zeros((F, J), bool)
    if F < 2 * context + 1:
        return out
    a_, b_ = LENGTH_PAIRS[:, 0], LENGTH_PAIRS[:, 1]
    both, length, med, sd = take_lengths(p, measured)
    x = np.where(measured[..., None], p, 0.0)
    reach = int(context) + int(max_frames)
    k = np.arange(context)

    def quadratic(u):
        return np.stack([np.ones_like(u), u, u * u], axis=-1)

    for _ in range(int(passes)):
        ok = usable & measured & ~out
        cands = []   # (score, joint, start, n) of the spans that pass every test
        for j in range(J):
            use = np.flatnonzero(ok[:, j])
            if len(use) < 2 * context:
                continue
            scale = None
            segs = np.flatnonzero((a_ == j) | (b_ == j))
            other = np.where(a_[segs] == j, b_[segs], a_[segs])
            for n in range(1, int(max_frames) + 1):
                starts = np.arange(0, F - n + 1)
                ends = starts + n - 1
                lo = np.searchsorted(use, starts)                       # first usable >= start
                hi = np.searchsorted(use, ends, side="right")          # first usable > end
                idx = np.concatenate([lo[:, None] - context + k[None], hi[:, None] + k[None]], axis=1)
                inrange = (idx >= 0) & (idx < len(use))
                fr = use[np.clip(idx, 0, len(use) - 1)]                 # (S, 2c) context frames
                centre = (starts + ends) / 2.0
                half = context + n / 2.0
                w = (inrange & (np.abs(fr - centre[:, None]) <= reach)).astype(float)
                X = quadratic((fr - centre[:, None]) / half)            # (S, 2c, 3)
                A = np.einsum("sc,sca,scb->sab", w, X, X) + 1e-9 * np.eye(3)
                beta = np.linalg.solve(A, np.einsum("sc,sca,scd->sad", w, X, x[fr, j]))
                span = starts[:, None] + np.arange(n)[None]
                pred = np.einsum("sna,sad->snd", quadratic((span - centre[:, None]) / half), beta)
                out_by_one = np.stack([span[:, 0] - 1, span[:, -1] + 1], axis=1)
                pe = np.einsum("sna,sad->snd", quadratic((out_by_one - centre[:, None]) / half), beta)
                path = np.concatenate([pe[:, :1], pred, pe[:, 1:]], axis=1)
                travel = np.linalg.norm(np.diff(path, axis=1), axis=-1).sum(axis=1)
                # ... or the joint's speed on either side (a line through each side's context)
                # times the span's steps, where the gate held back the fast stretch around
                # the span and the quadratic over the wide gap misses a turn
                speed = 0.0
                for side in (slice(0, context), slice(context, 2 * context)):
                    ws, ts = w[:, side], fr[:, side].astype(float)
                    tm = (ws * ts).sum(axis=1, keepdims=True) / np.maximum(ws.sum(axis=1, keepdims=True), 1)
                    ys = x[fr[:, side], j]
                    ym = np.einsum("sc,scd->sd", ws, ys) / np.maximum(ws.sum(axis=1), 1)[:, None]
                    slope = np.einsum("sc,scd->sd", ws * (ts - tm), ys - ym[:, None]) / np.maximum(
                        (ws * (ts - tm) ** 2).sum(axis=1), 1e-9)[:, None]
                    speed = speed + 0.5 * np.linalg.norm(slope, axis=-1)
                travel = np.maximum(travel, speed * (n + 1))
                valid = (measured[span, j].all(axis=1) & ((w[:, :context] > 0).sum(axis=1) >= 2)
                         & ((w[:, context:] > 0).sum(axis=1) >= 2))
                res = x[span, j] - pred                                  # (S, n, 3)
                d = res.mean(axis=1)
                size = np.linalg.norm(d, axis=-1)
                if n == 1:
                    if not valid.any():
                        break
                    scale = _local_scale(size, valid, scale_frames)
                    if not scale.min() > 0:
                        break
                score = np.sqrt(n) * size / scale[np.minimum(starts + n // 2, F - 1)]
                keep = valid & (score > sigmas) & (size >= min_mm) & (size > travel_ratio * travel)
                if not keep.any():
                    continue
                si = np.flatnonzero(keep)
                off, r = d[si], res[si]
                if n >= 2:   # a step: the residual along d as large at the span's ends as inside it
                    along = np.einsum("snd,sd->sn", r, off / np.maximum(np.linalg.norm(off, axis=-1, keepdims=True), 1e-9))
                    stepped = np.minimum(along[:, 0], along[:, -1]) > edge * along.mean(axis=1)
                    si, off = si[stepped], off[stepped]
                rows = span[si]                                          # (S', n)
                fixed = np.linalg.norm((x[rows, j] - off[:, None])[:, :, None] - x[rows][:, :, other], axis=-1)
                seen = both[rows][:, :, segs] & np.isfinite(med[segs])
                dev = np.where(seen, np.abs(fixed - med[segs]) / sd[segs], 0.0).sum(axis=(1, 2))
                count = seen.sum(axis=(1, 2))
                fits = (count > 0) & (dev <= bone_sigmas * np.maximum(count, 1))
                cands += [(float(score[i]), j, int(starts[i]), n) for i in si[fits]]
        cands.sort(key=lambda c: -c[0])
        taken = np.zeros((F, J), bool)
        for _score, j, a, n in cands:
            if not taken[a:a + n, j].any():
                taken[a:a + n, j] = True
        if not taken.any():
            break
        out |= taken
    return out & measured


# Each span's ends from a line over 0.7 periods of the cut-off (7 frames at 3 Hz and 30 fps, 14 for
# the trunk) instead of filtfilt's odd extension about the end sample, which left the first and
# last frames their raw noise (they were most clips' largest bake errors at 2x the noise). Chosen
# on Bandai (0.5 / 0.7 / 1 periods: p99.9 after the solver 0.242 / 0.253 / 0.273 of raw at 1x,
# 0.426 / 0.383 / 0.385 at 2x; the odd extension 0.245 / 0.411), held out on CMU: 0.311 -> 0.298,
# 0.359 -> 0.351, 0.445 -> 0.433 at 1x / 1.5x / 2x, bone direction 0.576 -> 0.575 ... 0.571 -> 0.570.
EDGE_PERIODS = 0.7


# Sweeps of the projection onto the take's segment lengths (see the module docstring, 4.): enough
# for the Jacobi sweeps to converge, where the live filter's 3 a frame must stay cheap.
LENGTH_PASSES = 30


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
                 edge_periods: float = EDGE_PERIODS, length_passes: int = LENGTH_PASSES, span_sigmas: float = 8.0,
                 span_travel: float = 2.0, mirror_start: bool = False) -> None:
        if not span_sigmas >= 0 or not span_travel >= 0:
            raise ValueError(f"skeletal_zero_phase: span_sigmas and span_travel must be >= 0, got {span_sigmas}, "
                             f"{span_travel}")
        self.span_sigmas, self.span_travel = float(span_sigmas), float(span_travel)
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
        # The glitch test keeps the live filter's slow start of each joint's scale: learned from
        # its first samples (the live default), the bake+solve p99.9/raw went 0.207 / 0.318 / 0.341
        # -> 0.198 / 0.306 / 0.343 at 1x / 1.5x / 2x (a 6 m walk at 2x, 200 -> 221 mm): not kept,
        # the 2x figure being the one nearest its bar.
        # Nor the live filter's young-joint mirror rules (mirror_start, off): the pass the other
        # way knows the bones the young track does not. On the open tracker's noise (tune-wide,
        # monocular) bake+solve p99.9 357 -> 320 mm; on the noise model 0.314 -> 0.315 at 1.5x
        # (docs/joint_limits.md, "The bake, session 7").
        self.glitch_params = dict(accel_mm_s2=accel_mm_s2, scale_start=False, mirror_start=bool(mirror_start))
        SkeletalFilter(**self.glitch_params)  # validate now, not on the first track

    def outliers(self, time_s, positions_mm, confidence) -> np.ndarray:
        """(F, 15) bool: measured samples held back by the forward or the backward glitch test, the
        spans between a pair of their jumps (``excursions``) and glitches by shape (``span_glitches``)."""
        t, p, c = check_track_arrays(time_s, positions_mm, confidence)
        forward, fj = held_back_mask(t, p, c, with_jumps=True, **self.glitch_params)
        backward, bj = held_back_mask(t, p, c, reverse=True, with_jumps=True, **self.glitch_params)
        m = measured_mask(p, c)
        flagged = (forward | backward | excursions(p, m, forward, fj, backward, bj)) & m
        if self.span_sigmas > 0:
            flagged |= span_glitches(p, m, ~flagged, self.span_sigmas, self.span_travel)
        return flagged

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
    both, _length, take, _sd = take_lengths(out, measured)
    use = both & np.isfinite(take)[None]
    if not use.any():
        return out
    x = np.where(measured[..., None], out, 0.0)
    x = onto_lengths(x, np.nan_to_num(take)[None], use, length_projection(use), passes)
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

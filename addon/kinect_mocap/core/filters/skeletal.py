"""``skeletal``: the default live filter. It uses what a per-coordinate filter cannot know.

* **Joints move with bounded acceleration.** Each joint coordinate has a constant-velocity Kalman
  predictor (white-acceleration process noise, larger for the limbs' ends than for the trunk) on the
  frame's actual time step. A measurement farther from its prediction than the gate is *held
  back*: not used. The gate is ``gate_sigma`` robust scales (the depth axis counted at 1 /
  ``depth_factor``) and at least ``min_jump_mm``. Each joint's scale is a running mean of its
  normalised innovation's length, fed only with accepted innovations each clipped at 3 scales: an
  RMS scale grows with every glitch that slips through and with the larger noise of a far performer
  until 150-400 mm glitches fit inside the gate; the robust scale follows the noise, not the jumps.
  A jump past ``bone_gate_sigma`` scales (and ``min_jump_mm``) but inside the gate is held back too
  when it breaks a bone: far away a glitch can hide in the noise, not from the bone lengths.
  So is one whose squared innovation (in scales) plus its segments' squared length residuals
  beyond their expectation (in robust sigmas) pass 1.3x the squared gate: at twice the noise a
  150-250 mm glitch fits inside the gate and inside each bone's tolerance, but not inside all of
  them at once. A broken segment is evidence against its more surprising end only (the larger
  innovation): a glitching elbow breaks the upper arm, which is no reason to doubt the shoulder.
  No joint's scale is below the body's: a running mean of the median, over the joints whose
  velocity is known, of every innovation, accepted or not, this frame's included before they are
  judged (at a far performer's first settled frame the prior held back nearly every joint and
  they coasted up to 400 mm off). A glitch moves one joint of fifteen,
  never that median; a far or noisy performer moves them all. (Fed only with what it accepted, a
  joint's own scale could not learn a noise level the gate at its start value held back: at twice
  the documented noise most samples were held and coasted hundreds of mm off.) While a joint's
  velocity is unknown (its first frames after a (re)start) nothing is held back: a big innovation
  there is the motion the model does not know yet. A joint's first settled innovations are
  averaged plainly into its scale (weight 1 / (n + 2), as the body's), not at 0.05 from the prior:
  a far performer's scale otherwise took 20+ frames to learn its noise (``scale_start``). It
  starts from the noise its depth predicts (the documented noise model's growth with distance, half
  per metre beyond 2.5 m), not from ``noise_mm`` (``depth_prior``).
* **A jump the next frames do not confirm is a glitch.** A held-back jump is taken as a real move
  once it persists: on its ``confirm_frames + 1``-th frame if it kept the joint's bones well inside
  their tolerance (within half of it) on every frame held, one frame later if it kept them within
  it (or if a neighbour jumped with it: the whole body moving), otherwise after
  ``max_reject_frames`` frames or ``max_hold_s`` seconds; at once if it mends bones that the
  joint's own track breaks (a track begun on a glitch: the track was wrong, not the sample). Before
  a joint's bones are known (its first 8 frames) the held jump and the track it leaves are compared
  by their segments' misfit to their mirror images: the jump is taken at once if it fits them
  better, held as if it broke a bone if it fits them worse (by one noise variance; these young-joint
  rules and the mirror-mean move below are ``mirror_start``, on). Taking
  it restarts the joint at the new place (velocity from the held samples) and keeps the track it
  left alive for a few frames: when the measurement comes back to that track, the jump was a glitch
  after all and the joint resumes it. That track is carried like a held joint, and a second jump
  taken meanwhile keeps it (two glitches in a row; ``keep_left_track``). The gate widens in proportion for frame steps longer than
  NiTE's 1/30 s (recordings with irregular steps), and a joint unseen for ``gap_reset_s`` restarts
  where it reappears instead of being extrapolated across the gap.
* **Bone lengths are constant, and a body is left-right symmetric.** Every bone's length (and its
  spread) is a running median of the accepted measurements; a limb or trunk segment measured unlike
  its mirror image in the same frame (beyond both ends' noise, ``bone_floor_mm`` and 5 % of its
  length) counts as broken too, which needs no history: it also holds in the first frames. A
  held-back joint is carried along by its accepted neighbours (the mean of their motion this
  frame); with none, it coasts on a velocity halved every frame held. A glitch is an offset that
  moves with the body, so from its second held frame the estimate also follows the held samples at
  its first held frame's offset from them, weighted k / (k + 1) after k frames against that guess,
  whose error grows with the hold (``follow_held``; docs/joint_limits.md, session 7).
* **NiTE's confidence.** An inferred joint (confidence below 1) is trusted less: its measurement
  noise and gate are divided by the confidence.
* **Segments keep their lengths.** The cleaned measurements (accepted ones as measured, held-back
  ones replaced by the carried estimate) are moved onto the fitted lengths: ``length_passes`` (3)
  Jacobi sweeps, each moving both ends of every segment measured end to end by half its length
  error along it, a joint's moves averaged over its segments. Noise along a segment is gone before
  the smoothing. A length is used once its samples outnumber twice ``max_reject_frames``, so a
  track that began on a glitch is not pulled back onto it. Until then, a segment and its mirror
  image, neither trusted yet, are moved toward the mean of their two lengths. Measured at 1x / 1.5x / 2x the
  documented noise over the 19 DEV clips (``python -m kinect_mocap.validation.limits_tables``):
  p99.9/raw 0.494 / 0.566 / 0.637 -> 0.473 / 0.533 / 0.600, direction/raw 0.76 / 0.77 / 0.78 ->
  0.72 / 0.73 / 0.74, lag 0.60 / 0.68 / 0.76 -> 0.61 / 0.68 / 0.71 frames (one sweep instead of
  three, chosen on Bandai: 0.474 / 0.535 / 0.606); on the real Kinect recordings jitter 0.66 ->
  0.62 of raw, bone-length spread 0.98 -> 0.59. Three sweeps cost about 0.15 ms a frame.
* The result is smoothed by the One Euro filter (3 Hz, beta 0.01 mm/s), which does the jitter.

Everything is vectorised over the 15 joints; a frame is a few dozen numpy operations on (15, 3)
arrays. ``held_back`` is the mask of the joints whose measurement the last frame did not use,
``jumped`` of those whose held-back jump it took as a real move (restarting there).
"""
from __future__ import annotations

import numpy as np

from ..joints import (BONES, HEAD, JOINT_COUNT, L_ELBOW, L_FOOT, L_HAND, L_HIP, L_KNEE, L_SHOULDER,
                      MIRROR_JOINT, NECK, R_ELBOW, R_FOOT, R_HAND, R_HIP, R_KNEE, R_SHOULDER, TORSO)
from .base import HoldLast, JointFilter, check_frame, measured_mask
from .one_euro import OneEuroFilter

# Segments whose length does not change: the bone tree's joint-to-joint bones plus the trunk's
# rigid cross pairs (shoulder to shoulder, hip to hip, torso to each hip and shoulder).
LENGTH_PAIRS: np.ndarray = np.array(
    [(b.head, b.tail) for b in BONES if b.head >= 0 and b.tail >= 0]
    + [(L_SHOULDER, R_SHOULDER), (L_HIP, R_HIP), (TORSO, L_HIP), (TORSO, R_HIP),
       (TORSO, L_SHOULDER), (TORSO, R_SHOULDER)], dtype=np.int64)

def _mirror_pairs() -> np.ndarray:
    """(k, 2) indices into LENGTH_PAIRS of each segment and its left-right mirror image."""
    index = {frozenset(map(int, p)): i for i, p in enumerate(LENGTH_PAIRS)}
    out = []
    for i, (a, b) in enumerate(LENGTH_PAIRS):
        j = index.get(frozenset((MIRROR_JOINT[a], MIRROR_JOINT[b])))
        if j is not None and j != i:
            out.append((i, j))
    return np.array(out, dtype=np.int64)


MIRROR_PAIRS: np.ndarray = _mirror_pairs()

# (pairs, 15) incidence of LENGTH_PAIRS: +1 at a segment's first end, -1 at its second, so that
# SIGNED_ENDS @ x is every segment's vector.
SIGNED_ENDS = np.zeros((len(LENGTH_PAIRS), JOINT_COUNT))
SIGNED_ENDS[np.arange(len(LENGTH_PAIRS)), LENGTH_PAIRS[:, 0]] = 1.0
SIGNED_ENDS[np.arange(len(LENGTH_PAIRS)), LENGTH_PAIRS[:, 1]] = -1.0


def length_projection(use: np.ndarray) -> np.ndarray:
    """(..., 15, pairs) for ``use`` (..., pairs) bool: a joint's share of each used segment's length
    correction, half of it, averaged over the joint's used segments."""
    ends = SIGNED_ENDS * use[..., :, None]
    share = 0.5 / np.maximum(np.abs(ends).sum(axis=-2), 1.0)
    return np.swapaxes(ends * share[..., None, :], -1, -2)


def onto_lengths(x: np.ndarray, target: np.ndarray, use: np.ndarray, move: np.ndarray,
                 passes: int) -> np.ndarray:
    """(..., 15, 3): ``x`` with every used segment moved toward its ``target`` length (mm), each end by
    half the difference along the segment and a joint's moves averaged (``move``, from
    ``length_projection(use)``): ``passes`` Jacobi sweeps of the projection onto constant lengths.
    One frame live, a whole take at once offline: the same sweeps."""
    for _ in range(int(passes)):
        diff = SIGNED_ENDS @ x
        length = np.sqrt((diff * diff) @ _ONES3)
        stretch = np.where(use, target / np.maximum(length, 1e-6) - 1.0, 0.0)
        x = x + move @ (diff * stretch[..., None])
    return x
# The documented noise model's depth dependence (validation/noise.py, after the Kinect v1's): every
# noise sigma grows by half per metre beyond 2.5 m, within the sensor's 0.8-4.5 m range.
_DEPTH_NOISE_PER_M, _DEPTH_REF_MM, _DEPTH_RANGE_MM = 0.5, 2500.0, (800.0, 4500.0)


def depth_noise_gain(depth_mm: np.ndarray) -> np.ndarray:
    """(...,) the factor on the reference distance's noise at ``depth_mm``."""
    z = np.clip(np.asarray(depth_mm, float), *_DEPTH_RANGE_MM)
    return np.maximum(0.25, 1.0 + _DEPTH_NOISE_PER_M * (z - _DEPTH_REF_MM) / 1000.0)


_SYMMETRY_SLACK = 0.05        # a body's left and right segments may differ by this share of length

# How freely each joint accelerates, relative to the trunk: hands and feet most.
MOBILITY = np.ones(JOINT_COUNT)
MOBILITY[[L_HAND, R_HAND, L_FOOT, R_FOOT]] = 6.0
MOBILITY[[L_ELBOW, R_ELBOW, L_KNEE, R_KNEE]] = 3.0
MOBILITY[[HEAD, NECK, L_SHOULDER, R_SHOULDER]] = 1.5

_MIN_LENGTH_SAMPLES = 8      # a bone's length is not used as evidence before this many samples
_LENGTH_REFRESH = 8          # frames between refreshes of the running medians
_INNOVATION_MEMORY = 0.05    # weight of a new accepted innovation in the running scale
_SCALE_CLIP = 3.0            # an innovation feeds the scale clipped at this many scales
_NORM_TO_SIGMA = 1.5958      # mean length of a 3-D standard normal vector: sqrt(8 / pi)
_MEDIAN_NORM_TO_SIGMA = 1.5382   # its median length (chi, 3 degrees of freedom)
_MIN_SCALE2 = 0.25           # mm^2 added to every squared scale
_ONES3 = np.ones(3)
_NOMINAL_RATE_HZ = 30.0      # NiTE's frame rate: the gate widens for longer steps than this
_FIRM_STRAIN = 0.5           # bones this far into their tolerance keep a jump held a frame longer
_STEADY_CHANGE = 1e-7        # relative covariance change below which the gains are reused
_COAST_FADE = 0.5            # a held-back joint's velocity is halved every frame it is held
_WARM_FRAMES, _WARM_GATE = 2, 3.0   # a (re)started joint's gate is 3x wider for 2 frames
_MAX_SPEED_MM_S = 8000.0     # a jump taken starts at most this fast (a punching hand's peak)
# A jump past the bone gate is doubted when its squared innovation (in scales) plus its bones'
# squared residuals beyond their expectation (in robust sigmas, one per known segment) exceed this
# share of the squared gate: 1.3 is a gate of 1.14 x gate_sigma on the joined evidence (Bandai).
_JOINT_EVIDENCE_GATE = 1.3
# Before a joint's bones are known, a held jump and the track it left are judged by their segments'
# mismatch with their mirror images: the one that fits the mirror better by more than this (in
# variances of the mismatch's noise, summed over the joint's segments) is believed.
_MIRROR_MARGIN = 1.0


class SkeletalFilter(JointFilter):
    # The One Euro stage's speed term measured in units of the noise (see update): on by default.
    noise_adaptive = True
    name = "skeletal"
    causal = True

    def __init__(self, accel_mm_s2: float = 6000.0, noise_mm: float = 15.0, depth_factor: float = 1.5,
                 gate_sigma: float = 4.5, min_jump_mm: float = 110.0, bone_tolerance: float = 3.0,
                 bone_floor_mm: float = 25.0, confirm_frames: int = 1, max_reject_frames: int = 6,
                 gap_reset_s: float = 0.15, max_hold_s: float = 0.25, bone_window: int = 64,
                 mincutoff: float = 3.0, beta: float = 0.01, bone_gate_sigma: float = 3.0,
                 length_passes: int = 3, scale_start: bool = True, mirror_start: bool = True,
                 depth_prior: bool = True, follow_held: bool = True, keep_left_track: bool = True) -> None:
        if not (noise_mm > 0 and depth_factor > 0 and accel_mm_s2 > 0 and gate_sigma > 0
                and min_jump_mm >= 0 and bone_tolerance > 0 and bone_floor_mm >= 0 and gap_reset_s > 0
                and max_hold_s > 0):
            raise ValueError("skeletal: accel_mm_s2, noise_mm, depth_factor, gate_sigma, bone_tolerance and "
                             "gap_reset_s and max_hold_s must be > 0; min_jump_mm and bone_floor_mm >= 0")
        if not 0 < bone_gate_sigma <= gate_sigma:
            raise ValueError(f"skeletal: need 0 < bone_gate_sigma <= gate_sigma, got {bone_gate_sigma}, {gate_sigma}")
        if not 0 <= int(confirm_frames) <= int(max_reject_frames):
            raise ValueError(f"skeletal: need 0 <= confirm_frames <= max_reject_frames, got "
                             f"{confirm_frames}, {max_reject_frames}")
        if int(length_passes) < 0:
            raise ValueError(f"skeletal: length_passes must be >= 0, got {length_passes}")
        self.length_passes = int(length_passes)
        # A joint's first settled innovations averaged plainly into its scale (see update).
        self.scale_start = bool(scale_start)
        # Before a joint's bones are known, its segments judged and moved by their mirror images
        # (the young-joint rules, see update and _onto_lengths): on by default.
        self.mirror_start = bool(mirror_start)
        # Session 7 (docs/joint_limits.md): a joint's first scale from its depth; a held joint
        # follows its held samples' motion; the track a jump left is kept like a held joint.
        self.depth_prior = bool(depth_prior)
        self.follow_held = bool(follow_held)
        self.keep_left_track = bool(keep_left_track)
        if int(bone_window) < _MIN_LENGTH_SAMPLES:
            raise ValueError(f"skeletal: bone_window must be at least {_MIN_LENGTH_SAMPLES} frames")
        self.noise_var = (float(noise_mm) * np.array([1.0, 1.0, float(depth_factor)])) ** 2
        self.noise_mm = float(noise_mm)
        # Squared innovations -> (squared jump, squared jump with the depth axis scaled to the others).
        axis_gain2 = np.array([1.0, 1.0, float(depth_factor) ** 2])
        self._jump_weights = np.stack([_ONES3, 1.0 / axis_gain2], axis=1)
        self._mean_axis_gain2 = float(axis_gain2.mean())
        # Spectral density of the white-acceleration model, per joint and axis (mm^2 / s^3).
        self.q = ((float(accel_mm_s2) * MOBILITY) ** 2 / 30.0)[:, None] * np.ones(3)
        self.gate_sigma, self.min_jump = float(gate_sigma), float(min_jump_mm)
        self._bone_gate2 = (float(bone_gate_sigma) / self.gate_sigma) ** 2
        self.bone_tolerance, self.bone_floor = float(bone_tolerance), float(bone_floor_mm)
        self.confirm_frames, self.max_reject = int(confirm_frames), int(max_reject_frames)
        self.gap_reset_s = float(gap_reset_s)
        self.max_hold_s = float(max_hold_s)
        self.bone_window = int(bone_window)
        self._a, self._b = LENGTH_PAIRS[:, 0].copy(), LENGTH_PAIRS[:, 1].copy()
        self._pair_index = np.arange(len(LENGTH_PAIRS))
        self._signed_ends = SIGNED_ENDS
        self._ends = np.abs(self._signed_ends)
        # adjacency[j, k] = 1: j and k are the two ends of a constant-length segment.
        self._adjacency = np.zeros((JOINT_COUNT, JOINT_COUNT))
        self._adjacency[self._a, self._b] = 1.0
        self._adjacency[self._b, self._a] = 1.0
        self._smoother = OneEuroFilter(mincutoff, beta)
        self._beta = float(beta)
        self._hold = HoldLast()
        self.reset()

    def reset(self) -> None:
        n, npairs = JOINT_COUNT, len(LENGTH_PAIRS)
        self._x = np.zeros((n, 3))
        self._v = np.zeros((n, 3))
        self._p00 = np.zeros((n, 3))
        self._p01 = np.zeros((n, 3))
        self._p11 = np.zeros((n, 3))
        self._t = np.zeros(n)
        self._live = np.zeros(n, bool)
        self._warming = np.zeros(n, np.int64)        # frames left with the start-up gate
        self._steady = None          # (step, confidence, k0, k1) once the covariance has converged
        # Robust running scale of each joint's accepted innovations, per axis (mm, ~ one sigma):
        # the gate's unit. Fed only with accepted innovations, each clipped to a few scales, so a
        # glitch that slips through (or the larger noise far from the camera) cannot widen the
        # gate beyond the noise it has actually seen; a real speed-up still raises it within frames.
        self._scale = np.full(n, float(self.noise_mm))
        self._scale_samples = np.zeros(n)    # settled innovations fed to it so far
        # The body's noise level: a running mean of the median, over the tracked joints, of every
        # innovation (accepted or not). A glitch moves one joint of fifteen, never the median; a
        # far or noisy performer moves them all. No joint's scale is below it: fed only with
        # accepted innovations, a joint's own scale could not learn a noise level whose samples the
        # gate, still at the smaller one, held back (the gate then held back most of the noise).
        self._body_scale = float(self.noise_mm)
        self._body_frames = 0
        # The jump being held back: frames so far, when it began, its latest sample, bones broken.
        self._held_frames = np.zeros(n, np.int64)
        self._held_t = np.zeros(n)
        self._held_last = np.zeros((n, 3))
        self._held_last_t = np.zeros(n)
        self._held_broke_bones = np.zeros(n, bool)
        self._held_loose = np.zeros(n, bool)
        self._held_offset = np.zeros((n, 3))
        # The track left behind by the last jump taken, kept alive for max_reject_frames frames.
        self._alt_x = np.zeros((n, 3))
        self._alt_v = np.zeros((n, 3))
        self._alt_frames = np.zeros(n, np.int64)
        # Bone lengths: a ring buffer of accepted samples (samples in it per bone), its median
        # and the tolerance from its robust spread.
        self._lengths = np.full((self.bone_window, npairs), np.nan)
        self._length_n = np.zeros(npairs, np.int64)
        self._length_median = np.full(npairs, np.nan)
        self._length_tolerance = np.full(npairs, np.inf)
        self._trust_lengths(np.zeros(npairs, bool))
        self._frames = 0
        self.held_back = np.zeros(n, bool)
        self.jumped = np.zeros(n, bool)
        self._smoother.reset()
        self._hold.reset()

    @property
    def bone_lengths(self) -> np.ndarray:
        """Fitted length (mm) of each segment in ``LENGTH_PAIRS``, NaN while unknown."""
        return self._length_median.copy()

    # -- bone lengths ----------------------------------------------------------------------------
    def _fit_lengths(self, z: np.ndarray, good: np.ndarray) -> None:
        use = (self._ends @ good) > 1.5                  # both ends accepted this frame
        diff = self._signed_ends @ z
        row = self._frames % self.bone_window
        # One ring-buffer row per frame; a bone not measured in it gets NaN (sorted last below).
        self._length_n += use.astype(np.int64) - np.isfinite(self._lengths[row])
        self._lengths[row] = np.where(use, np.sqrt((diff * diff) @ _ONES3), np.nan)
        if self._frames % _LENGTH_REFRESH == 0 or self._frames < 2 * _MIN_LENGTH_SAMPLES:
            self._refresh_lengths()

    def _refresh_lengths(self) -> None:
        """Median and 1.4826 x median absolute deviation of each bone's samples in the window."""
        count = self._length_n
        if not count.any():
            return
        cols = self._pair_index
        ordered = np.sort(self._lengths, axis=0)       # NaNs (no sample) sort last
        lo, hi = np.maximum(count - 1, 0) // 2, count // 2
        med = 0.5 * (ordered[lo, cols] + ordered[hi, cols])
        dev = np.sort(np.abs(self._lengths - med), axis=0)
        mad = 0.5 * (dev[lo, cols] + dev[hi, cols])
        known = count >= _MIN_LENGTH_SAMPLES
        self._length_median = np.where(known, med, np.nan)
        self._length_tolerance = np.where(
            known, np.maximum(self.bone_tolerance * 1.4826 * mad, self.bone_floor), np.inf)
        # A length is trusted for the projection once a run of glitched samples as long as any
        # jump held back (max_reject_frames) is a minority of its samples: a track that began on
        # a glitch must not be pulled back onto it.
        self._trust_lengths(known & (count > 2 * self.max_reject))

    def _trust_lengths(self, trusted: np.ndarray) -> None:
        self._trusted = trusted
        self._target_length = np.where(trusted, np.nan_to_num(self._length_median), 0.0)
        self._trusted_projection = length_projection(trusted)

    def _blamed_ends(self, blame: np.ndarray) -> np.ndarray:
        """(15, pairs): 1 where the joint is an end of the segment at least as surprising as the
        other by ``blame`` (15,): a segment broken by a glitching neighbour is the neighbour's
        evidence, not this joint's."""
        ba, bb = blame[self._a], blame[self._b]
        ends = np.zeros((JOINT_COUNT, len(LENGTH_PAIRS)))
        ends[self._a, self._pair_index] = ba >= bb
        ends[self._b, self._pair_index] = bb >= ba
        return ends

    def _segments(self, z: np.ndarray, seen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(pairs,) each segment's length end to end in ``z`` (mm), and (pairs,) bool: both ends seen."""
        diff = self._signed_ends @ z
        return np.sqrt((diff * diff) @ _ONES3), (self._ends @ seen) > 1.5

    def _segment_noise2(self) -> np.ndarray:
        """(pairs,) per segment, its two ends' noise variance along an axis (from the gate's scales)."""
        gate_scale = np.maximum(self._scale, self._body_scale)
        return self._ends @ (gate_scale * gate_scale * self._mean_axis_gain2)

    def _length_residuals(self, z: np.ndarray, seen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(pairs,) each segment's length minus its fitted length in robust sigmas (0 where unknown
        or not measured end to end), and (pairs,) bool: known and measured."""
        length, both = self._segments(z, seen)
        known = both & np.isfinite(self._length_median)
        sigma = np.where(known, self._length_tolerance, 1.0) / self.bone_tolerance
        return np.where(known, (length - np.nan_to_num(self._length_median)) / sigma, 0.0), known

    def _bone_strain(self, z: np.ndarray, seen: np.ndarray, blamed=None) -> np.ndarray:
        """(15,) the largest |length - fitted length| / tolerance over the joint's segments measured
        end to end this frame (0 where none is known): above 1 a bone is broken.
        ``blamed``: count a segment only for the ends marked in this (15, pairs) matrix (from
        ``_blamed_ends``); for both ends without it."""
        length, both = self._segments(z, seen)
        with np.errstate(invalid="ignore"):
            strain = np.abs(length - self._length_median) / self._length_tolerance
        strain = np.where(both & np.isfinite(strain), strain, 0.0)
        # A body is left-right symmetric: a segment unlike its mirror image, both measured now,
        # is strained too. This needs no history, so it also holds in the first frames.
        i, j = MIRROR_PAIRS[:, 0], MIRROR_PAIRS[:, 1]
        spread2 = self._segment_noise2()
        tol = self.bone_tolerance * np.sqrt(spread2[i] + spread2[j]) + self.bone_floor \
            + _SYMMETRY_SLACK * np.maximum(length[i], length[j])
        sym = np.where(both[i] & both[j], np.abs(length[i] - length[j]) / tol, 0.0)
        strain[i] = np.maximum(strain[i], sym)            # each segment has one mirror at most
        return ((self._ends.T if blamed is None else blamed) * strain).max(axis=1)

    def _mirror_misfit(self, z: np.ndarray, seen: np.ndarray) -> np.ndarray:
        """(15,) per joint, the sum over its segments of (length - its mirror's length)^2, both measured
        end to end, in units of that difference's noise variance (the four ends' scales)."""
        i, j = MIRROR_PAIRS[:, 0], MIRROR_PAIRS[:, 1]
        length, both = self._segments(z, seen)
        spread2 = self._segment_noise2()
        d2 = np.where(both[i] & both[j], (length[i] - length[j]) ** 2 / (spread2[i] + spread2[j]), 0.0)
        per = np.zeros(len(LENGTH_PAIRS))
        per[i] = d2                                       # each segment has one mirror at most
        return self._ends.T @ per

    def _breaks_bones(self, z: np.ndarray, seen: np.ndarray, blamed=None) -> np.ndarray:
        """(15,) bool: a segment of the joint, measured end to end this frame, is off its fitted
        length (the fit and its tolerance are of measured pairs too, so the noise matches).
        Measurements, not estimates, at the other end: a smoothed neighbour lags a fast limb."""
        length, both = self._segments(z, seen)
        # Comparisons with an unknown (NaN) median are False: no evidence, nothing broken.
        bad = both & (np.abs(length - self._length_median) > self._length_tolerance)
        return ((self._ends.T if blamed is None else blamed) @ bad) > 0.5

    def _onto_lengths(self, x: np.ndarray, seen: np.ndarray) -> np.ndarray:
        """(15, 3): ``x`` with every trusted segment measured end to end moved toward its fitted
        length (``onto_lengths``, ``length_passes`` sweeps). A limb or trunk segment not trusted
        yet, nor its mirror image, both measured: the two toward the mean of their lengths now."""
        if seen.all():
            use, move = self._trusted, self._trusted_projection
        else:
            use = self._trusted & ((self._ends @ seen) > 1.5)
            move = None
        target = self._target_length
        if self.mirror_start and not self._trusted.all():
            # A track's first 12 frames: no length of its own yet, but a body is left-right
            # symmetric, so half of each pair's length difference is noise along the segments
            # (DEV walk-back at 2x: a hand 310 mm off on frame 0, 250 with it). A glitch at one
            # end pulls its mirror a quarter of its length error: the price of not knowing which.
            i, j = MIRROR_PAIRS[:, 0], MIRROR_PAIRS[:, 1]
            length, both = self._segments(x, seen)
            pair = both[i] & both[j] & ~self._trusted[i] & ~self._trusted[j]
            if pair.any():
                mean = 0.5 * (length[i] + length[j])[pair]
                target, use = target.copy(), use.copy()
                target[i[pair]], target[j[pair]] = mean, mean
                use[i[pair]] = use[j[pair]] = True
                move = None
        if not use.any():
            return x
        if move is None:
            move = length_projection(use)
        return onto_lengths(x, target, use, move, self.length_passes)

    # -- one frame -------------------------------------------------------------------------------
    def update(self, t_s, positions_mm, confidence) -> np.ndarray:
        z, c = check_frame(positions_mm, confidence)
        t = float(t_s)
        seen = measured_mask(z, c)
        z = z.copy() if seen.all() else np.where(seen[:, None], z, 0.0)   # never the caller's array
        self._frames += 1

        dt = t - self._t
        restart = seen & (~self._live | (dt > self.gap_reset_s))
        track = seen & self._live & ~restart & (dt > 0)

        if self.depth_prior:
            # A joint seen for the first time starts from the noise its depth predicts, not the
            # reference distance's: a far performer's gate and smoothing are right from frame 2.
            first = restart & ~self._live & (self._scale_samples == 0)
            if first.any():
                prior = self.noise_mm * depth_noise_gain(z[:, 2])
                self._scale = np.where(first, prior, self._scale)
                if self._body_frames == 0:
                    self._body_scale = float(np.median(prior[seen]))
        # Predict, constant velocity.
        d = (dt * track)[:, None]
        x_old, v_old = self._x, self._v
        x_pred = x_old + v_old * d

        trust = np.maximum(c, 0.25)
        r = self.noise_var / (trust * trust)[:, None]
        # Frames further apart than the sensor's 30 Hz leave room for proportionally bigger moves.
        # So do the first frames after a joint (re)starts, its velocity still unknown.
        stretch = np.maximum(1.0, dt * track * _NOMINAL_RATE_HZ) * np.where(self._warming > 0, _WARM_GATE, 1.0)
        widen = stretch / trust
        limit2 = (self.gate_sigma * widen) ** 2          # in robust scales, summed over the axes
        radius2 = (self.min_jump * widen) ** 2           # and never a jump smaller than this, mm
        weights = self._jump_weights

        def outside(diff):
            both = (diff * diff) @ weights
            return (both[:, 1] > limit2 * scale2) & (both[:, 0] > radius2)

        innov = z - x_pred
        both = (innov * innov) @ weights
        settled = track & (self._warming == 0)           # velocity known: its innovation means something
        if settled.sum() > JOINT_COUNT // 2:
            # The body's noise from this frame's innovations too, before they are judged: a median
            # over the joints, which no glitch moves, and at a far performer's first settled frame
            # the prior (noise_mm) would otherwise hold back every joint's noise and motion alike.
            every_sample = np.sqrt(both[settled, 1])
            body = float(np.partition(every_sample, len(every_sample) // 2)[len(every_sample) // 2])
            memory = max(_INNOVATION_MEMORY, 1.0 / (self._body_frames + 2))
            self._body_scale += memory * (body / _MEDIAN_NORM_TO_SIGMA - self._body_scale)
            self._body_frames += 1
        gate_scale = np.maximum(self._scale, self._body_scale)
        scale2 = gate_scale * gate_scale + _MIN_SCALE2    # noise-free input: no zero scale
        suspect = settled & (both[:, 0] > radius2)         # most frames: no jump that big at all
        if suspect.any():
            dist2 = both[:, 1] / scale2
            big = suspect
            suspect = big & (dist2 > limit2)
            # A jump inside the gate but past the bone gate that breaks the joint's bones is
            # doubted too: far from the camera a glitch can hide in the noise, not from the bones.
            # So is one whose innovation and bones together are past the gate: at twice the noise
            # a 150-250 mm glitch is inside both the gate and each bone's tolerance, but a few
            # segments each 2 sigmas off add up. A bone counts for its more surprising end only:
            # a neighbour's glitch breaks it too.
            borderline = big & ~suspect & (dist2 > limit2 * self._bone_gate2)
            if borderline.any():
                res, known = self._length_residuals(z, seen)
                blamed = self._blamed_ends(dist2)
                excess = blamed @ (res * res - known)
                suspect |= borderline & ((dist2 + excess > limit2 * _JOINT_EVIDENCE_GATE)
                                         | self._breaks_bones(z, seen, blamed=blamed))

        alt_live = self._alt_frames > 0
        any_alt = alt_live.any()
        if any_alt:
            alt_pred = self._alt_x + self._alt_v * d
            # Back onto the track a taken jump left: that jump was a glitch; resume the old track.
            back = suspect & alt_live & ~outside(z - alt_pred)
            if back.any():
                b3 = back[:, None]
                x_pred = np.where(b3, alt_pred, x_pred)
                v_old = np.where(b3, self._alt_v, v_old)
                innov = z - x_pred
                both = (innov * innov) @ weights
                suspect = suspect & ~back
            self._alt_frames = np.where(back | ~alt_live, 0, self._alt_frames - 1)

        # Kalman update of the joints inside the gate.
        accept = track & ~suspect
        a3 = accept[:, None]
        every = accept.all()
        steady = self._steady
        step = float(dt[0])
        if (every and steady is not None and abs(step - steady[0]) <= 1e-6 * step
                and np.ptp(dt) <= 1e-6 * step and np.array_equal(steady[1], c)):
            # Same step, same confidences, covariance at its fixed point: the gains are known.
            k0, k1 = steady[2], steady[3]
            x_new, v_new = x_pred + k0 * innov, v_old + k1 * innov
            p00_new, p01_new, p11_new = self._p00, self._p01, self._p11
        else:
            # The white-acceleration covariance growth, then the update.
            qd = self.q * d
            p00 = self._p00 + d * (2.0 * self._p01 + d * self._p11) + qd * d * d / 3.0
            p01 = self._p01 + d * self._p11 + 0.5 * qd * d
            p11 = self._p11 + qd
            k0, k1 = p00 / (p00 + r), p01 / (p00 + r)
            x_new, v_new = x_pred + k0 * innov, v_old + k1 * innov
            p00_new, p01_new, p11_new = (1.0 - k0) * p00, (1.0 - k0) * p01, p11 - k1 * p01
            if every:
                change = np.abs(p00_new - self._p00).max() / p00_new.max() \
                    + np.abs(p11_new - self._p11).max() / p11_new.max()
                self._steady = (step, c.copy(), k0, k1) if change <= _STEADY_CHANGE else None
            else:
                self._steady = None
                np.copyto(x_new, x_old, where=~a3)
                np.copyto(v_new, v_old, where=~a3)
                np.copyto(p00_new, self._p00, where=~a3)
                np.copyto(p01_new, self._p01, where=~a3)
                np.copyto(p11_new, self._p11, where=~a3)

        any_suspect = suspect.any()
        if any_suspect:
            # The jumps outside the gate: consecutive ones are one held-back run. A bone broken on
            # any frame of it counts against it, unless the samples jumped again since (a glitch
            # ending, the joint back where it belongs): then only this frame's bones count.
            continues = suspect & (self._held_frames > 0)
            moved = continues & outside(z - self._held_last)
            held_frames = np.where(continues, self._held_frames, 0)
            strain = self._bone_strain(z, seen, blamed=self._blamed_ends(dist2))
            broke = suspect & (strain > 1.0)
            alone = (self._adjacency @ suspect) < 0.5
            # A joint with a segment whose length is not known yet (its first 8 frames): the
            # mirror images are the only evidence, and at twice the noise their tolerance (the
            # four ends' noise, 300 mm) breaks nothing. Compared, not thresholded: a jump that fits
            # them worse than the track it leaves is held as if it broke a bone; one that fits them
            # better is taken at once below (a track begun on a glitch, the sample returning).
            young = suspect & ((self._ends.T @ ~np.isfinite(self._length_median)) > 0.5) & self.mirror_start
            if young.any():
                mirror_gain = self._mirror_misfit(np.where(suspect[:, None], x_pred, z), seen) \
                    - self._mirror_misfit(z, seen)
                broke |= young & alone & (mirror_gain < -_MIRROR_MARGIN)
                young &= mirror_gain > _MIRROR_MARGIN
            broke_bones = np.where(continues & ~moved, self._held_broke_bones | broke, broke)
            # Taken on its second frame only if every frame kept the bones well inside their
            # tolerance; a jump that strained them is given one frame more to show it is a glitch.
            # Not when a neighbour jumped with it: the whole body moving strains nothing real.
            loose = suspect & alone & (strain > _FIRM_STRAIN)
            loose_bones = np.where(continues & ~moved, self._held_loose | loose, loose)
            lasted = held_frames + 1
            held_for = np.where(held_frames > 0, t - self._held_t, 0.0)
            needed = self.confirm_frames + loose_bones
            confirmed = suspect & (((lasted > needed) & ~broke_bones)
                                   | (lasted > self.max_reject) | (held_for > self.max_hold_s))
            # The jump mends bones that the joint's own track breaks (a track that began on a
            # glitch): the track was wrong, not the sample. Taken at once.
            mends = suspect & ~confirmed & (strain <= _FIRM_STRAIN)
            if mends.any():
                on_track = self._bone_strain(np.where(suspect[:, None], x_pred, z), seen)
                confirmed |= mends & ((on_track > 1.0) | young)
            reject = suspect & ~confirmed
        else:
            confirmed = reject = suspect

        if reject.any():
            r3 = reject[:, None]
            # Its covariance stays where it was: it is carried, not extrapolated, and a joint
            # back at its steady covariance lets the frames after the hold reuse the gains.
            # A held-back joint is carried along by its accepted neighbours, else coasts on its
            # velocity, which fades: a guess must not run away while the measurements are doubted.
            w = self._adjacency * accept[None, :]
            n = w.sum(axis=1, keepdims=True)
            carried = x_old + (w @ (x_new - x_old)) / np.maximum(n, 1.0)
            coast = guess = np.where(n > 0, carried, x_pred)
            if self.follow_held:
                # A glitch is an offset that moves with the body: the held samples' motion is the
                # joint's. From its first held frame (or the samples' next jump) the estimate keeps
                # its offset from them, weighted k / (k + 1) after k frames against the carried
                # guess, whose error grows with the hold while theirs does not (a walking foot held
                # five frames was carried 600 mm off by its knee, CMU walk at 1x).
                same = continues & ~moved
                k = held_frames[:, None].astype(float)
                follow = (k * (z + self._held_offset) + coast) / (k + 1.0)
                coast = np.where(same[:, None], follow, coast)
                self._held_offset = np.where((reject & ~same)[:, None], coast - z, self._held_offset)
            np.copyto(x_new, coast, where=r3)
            np.copyto(v_new, _COAST_FADE * (guess - x_old) / np.maximum(d, 1e-3), where=r3)
            first = reject & (held_frames == 0)
            self._held_t = np.where(first, t, self._held_t)
            self._held_last = np.where(r3, z, self._held_last)
            self._held_last_t = np.where(reject, t, self._held_last_t)
            self._held_frames = np.where(reject, lasted, 0)
            self._held_broke_bones = broke_bones & reject
            self._held_loose = loose_bones & reject
            cleaned = np.where(r3, x_new, z)
        else:
            self._held_frames[:] = 0
            cleaned = z

        if any_alt:
            a3 = alt_live[:, None]
            if self.keep_left_track:
                # The track a jump left is a guess like a held joint's: carried along by the
                # accepted neighbours, else coasting on a fading velocity.
                w = self._adjacency * accept[None, :]
                n = w.sum(axis=1, keepdims=True)
                carried_alt = self._alt_x + (w @ (x_new - x_old)) / np.maximum(n, 1.0)
                self._alt_x = np.where(a3, np.where(n > 0, carried_alt, alt_pred), self._alt_x)
                self._alt_v = np.where(a3, _COAST_FADE * self._alt_v, self._alt_v)
            else:
                self._alt_x = np.where(a3, alt_pred, self._alt_x)
        # Restarts: first sight, back after a gap, or a jump taken (velocity from its samples).
        fresh = restart | confirmed
        if fresh.any():
            c3, f3 = confirmed[:, None], fresh[:, None]
            # The jump's own speed: its last two samples, within what a human joint can do.
            step = np.where(confirmed & (held_frames > 0), t - self._held_last_t, 0.0) if any_suspect else np.zeros(JOINT_COUNT)
            moving = (step > 0)[:, None]
            v_jump = np.where(moving, (z - self._held_last) / np.where(step > 0, step, 1.0)[:, None], 0.0)
            speed = np.sqrt((v_jump * v_jump) @ _ONES3)[:, None]
            v_jump *= np.minimum(1.0, _MAX_SPEED_MM_S / np.maximum(speed, 1e-9))
            if confirmed.any():
                # A second jump taken while the first one's left track is alive keeps that track:
                # the track before both (two glitch events in a row), not the first glitch's.
                left = confirmed & (self._alt_frames == 0) if self.keep_left_track else confirmed
                l3 = left[:, None]
                self._alt_x = np.where(l3, x_pred, self._alt_x)
                self._alt_v = np.where(l3, v_old, self._alt_v)
                self._alt_frames = np.where(left, self.max_reject, self._alt_frames)
            np.copyto(x_new, z, where=f3)
            np.copyto(v_new, v_jump, where=f3)
            np.copyto(p00_new, r, where=f3)
            np.copyto(p01_new, 0.0, where=f3)
            np.copyto(p11_new, r * 3600.0, where=f3)   # speed unknown to ~2 noise sigmas per frame
            self._live |= fresh
        self._warming = np.where(restart, _WARM_FRAMES, np.maximum(self._warming - track, 0))
        self._x, self._v = x_new, v_new
        self._p00, self._p01, self._p11 = p00_new, p01_new, p11_new

        # Mean absolute innovation x sqrt(pi/2) is sigma for Gaussian noise; clipping each sample
        # at _SCALE_CLIP scales bounds how fast anything but sustained larger innovations moves it.
        # Each joint's scale: sigma per axis (the depth axis divided by depth_factor) from the
        # running mean of the normalised innovation's length (E|x| = 1.596 sigma for 3-D Gaussian
        # noise), each sample clipped at _SCALE_CLIP scales: only sustained larger innovations
        # (noise or motion) move it, no single jump.
        # Its first settled innovations are averaged plainly (weight 1 / (n + 2), as the body
        # scale's): from the 15 mm prior at 0.05 a far performer's scale took 20+ frames to learn
        # its noise, and meanwhile the One Euro stage, its speed term in units of that scale, followed
        # the noise (DEV walk at 5.5 m, 2x: neck 290 mm off on frame 3). Warm-up innovations (velocity
        # unknown: motion, not noise) keep the slow weight.
        sample = np.sqrt(both[:, 1])
        np.minimum(sample, self._scale * (_SCALE_CLIP * _NORM_TO_SIGMA), out=sample)
        fed = accept & settled
        memory = np.where(fed & self.scale_start,
                          np.maximum(_INNOVATION_MEMORY, 1.0 / (self._scale_samples + 2.0)), _INNOVATION_MEMORY)
        scale = self._scale + memory * (sample / _NORM_TO_SIGMA - self._scale)
        self._scale = scale if accept.all() else np.where(accept, scale, self._scale)
        self._scale_samples += fed
        live = track | fresh
        np.copyto(self._t, t, where=live)
        self.held_back = reject
        self.jumped = confirmed
        self._fit_lengths(z, accept | restart)

        if self.noise_adaptive:
            # The One Euro stage's speed term in units of the measured noise: a noisier sensor (a
            # farther performer) has noisier speeds, which would open the cutoff on noise alone.
            k = float(np.partition(self._scale, JOINT_COUNT // 2)[JOINT_COUNT // 2]) / self.noise_mm   # the median
            self._smoother.beta = self._beta / max(k, 1.0)
        if self.length_passes:
            # The segments' lengths are constant: the noise along them is removed before the One
            # Euro stage (which then smooths what is left), held-back joints' estimates included.
            cleaned = self._onto_lengths(cleaned, seen)
        self._smoother.step(t, cleaned, live)
        return self._hold.apply(self._smoother.estimate, live)

"""``skeletal``: the default live filter. It uses what a per-coordinate filter cannot know.

* **Joints move with bounded acceleration.** Each joint coordinate is a constant-velocity Kalman
  filter (white-acceleration process noise, larger for the limbs' ends than for the trunk), on the
  frame's actual time step. Zero steady-state lag on steady motion, smoothing where it is slow.
* **NiTE's confidence.** An inferred joint (confidence below 1) is trusted less: its measurement
  noise is divided by the confidence.
* **A jump the next frames do not confirm is a glitch.** A measurement far outside the predicted
  innovation (Mahalanobis gate plus a minimum jump in mm) is held back, not used. It is accepted as
  a real move once it persists: on its ``confirm_frames``+1-th frame when it keeps the joint's bone
  lengths, and at the latest after ``max_reject_frames`` frames in any case (the filter then
  restarts the joint at the new place, velocity from the held-back samples).
* **Bone lengths are constant.** Each bone's length (and its spread) is fitted online as a running
  median of the accepted measurements. A held-back jump that stretches every bone of the joint
  (compared with its neighbours' measurements) is a NiTE glitch, one that keeps them is the whole
  limb moving fast.

All of it is vectorised over the 15 joints: a frame costs a few dozen small numpy operations.
"""
from __future__ import annotations

import warnings

import numpy as np

from ..joints import (BONES, HEAD, JOINT_COUNT, L_ELBOW, L_FOOT, L_HAND, L_HIP, L_KNEE, L_SHOULDER,
                      NECK, R_ELBOW, R_FOOT, R_HAND, R_HIP, R_KNEE, R_SHOULDER, TORSO)
from .one_euro import OneEuroFilter
from .base import HoldLast, JointFilter, check_frame, measured_mask

# Segments whose length does not change: the bone tree's joint-to-joint bones plus the trunk's
# rigid cross pairs (shoulder to shoulder, hip to hip, torso to each hip and shoulder).
LENGTH_PAIRS: np.ndarray = np.array(
    [(b.head, b.tail) for b in BONES if b.head >= 0 and b.tail >= 0]
    + [(L_SHOULDER, R_SHOULDER), (L_HIP, R_HIP), (TORSO, L_HIP), (TORSO, R_HIP),
       (TORSO, L_SHOULDER), (TORSO, R_SHOULDER)], dtype=np.int64)

# How freely each joint accelerates, relative to the trunk: hands and feet most, the head least.
MOBILITY = np.ones(JOINT_COUNT)
MOBILITY[[L_HAND, R_HAND, L_FOOT, R_FOOT]] = 6.0
MOBILITY[[L_ELBOW, R_ELBOW, L_KNEE, R_KNEE]] = 3.0
MOBILITY[[HEAD, NECK, L_SHOULDER, R_SHOULDER]] = 1.5


class SkeletalFilter(JointFilter):
    name = "skeletal"
    causal = True

    def __init__(self, noise_mm: float = 15.0, depth_factor: float = 1.5,
                 accel_mm_s2: float = 3000.0, gate_sigma: float = 3.5, min_jump_mm: float = 110.0,
                 bone_tolerance: float = 3.0, bone_floor_mm: float = 25.0, confirm_frames: int = 1,
                 max_reject_frames: int = 6, gap_reset_s: float = 0.5, bone_window: int = 64,
                 smooth: str = 'euro', mincutoff: float = 3.0, beta: float = 0.01) -> None:
        if not (noise_mm > 0 and depth_factor > 0 and accel_mm_s2 > 0 and gate_sigma > 0):
            raise ValueError("skeletal: noise_mm, depth_factor, accel_mm_s2 and gate_sigma must be > 0")
        if not 0 <= int(confirm_frames) <= int(max_reject_frames):
            raise ValueError("skeletal: need 0 <= confirm_frames <= max_reject_frames")
        if int(bone_window) < 8:
            raise ValueError("skeletal: bone_window must be at least 8 frames")
        self.noise_var = (float(noise_mm) * np.array([1.0, 1.0, float(depth_factor)])) ** 2
        # Spectral density of the white-acceleration model, per joint (mm^2 / s^3).
        self.q = ((float(accel_mm_s2) * MOBILITY) ** 2 / 30.0)[:, None] * np.ones(3)
        self.gate_sigma = float(gate_sigma)
        self.min_jump = float(min_jump_mm)
        self.bone_tolerance, self.bone_floor = float(bone_tolerance), float(bone_floor_mm)
        self.confirm_frames, self.max_reject = int(confirm_frames), int(max_reject_frames)
        self.gap_reset_s = float(gap_reset_s)
        self.bone_window = int(bone_window)
        npairs = len(LENGTH_PAIRS)
        # incidence[j, p]: pair p touches joint j.
        self._incidence = np.zeros((JOINT_COUNT, npairs), bool)
        self._incidence[LENGTH_PAIRS[:, 0], np.arange(npairs)] = True
        self._incidence[LENGTH_PAIRS[:, 1], np.arange(npairs)] = True
        # adjacency[j, k]: j and k are the two ends of a constant-length segment.
        self._adjacency = np.zeros((JOINT_COUNT, JOINT_COUNT))
        self._adjacency[LENGTH_PAIRS[:, 0], LENGTH_PAIRS[:, 1]] = 1.0
        self._adjacency[LENGTH_PAIRS[:, 1], LENGTH_PAIRS[:, 0]] = 1.0
        self._hold = HoldLast()
        self.smooth = smooth
        self._smoother = OneEuroFilter(mincutoff, beta)
        self.reset()

    def reset(self) -> None:
        n = JOINT_COUNT
        self._smoother.reset()
        self._x = np.zeros((n, 3))
        self._v = np.zeros((n, 3))
        self._p00 = np.zeros((n, 3))
        self._p01 = np.zeros((n, 3))
        self._p11 = np.zeros((n, 3))
        self._t = np.zeros(n)
        self._live = np.zeros(n, bool)
        self._held_frames = np.zeros(n, np.int64)    # consecutive measurements held back
        self._held_z = np.zeros((n, 3))              # the first one held back, and when
        self._held_t = np.zeros(n)
        # Running mean square of each joint's accepted innovations (mm^2): the gate's scale. It is
        # not fed while a jump is held back, so a glitch cannot widen the gate that catches it.
        self._innov2 = np.full(n, float(self.noise_var.sum()))
        self._held_violated = np.zeros(n, bool)
        self._held_last = np.zeros((n, 3))
        # The track left behind by the last jump taken, kept alive for a few frames.
        self._alt_x = np.zeros((n, 3))
        self._alt_v = np.zeros((n, 3))
        self._alt_frames = np.zeros(n, np.int64)
        npairs = len(LENGTH_PAIRS)
        self._lengths = np.full((self.bone_window, npairs), np.nan)
        self._length_n = np.zeros(npairs, np.int64)
        self._length_cursor = np.zeros(npairs, np.int64)
        self._length_median = np.full(npairs, np.nan)
        self._length_spread = np.full(npairs, np.nan)
        self._frames = 0
        self._hold.reset()

    # -- bone lengths ----------------------------------------------------------------------------
    def _fit_lengths(self, z: np.ndarray, good: np.ndarray) -> None:
        a, b = LENGTH_PAIRS[:, 0], LENGTH_PAIRS[:, 1]
        use = good[a] & good[b]
        if not use.any():
            return
        length = np.sqrt(((z[a] - z[b]) ** 2).sum(axis=1))
        cols = np.flatnonzero(use)
        self._lengths[self._length_cursor[cols] % self.bone_window, cols] = length[cols]
        self._length_cursor[cols] += 1
        self._length_n[cols] += 1
        # A median over a couple of seconds, refreshed every few frames: robust and cheap.
        if self._frames < 16 or self._frames % 8 == 0:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)   # all-NaN columns: unknown yet
                med = np.nanmedian(self._lengths, axis=0)
                spread = 1.4826 * np.nanmedian(np.abs(self._lengths - med), axis=0)
            self._length_median = med
            self._length_spread = spread

    def _keeps_bone_lengths(self, z: np.ndarray, seen: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """(15,) bool: the joint's measurement keeps every segment length known so far (against the
        neighbours' measurements this frame); a joint with nothing known keeps them by default."""
        a, b = LENGTH_PAIRS[:, 0], LENGTH_PAIRS[:, 1]
        # Each end's measurement against the other end's reference (its filtered estimate when its
        # own measurement was accepted, else that measurement): one noisy point rather than two.
        la = np.sqrt(((z[a] - reference[b]) ** 2).sum(axis=1))
        lb = np.sqrt(((z[b] - reference[a]) ** 2).sum(axis=1))
        tol = np.maximum(self.bone_tolerance * self._length_spread, self.bone_floor)
        known = (self._length_n >= 8) & self._live[a] & self._live[b] & np.isfinite(self._length_median)
        with np.errstate(invalid="ignore"):
            bad_a = known & seen[a] & ~(np.abs(la - self._length_median) <= tol)
            bad_b = known & seen[b] & ~(np.abs(lb - self._length_median) <= tol)
        violated = np.zeros(JOINT_COUNT, bool)
        violated[a[bad_a]] = True
        violated[b[bad_b]] = True
        return ~violated

    # -- one frame -------------------------------------------------------------------------------
    def update(self, t_s, positions_mm, confidence) -> np.ndarray:
        z, c = check_frame(positions_mm, confidence)
        t = float(t_s)
        seen = measured_mask(z, c)
        z = np.where(seen[:, None], z, 0.0)
        self._frames += 1

        dt = t - self._t
        restart = seen & (~self._live | (dt > self.gap_reset_s))
        track = seen & self._live & ~restart & (dt > 0)

        # Predict (constant velocity), every tracked joint.
        d = np.where(track, dt, 0.0)[:, None]
        qd = self.q
        x_old = self._x
        x_pred = x_old + self._v * d
        p00 = self._p00 + d * (2.0 * self._p01 + d * self._p11) + qd * d ** 3 / 3.0
        p01 = self._p01 + d * self._p11 + qd * d ** 2 / 2.0
        p11 = self._p11 + qd * d
        alt_pred = self._alt_x + self._alt_v * d

        r = self.noise_var[None, :] / np.maximum(c, 0.25)[:, None] ** 2
        innov = z - x_pred
        jump2 = (innov ** 2).sum(axis=1)
        gate2 = (np.maximum(self.min_jump, self.gate_sigma * np.sqrt(self._innov2)) / np.maximum(c, 0.25)) ** 2
        suspect = track & (jump2 > gate2)

        # The measurement went back to where the joint was before a jump we took: the jump was a
        # glitch after all; resume the old track at once.
        alt_live = self._alt_frames > 0
        back = suspect & alt_live & (((z - alt_pred) ** 2).sum(axis=1) <= gate2)
        if back.any():
            b3 = back[:, None]
            x_pred = np.where(b3, alt_pred, x_pred)
            self._v = np.where(b3, self._alt_v, self._v)
            innov = z - x_pred
            jump2 = (innov ** 2).sum(axis=1)
            suspect &= ~back
        self._alt_frames = np.where(back | ~alt_live, 0, self._alt_frames - 1)

        # Kalman update of the joints whose measurement is within the gate.
        accept = track & ~suspect
        s = p00 + r
        k0 = p00 / s
        k1 = p01 / s
        upd = accept[:, None]
        x_new = np.where(upd, x_pred + k0 * innov, x_old)
        v_new = np.where(upd, self._v + k1 * innov, self._v)

        # A jump outside the gate is a new held-back run unless it continues the one being held.
        cont = (self._held_frames > 0) & (((z - self._held_last) ** 2).sum(axis=1) <= gate2)
        held_frames = np.where(suspect & cont, self._held_frames, 0)
        # It is taken as real once it persists: soon if it kept the bones' lengths on every frame
        # held, late (max_reject_frames) if not.
        reference = np.where(upd, x_new, z)
        violated = suspect & ~self._keeps_bone_lengths(z, seen | accept, reference)
        self._held_violated = np.where(held_frames > 0, self._held_violated | violated, violated)
        persisted = held_frames + 1          # frames this jump has lasted, this one included
        confirmed = suspect & (((persisted > self.confirm_frames) & ~self._held_violated)
                               | (persisted > self.max_reject))
        reject = suspect & ~confirmed
        self._dbg = dict(gate=np.sqrt(gate2), jump=np.sqrt(jump2), suspect=suspect, keeps=~violated,
                         confirmed=confirmed, reject=reject)
        self._p00 = np.where(upd, (1.0 - k0) * p00, np.where(reject[:, None], p00, self._p00))
        self._p01 = np.where(upd, (1.0 - k0) * p01, np.where(reject[:, None], p01, self._p01))
        self._p11 = np.where(upd, p11 - k1 * p01, np.where(reject[:, None], p11, self._p11))

        # A held-back joint is carried along by its accepted neighbours (bones are rigid), or coasts
        # on its own velocity when none of them was accepted this frame.
        if reject.any():
            moved = np.where(upd, x_new - x_old, 0.0)
            w = self._adjacency * accept[None, :]
            n = w.sum(axis=1, keepdims=True)
            carried = x_old + (w @ moved) / np.maximum(n, 1.0)
            coast = np.where(n > 0, carried, x_pred)
            r3 = reject[:, None]
            x_new = np.where(r3, coast, x_new)
            v_new = np.where(r3, (coast - x_old) / np.maximum(d, 1e-3), v_new)

        self._alt_x = np.where(alt_live[:, None], alt_pred, self._alt_x)
        # Restarts: first sight, back after a gap, or a confirmed jump (velocity from its samples).
        fresh = restart | confirmed
        if fresh.any():
            span = np.where(confirmed, t - self._held_t, 0.0)
            moving = (confirmed & (span > 0))[:, None]
            v0 = np.where(moving, (z - self._held_z) / np.where(span > 0, span, 1.0)[:, None], 0.0)
            f3 = fresh[:, None]
            # Keep the track we left, in case this jump turns out to be a glitch that ends.
            c3 = confirmed[:, None]
            self._alt_x = np.where(c3, x_pred, self._alt_x)
            self._alt_v = np.where(c3, self._v, self._alt_v)
            self._alt_frames = np.where(confirmed, self.max_reject, self._alt_frames)
            x_new = np.where(f3, z, x_new)
            v_new = np.where(f3, v0, v_new)
            self._p00 = np.where(f3, r, self._p00)
            self._p01 = np.where(f3, 0.0, self._p01)
            self._p11 = np.where(f3, r * (4.0 * 900.0), self._p11)
            self._live |= fresh
        self._x, self._v = x_new, v_new

        self._innov2 = np.where(accept, 0.95 * self._innov2 + 0.05 * jump2, self._innov2)
        first_held = reject & (held_frames == 0)
        self._held_z[first_held] = z[first_held]
        self._held_t[first_held] = t
        self._held_last = np.where(reject[:, None], z, self._held_last)
        self._held_frames = np.where(reject, held_frames + 1, 0)
        self._t = np.where(track | fresh, t, self._t)
        self._fit_lengths(z, accept | restart)
        live = track | fresh
        if self.smooth == 'none':
            return self._hold.apply(self._x, live)
        src = self._x if self.smooth == 'euro_x' else np.where(reject[:, None], self._x, z)
        return self._smoother.update(t, src, live.astype(float))

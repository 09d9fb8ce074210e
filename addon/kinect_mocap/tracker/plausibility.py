"""Depth mode: joints that cannot be right are sent as not tracked (NaN, confidence 0), not as a far guess.

Causal tests on each frame's 15 joints (sensor mm), nothing from future frames (a live tracker):

* **a limb or the head without depth**: an elbow, hand, knee, foot or the head that the depth image did not
  measure (the surface hidden, off the body, or the whole performer beyond the camera's range) is the model's
  guess, and the model's depth there is its weakest part (on the tune split these were most of the
  joint-frames more than 300 mm off: a far-side arm in profile, a foot at 4.8 m);
* **a bone of impossible length**: a limb joint whose distance from its parent joint is outside
  [1 / BONE_RATIO, BONE_RATIO] times the model's own length of that bone on this frame (a 2D landmark on the
  wrong limb, or a depth sample of another surface); and shoulders or hips squashed to less than 1 / BONE_RATIO
  of the model's width: the far one (by the model's depth) took the near side's surface, in profile;
* **an impossible jump**: a joint further from its last accepted position than JUMP_MARGIN_MM plus its
  speed limit times the time since (limbs MAX_SPEED_MM_S: the rig's fastest joint on the tune split, a kicking
  foot, moved at most 206 mm in 1/30 s, the allowance is 250 mm; the torso's joints TORSO_MAX_SPEED_MM_S). The
  reference is the last *accepted* position, so a lone spike is dropped and the joint comes back as the
  allowance grows with the time since; a reference older than REFERENCE_MAX_AGE_S is dropped;
* **settling**: on a track's first SETTLE_FRAMES frames (the first detection after none: MediaPipe's own
  track starts from its detector's crop) the limbs are not reported (MediaPipe's first frame after a detection is its least accurate: tune clip "kick", frame 0).

The neck, torso, shoulders and hips are never removed by the depth test: a frame keeps its body (detection).

**Off by default** (``tracker.pose.PLAUSIBILITY_GATE = False``): it improves the raw tracker's figures but makes
what the user gets, the tracker's joints through filter + solve, worse (a joint sent as not tracked is a hole the
filter and solver bridge less well than the tracker's own, noisier, estimate). Each rule has a switch (``RULES``:
verdicts count only when on); ``DEFAULT_RULES`` (used when the gate is turned on) are the jump and the settling, the
rules chosen on the tune split. The measurements, per rule, tune and held out: ``docs/open_tracker.md``. No bpy.
"""
from __future__ import annotations

import numpy as np

from ..core import joints as J
from ..core.joints import JOINT_COUNT

MAX_SPEED_MM_S = 6000.0           # limbs
TORSO_MAX_SPEED_MM_S = 3500.0     # head, neck, torso, shoulders, hips (the tune split's truth: at most 94 mm/frame)
SETTLE_FRAMES = 1                 # the first frames of a track: limbs not reported
JUMP_MARGIN_MM = 50.0
REFERENCE_MAX_AGE_S = 0.25
BONE_RATIO = 1.5
WIDTH_TEST = True
# Per-rule switches (the tests run, their verdicts count only when on): "no_depth", "bone", "width" (squashed
# shoulders), "jump", "settling".
DEFAULT_RULES = {"no_depth": False, "bone": False, "width": False, "jump": True, "settling": True}
RULES = dict(DEFAULT_RULES)
LIMB_PARENT = {J.L_ELBOW: J.L_SHOULDER, J.R_ELBOW: J.R_SHOULDER, J.L_HAND: J.L_ELBOW, J.R_HAND: J.R_ELBOW,
               J.L_KNEE: J.L_HIP, J.R_KNEE: J.R_HIP, J.L_FOOT: J.L_KNEE, J.R_FOOT: J.R_KNEE}
LIMB_JOINTS = np.array(sorted(LIMB_PARENT))
_CHILD = np.array(list(LIMB_PARENT))
_PARENT = np.array([LIMB_PARENT[c] for c in _CHILD])
_SPEED = np.full(JOINT_COUNT, TORSO_MAX_SPEED_MM_S)
_SPEED[LIMB_JOINTS] = MAX_SPEED_MM_S
NO_DEPTH_JOINTS = (J.HEAD,) + tuple(int(k) for k in LIMB_JOINTS)
# Shoulders only: the hips are the solver's root (core.solve holds the rest pose's pelvis until the hips are
# seen), so they are never dropped, neither by this test nor by the jump test (tune clip "kick": the default
# bake filter's solve 112 mm with the hips dropped, 38 mm with them kept).
WIDTH_PAIRS = ((J.L_SHOULDER, J.R_SHOULDER),)
KEEP_JOINTS = (J.L_HIP, J.R_HIP)
_KEEP = np.zeros(JOINT_COUNT, bool)
_KEEP[list(KEEP_JOINTS)] = True


def settings() -> dict:
    """The gate's thresholds, for the take header's ``extra``."""
    return {"max_speed_mm_s": MAX_SPEED_MM_S, "torso_max_speed_mm_s": TORSO_MAX_SPEED_MM_S,
            "jump_margin_mm": JUMP_MARGIN_MM, "reference_max_age_s": REFERENCE_MAX_AGE_S, "bone_ratio": BONE_RATIO,
            "width_test": bool(WIDTH_TEST), "settle_frames": int(SETTLE_FRAMES),
            "rules": [k for k, on in RULES.items() if on],
            "no_depth_joints": [J.JOINTS[k] for k in NO_DEPTH_JOINTS]}


class JointGate:
    """The three tests above, with the last accepted position of every joint as its state."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self._last = np.full((JOINT_COUNT, 3), np.nan)
        self._last_t = np.full(JOINT_COUNT, np.nan)
        self._settle = 0

    def check(self, joints_mm: np.ndarray, from_depth: np.ndarray, model_joints_mm: np.ndarray | None,
              t: float, new_track: bool = False) -> dict[str, np.ndarray]:
        """(15, 3) joints, (15,) bool measured in depth, (15, 3) the model's joints (any placement; only bone
        lengths are used; None: no bone test), time in s, whether the model's track starts on this frame (the
        previous frame had no detection) -> {test name: (15,) bool rejected}. Updates the accepted positions
        with the joints that pass every test."""
        if new_track:
            self.reset()
        j = np.asarray(joints_mm, float)
        have = np.isfinite(j).all(1)
        out = {}
        no_depth = np.zeros(JOINT_COUNT, bool)
        nd = np.asarray(NO_DEPTH_JOINTS, dtype=int)
        no_depth[nd] = ~np.asarray(from_depth, bool)[nd]
        out["limb without depth"] = no_depth & have & RULES.get("no_depth", True)
        bone = np.zeros(JOINT_COUNT, bool)
        if model_joints_mm is not None:
            m = np.asarray(model_joints_mm, float)
            length = np.linalg.norm(j[_CHILD] - j[_PARENT], axis=1)
            model = np.linalg.norm(m[_CHILD] - m[_PARENT], axis=1)
            with np.errstate(invalid="ignore", divide="ignore"):
                ratio = length / model
            bone[_CHILD] = np.isfinite(ratio) & ((ratio > BONE_RATIO) | (ratio < 1.0 / BONE_RATIO))
            bone &= bool(RULES.get("bone", True))
            if WIDTH_TEST and RULES.get("width", True):
                for a, b in WIDTH_PAIRS:
                    wm = np.linalg.norm(m[a] - m[b])
                    w = np.linalg.norm(j[a] - j[b])
                    if np.isfinite(w) and wm > 0 and w / wm < 1.0 / BONE_RATIO:
                        # squashed: the far side (by the model) took the near side's surface
                        bone[a if m[a, 2] > m[b, 2] else b] = True
        out["bone length"] = bone & have
        age = t - self._last_t
        fresh = np.isfinite(age) & (age >= 0) & (age <= REFERENCE_MAX_AGE_S)
        if new_track:
            self._settle = SETTLE_FRAMES
        settling = np.zeros(JOINT_COUNT, bool)
        if self._settle > 0 and RULES.get("settling", True):
            settling[LIMB_JOINTS] = True
            self._settle -= 1
        out["settling"] = settling & have
        dist = np.linalg.norm(j - self._last, axis=1)
        allowance = JUMP_MARGIN_MM + _SPEED * np.where(fresh, age, 0.0)
        out["jump"] = have & fresh & (dist > allowance) & ~_KEEP & bool(RULES.get("jump", True))
        rejected = out["limb without depth"] | out["bone length"] | out["jump"] | out["settling"]
        accept = have & ~rejected
        self._last[accept] = j[accept]
        self._last_t[accept] = t
        stale = ~np.isfinite(age) | (age > REFERENCE_MAX_AGE_S)
        self._last_t[stale & ~accept] = np.nan      # too old a reference: the next position is accepted
        self._last[stale & ~accept] = np.nan
        return out

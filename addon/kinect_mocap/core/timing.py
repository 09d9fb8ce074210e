"""Time and frame counts: the one rule every consumer (bake, CLI, panel, demo, exports) follows.

The rule: **a bake resamples the take onto whole scene frames at the scene rate.** The scene rate
is ``--fps`` (the panel's FPS) when given, else the take's rate (:func:`take_rate`). Scene frame
``frame_start + k`` holds the pose at ``k / rate`` seconds after the take's first sample; a frame
between two samples takes the pose interpolated between them (quaternions normalised-lerped along
the shorter arc, the root linearly). So keys lie on whole frames only, the scene range, the BVH's
frame count and every printed count are the same number, ``round(duration * rate) + 1``, and a
take whose samples lie on the rate's frames (every regular take, and UTKinect's irregular steps on
its sensor's 30 Hz clock) keeps every sample exactly.

Bounds, by what the data means (never by a number read from a file): a Kinect-class sensor
delivers 6-120 frames a second and a take is a performance, so

- consecutive samples more than ``MAX_GAP_S`` apart are refused (the stream stopped: split the take);
- a take longer than ``MAX_DURATION_S`` is refused;
- a bake never makes more than ``MAX_SCENE_FRAMES`` scene frames;
- timestamps must increase strictly (backwards or repeated times name the frame).

No bpy.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

MAX_GAP_S = 10.0
MAX_DURATION_S = 2 * 3600.0
MAX_SCENE_FRAMES = 250_000
MAX_RATE_HZ = 1000.0


class TimingError(ValueError):
    """The take's timing breaks a rule above; ``str()`` names the frame and the rule."""


def check_times(time_s, frame_index=None) -> None:
    """Raise ``TimingError`` unless ``time_s`` is finite, strictly increasing, without a gap
    over ``MAX_GAP_S`` and no longer than ``MAX_DURATION_S``. Frames are named by position
    (1-based) and, when given, the source's own frame index."""
    t = np.asarray(time_s, dtype=np.float64)

    def name(i: int) -> str:
        if frame_index is not None and i < len(frame_index):
            return f"frame {i + 1} (source frame index {int(frame_index[i])})"
        return f"frame {i + 1}"

    if not len(t):
        return
    bad = np.flatnonzero(~np.isfinite(t))
    if len(bad):
        raise TimingError(f"{name(int(bad[0]))}: timestamp is not a finite number")
    dt = np.diff(t)
    back = np.flatnonzero(dt <= 0)
    if len(back):
        i = int(back[0]) + 1
        how = "repeats" if dt[i - 1] == 0 else "goes back to"
        raise TimingError(f"{name(i)}: timestamp {how} {t[i]:.6g} s after {t[i - 1]:.6g} s at "
                          f"{name(i - 1)} (timestamps must increase)")
    gaps = np.flatnonzero(dt > MAX_GAP_S)
    if len(gaps):
        i = int(gaps[0]) + 1
        raise TimingError(f"{name(i)}: {dt[i - 1]:.6g} s after the previous frame, more than the "
                          f"{MAX_GAP_S:g} s a take may pause (the stream stopped): split the take there")
    if t[-1] - t[0] > MAX_DURATION_S:
        raise TimingError(f"the take lasts {t[-1] - t[0]:.6g} s, longer than the {MAX_DURATION_S:g} s "
                          f"a take may last")


def measured_rate(time_s) -> float:
    """Median sample rate in Hz (30 when there is no step)."""
    t = np.asarray(time_s, dtype=np.float64)
    dt = np.diff(t)
    dt = dt[dt > 0]
    return float(1.0 / np.median(dt)) if len(dt) else 30.0


def take_rate(time_s, nominal=None) -> float:
    """The take's frame rate: its nominal (sensor) rate when the timestamps agree with it (median
    rate within 5 %: millisecond timestamps make a 30 Hz stream read 30.3 Hz) or when most samples
    lie on its frames (a sensor that delivered every 4th frame); else the measured median rate."""
    t = np.asarray(time_s, dtype=np.float64)
    measured = measured_rate(t)
    try:
        nominal = float(nominal)
    except (TypeError, ValueError):
        nominal = 0.0
    if np.isfinite(nominal) and 0 < nominal <= MAX_RATE_HZ:
        if abs(nominal - measured) <= 0.05 * measured:
            return nominal
        if len(t) > 1:
            frames = (t - t[0]) * nominal
            if np.mean(np.abs(frames - np.round(frames)) <= 0.05) >= 0.9:
                return nominal
    if abs(measured - round(measured)) < 1e-3 * measured:
        return float(round(measured))
    return measured


@dataclass(frozen=True)
class FramePlan:
    fps: float            # scene frames per second
    n_frames: int         # scene frames, frame_start .. frame_start + n_frames - 1
    n_samples: int        # samples in the take
    duration_s: float     # first to last sample
    exact_samples: int    # samples that fall on a whole frame (kept exactly)

    def describe(self) -> str:
        """The one wording for every place that prints the count."""
        return (f"{self.n_frames} frames at {self.fps:g} fps ({self.n_samples} samples over "
                f"{self.duration_s:.2f} s)")


def plan_frames(time_s, fps: float) -> FramePlan:
    """The scene frames a bake of samples at ``time_s`` makes at ``fps`` (see the module rule)."""
    t = np.asarray(time_s, dtype=np.float64)
    fps = float(fps)
    if not (np.isfinite(fps) and 0 < fps <= MAX_RATE_HZ):
        raise TimingError(f"frame rate {fps:g}: expected a rate in (0, {MAX_RATE_HZ:g}] fps")
    if not len(t):
        raise TimingError("no samples to make frames from")
    check_times(t)
    duration = float(t[-1] - t[0])
    n = int(round(duration * fps)) + 1
    if n > MAX_SCENE_FRAMES:
        raise TimingError(f"{duration:.6g} s at {fps:g} fps makes {n} scene frames, more than the "
                          f"{MAX_SCENE_FRAMES} a bake may make (lower the frame rate)")
    f = (t - t[0]) * fps
    exact = int(np.sum(np.abs(f - np.round(f)) <= 1e-3))
    return FramePlan(fps, n, len(t), duration, exact)


def _interp_weights(time_s, plan: FramePlan):
    t = np.asarray(time_s, dtype=np.float64)
    grid = t[0] + np.arange(plan.n_frames, dtype=np.float64) / plan.fps
    hi = np.clip(np.searchsorted(t, grid, side="left"), 1, max(1, len(t) - 1))
    lo = hi - 1
    if len(t) == 1:
        return np.zeros(plan.n_frames, int), np.zeros(plan.n_frames, int), np.zeros(plan.n_frames)
    span = t[hi] - t[lo]
    w = np.clip((grid - t[lo]) / np.where(span > 0, span, 1.0), 0.0, 1.0)
    # A frame within a thousandth of a frame of a sample takes that sample exactly.
    snap = 1e-3 / plan.fps
    w = np.where(np.abs(grid - t[lo]) <= snap, 0.0, np.where(np.abs(t[hi] - grid) <= snap, 1.0, w))
    return lo, hi, w


def resample_quats(quats, time_s, plan: FramePlan) -> np.ndarray:
    """(F, B, 4) unit quaternions at the samples -> (n_frames, B, 4) at the scene frames."""
    q = np.asarray(quats, dtype=np.float64)
    lo, hi, w = _interp_weights(time_s, plan)
    a, b = q[lo], q[hi]
    dots = np.einsum("fbi,fbi->fb", a, b)
    b = np.where(dots[..., None] < 0, -b, b)
    out = a * (1.0 - w)[:, None, None] + b * w[:, None, None]
    norm = np.linalg.norm(out, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(norm > 1e-12, out / norm, a)
    return out


def resample_linear(values, time_s, plan: FramePlan) -> np.ndarray:
    v = np.asarray(values, dtype=np.float64)
    lo, hi, w = _interp_weights(time_s, plan)
    shape = (-1,) + (1,) * (v.ndim - 1)
    return v[lo] * (1.0 - w).reshape(shape) + v[hi] * w.reshape(shape)


def resample_motion(motion, time_s, plan: FramePlan):
    """A ``solve.Motion`` (or anything with ``local_quats``, ``root_location`` and optionally
    ``solved`` / ``armature_space_pelvis`` / ``stretch``) resampled onto the plan's scene frames."""
    lo, hi, w = _interp_weights(time_s, plan)
    changes = {"local_quats": resample_quats(motion.local_quats, time_s, plan),
               "root_location": resample_linear(motion.root_location, time_s, plan)}
    nearest = np.where(w < 0.5, lo, hi)
    if getattr(motion, "solved", None) is not None:
        changes["solved"] = np.asarray(motion.solved)[nearest]
    if getattr(motion, "armature_space_pelvis", None) is not None:
        changes["armature_space_pelvis"] = resample_linear(motion.armature_space_pelvis, time_s, plan)
    if getattr(motion, "stretch", None) is not None:      # the length channels (solve.STRETCH_BOUNDS)
        changes["stretch"] = resample_linear(motion.stretch, time_s, plan)
    try:
        return replace(motion, **changes)
    except TypeError:       # not a dataclass: a plain namespace
        import copy
        out = copy.copy(motion)
        for k, v in changes.items():
            setattr(out, k, v)
        return out

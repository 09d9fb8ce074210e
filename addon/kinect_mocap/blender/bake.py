"""Bake a solved motion onto an armature as an action, F-curve points written in bulk.

Blender 4.4+ uses layered actions: action -> layer -> keyframe strip -> channelbag(slot) -> fcurves;
4.2/4.3 have ``action.fcurves``. ``compat`` tells them (and 4.4/4.5's F-curve groups) apart by feature.
"""
from __future__ import annotations

import math

import bpy
import numpy as np

from ..core import joints
from . import compat

_LINEAR = 1  # the enum index of 'LINEAR' in FCurve keyframe interpolation, for foreach_set


def continuous_quaternions(q: np.ndarray) -> np.ndarray:
    """(F, B, 4) with each bone's sign chosen so consecutive frames lie in the same hemisphere.

    q and -q are the same rotation, but interpolating between them swings through 360 degrees;
    flipping frame t when it points away from frame t-1 (after t-1's own flip) removes that.
    """
    q = np.array(q, dtype=np.float64, copy=True)
    if len(q) < 2:
        return q
    dots = np.einsum("fbi,fbi->fb", q[1:], q[:-1])
    step = np.where(dots < 0.0, -1.0, 1.0)
    sign = np.concatenate([np.ones((1, q.shape[1])), np.cumprod(step, axis=0)], axis=0)
    return q * sign[..., None]


def _bone_path(name: str, prop: str) -> str:
    return f'pose.bones["{bpy.utils.escape_identifier(name)}"].{prop}'


class _Channels:
    """Creates F-curves on whichever action API this Blender has (see compat)."""

    def __init__(self, action, obj):
        self.action = action
        self.channelbag = compat.new_channelbag(action, obj)

    def new(self, data_path: str, index: int, group: str):
        return compat.new_fcurve(self.action, self.channelbag, data_path, index, group)


def _write_curve(fcurve, frames: np.ndarray, values: np.ndarray) -> None:
    n = len(frames)
    points = fcurve.keyframe_points
    points.add(n)
    co = np.empty(2 * n, dtype=np.float32)
    co[0::2] = frames
    co[1::2] = values
    points.foreach_set("co", co)
    # Mocap is sampled data: linear keys neither overshoot nor need handles recomputed per key.
    points.foreach_set("interpolation", np.full(n, _LINEAR, dtype=np.int32))
    fcurve.update()


def _hold_invalid(values: np.ndarray) -> np.ndarray:
    """Replace non-finite samples by the last finite one (the first finite one before any)."""
    values = np.array(values, dtype=np.float64, copy=True)
    bad = ~np.isfinite(values)
    if not bad.any():
        return values
    flat = values.reshape(len(values), -1)
    badf = bad.reshape(len(values), -1)
    for c in np.flatnonzero(badf.any(axis=0)):
        good = np.flatnonzero(~badf[:, c])
        if len(good) == 0:
            flat[:, c] = 0.0
            continue
        idx = np.maximum.accumulate(np.where(~badf[:, c], np.arange(len(flat)), -1))
        idx[idx < 0] = good[0]
        flat[:, c] = flat[idx, c]
    return flat.reshape(values.shape)


def set_scene_timing(scene, fps: float, frame_start: int, frame_end: int) -> None:
    if abs(fps - round(fps)) < 1e-3 * fps:
        fps = float(round(fps))  # 29.9997 Hz from rounded frame times is 30 Hz
    rounded = max(1, int(round(fps)))
    base = rounded / fps if fps > 0 else 1.0
    for k in (2, 4) if fps != rounded else ():   # 7.5 = 15 / 2 exactly, not 8 / 1.0666667 (7.4999996)
        if abs(fps * k - round(fps * k)) < 1e-9:
            rounded, base = int(round(fps * k)), float(k)
            break
    scene.render.fps = rounded
    scene.render.fps_base = base
    scene.frame_start = frame_start
    scene.frame_end = max(frame_start, frame_end)
    scene.frame_set(frame_start)


def length_locations(arm_obj, motion) -> dict | None:
    """{bone index: (F, 3) pose-bone location} for the bones whose length channel
    (``Motion.stretch``, solve.STRETCH_BOUNDS) ever moves their head; None when none does (a rigid
    or a retargeted motion: the user's rig keeps its own proportions)."""
    stretch = getattr(motion, "stretch", None)
    if stretch is None:
        return None
    from .armature import length_axes
    s = _hold_invalid(np.asarray(stretch, dtype=np.float64))
    names = list(motion.bone_names)
    axes = length_axes(arm_obj, names)
    out = {b: s[:, b, None] * axes[b] for b in range(len(names))
           if np.abs(s[:, b]).max(initial=0.0) > 0 and np.abs(axes[b]).max() > 0}
    return out or None


def bake_motion(arm_obj, motion, fps: float, frame_start: int = 1, action_name: str | None = None,
                set_scene: bool = True, progress=None) -> bpy.types.Action:
    """Write ``motion`` (local quaternions per bone, root location, the length channels' locations
    where ``motion.stretch`` has them) into a NEW action on ``arm_obj``.

    Frame ``i`` goes to scene frame ``frame_start + i``: the motion is already resampled onto whole
    frames (``core/timing.py``, the one frame rule). The armature's previous action is left
    untouched in ``bpy.data`` (undo and comparison stay possible). ``progress(fraction)`` is called
    per bone.
    """
    quats = np.asarray(motion.local_quats, dtype=np.float64)
    roots = np.asarray(motion.root_location, dtype=np.float64)
    n_frames = quats.shape[0]
    if n_frames == 0:
        raise ValueError("nothing to bake: the motion has no frames")
    frames = frame_start + np.arange(n_frames, dtype=np.float64)
    quats = continuous_quaternions(_hold_invalid(quats))
    roots = _hold_invalid(roots)
    locations = length_locations(arm_obj, motion)

    if arm_obj.animation_data is None:
        arm_obj.animation_data_create()
    action = bpy.data.actions.new(action_name or f"{arm_obj.name}_mocap")
    action.use_fake_user = True
    arm_obj.animation_data.action = action
    channels = _Channels(action, arm_obj)

    pose_names = {pb.name for pb in arm_obj.pose.bones}
    names = list(motion.bone_names)
    root_bone = getattr(motion, "root_bone", joints.ROOT_BONE)  # a retargeted motion names its own
    for b, name in enumerate(names):
        if name not in pose_names:
            continue
        arm_obj.pose.bones[name].rotation_mode = 'QUATERNION'
        path = _bone_path(name, "rotation_quaternion")
        for c in range(4):
            _write_curve(channels.new(path, c, name), frames, quats[:, b, c])
        if name == root_bone:
            path = _bone_path(name, "location")
            for c in range(3):
                _write_curve(channels.new(path, c, name), frames, roots[:, c])
        elif locations is not None and b in locations:
            path = _bone_path(name, "location")
            for c in range(3):
                _write_curve(channels.new(path, c, name), frames, locations[b][:, c])
        if progress is not None:
            progress((b + 1) / len(names))

    if set_scene:
        set_scene_timing(bpy.context.scene, fps, frame_start, int(math.ceil(frames[-1])))
    return action


def action_fcurves(action, obj=None):
    """The F-curves of an action on either API (the slot the object uses, else every slot's)."""
    return compat.action_fcurves(action, obj)


def build_and_bake(processed, name: str = "KinectMocap", fps: float | None = None,
                   frame_start: int = 1, collection=None, progress=None):
    """Armature fitted to ``processed`` (a pipeline.ProcessedTake) with its motion baked on it.

    Returns (armature object, action). ``fps`` defaults to the take's own frame rate.
    """
    from .armature import build_armature

    from ..core import timing

    rate = float(fps) if fps else processed.fps
    arm_obj = build_armature(processed.fit, name=name, collection=collection)
    # The one frame rule (core/timing.py): resampled onto whole scene frames at the scene rate.
    plan = timing.plan_frames(processed.time_s, rate)
    motion = timing.resample_motion(processed.motion, processed.time_s, plan)
    action = bake_motion(arm_obj, motion, rate, frame_start=frame_start,
                         action_name=f"{name}_{processed.filter_name}", progress=progress)
    action["kinect_mocap_frames"] = plan.describe()
    return arm_obj, action

"""Pose an armature with one solved frame: the live-preview path, so no operators and bulk writes."""
from __future__ import annotations

import numpy as np

from ..core import joints
from .armature import bone_order, length_axes

_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


class PoseApplier:
    """Caches the pose-bone order of one armature so each frame is two foreach_set calls."""

    def __init__(self, obj, bone_names=tuple(b.name for b in joints.BONES)):
        self.obj = obj
        self.bone_names = tuple(bone_names)
        self._order = bone_order(obj, self.bone_names)
        self._root = obj.pose.bones.get(joints.ROOT_BONE)
        self._buffer = np.tile(_IDENTITY, (len(self._order), 1))
        # Per pose bone, the location per metre of its length channel (Motion.stretch); built on
        # the first frame that has one, so a rigid (live) pose costs nothing more.
        self._axes = None

    def apply(self, local_quats, root_location=None, stretch=None) -> None:
        """One pose: local quaternions (B, 4), the root's location (3,), and optionally the
        length channels (B,) of ``Motion.stretch`` (None keeps the bones' locations)."""
        q = np.asarray(local_quats, dtype=np.float64)
        driven = self._order >= 0
        self._buffer[driven] = q[self._order[driven]]
        self._buffer[~driven] = _IDENTITY
        # A non-finite quaternion would poison the depsgraph; keep the previous pose for that bone.
        bad = ~np.isfinite(self._buffer).all(axis=1)
        if bad.any():
            current = np.empty(self._buffer.size, dtype=np.float32)
            self.obj.pose.bones.foreach_get("rotation_quaternion", current)
            self._buffer[bad] = current.reshape(-1, 4)[bad]
        self.obj.pose.bones.foreach_set("rotation_quaternion", self._buffer.astype(np.float32).ravel())
        if stretch is not None:
            self._apply_stretch(np.asarray(stretch, dtype=np.float64))
        if root_location is not None and self._root is not None:
            loc = np.asarray(root_location, dtype=np.float64)
            if np.isfinite(loc).all():
                self._root.location = loc
        self.obj.update_tag()


    def _apply_stretch(self, stretch: np.ndarray) -> None:
        if self._axes is None:
            per_name = length_axes(self.obj, self.bone_names)
            self._axes = np.where((self._order >= 0)[:, None], per_name[np.maximum(self._order, 0)], 0.0)
            self._moves = np.abs(self._axes).max(axis=1) > 0
        if not self._moves.any():
            return
        s = stretch[np.maximum(self._order, 0)]
        s = np.where(np.isfinite(s), s, 0.0)
        loc = np.empty(3 * len(self._order), dtype=np.float32)
        self.obj.pose.bones.foreach_get("location", loc)
        loc = loc.reshape(-1, 3)
        loc[self._moves] = (s[:, None] * self._axes)[self._moves]
        self.obj.pose.bones.foreach_set("location", loc.ravel())


def apply_frame(obj, local_quats, root_location=None, bone_names=None, stretch=None) -> None:
    """One-off version of :class:`PoseApplier` (the capture operator keeps an applier instead)."""
    PoseApplier(obj, bone_names or tuple(b.name for b in joints.BONES)).apply(local_quats, root_location, stretch)


def apply_motion_frame(obj, motion, frame: int) -> None:
    stretch = getattr(motion, "stretch", None)
    apply_frame(obj, motion.local_quats[frame], motion.root_location[frame], motion.bone_names,
                None if stretch is None else stretch[frame])


def reset_pose(obj) -> None:
    n = len(obj.pose.bones)
    obj.pose.bones.foreach_set("rotation_quaternion", np.tile(_IDENTITY, n).astype(np.float32))
    obj.pose.bones.foreach_set("location", np.zeros(3 * n, dtype=np.float32))
    obj.update_tag()


def sample_heads(obj, bone_names, frames) -> np.ndarray:
    """World-space head of each named pose bone at each scene frame, (F, N, 3) metres.

    Evaluates the scene per frame (what an exporter or a renderer sees), so it reads back whatever
    drives the armature: a baked action, an imported BVH, constraints.
    """
    import bpy
    scene = bpy.context.scene
    current = scene.frame_current
    world_of = np.array
    out = np.empty((len(frames), len(bone_names), 3))
    bones = [obj.pose.bones[n] for n in bone_names]
    try:
        for i, frame in enumerate(frames):
            scene.frame_set(int(frame))
            m = world_of(obj.matrix_world)
            heads = np.array([pb.head for pb in bones])
            out[i] = heads @ m[:3, :3].T + m[:3, 3]
    finally:
        scene.frame_set(current)
    return out

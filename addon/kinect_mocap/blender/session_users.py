"""One performer in a live capture: their live pipeline, their capture armature, and the hook that
drives their own character.

Calibration (the skeleton fit, tens of milliseconds) runs on a worker thread so the UI tick stays
short; once calibrated, each tick filters and solves only the newest frames that fit its budget and
poses the armature with the newest.

``make_target_driver`` is the per-user retarget call point: given the performer's fit, their capture
armature and the character chosen for them, it returns an object with ``apply(local_quats, root)``
that poses the character, or None (then the capture armature itself is driven). The default handles
characters with the capture bone tree (their own rest pose); for any other
humanoid rig the retarget module's ``Retargeter`` (``blender/retarget.py``) drives it.
"""
from __future__ import annotations

import threading
import time

import numpy as np

from ..core import pipeline

SOLVE_BUDGET_S = 0.003   # a tick's share for filtering and solving; the rest is posing and drawing


def live_applier(obj):
    """A ``PoseApplier`` for the live path: it writes the root's location with ``foreach_set`` too.
    An RNA assignment (``pose_bone.location = ...``) runs the property's update, whose NC_OBJECT |
    ND_POSE notifier redraws the sidebar: at 30 poses a second, the panel's redraw storm."""
    from .apply import PoseApplier

    class LivePoseApplier(PoseApplier):
        def __init__(self, obj):
            super().__init__(obj)
            n = len(obj.pose.bones)
            self._locations = np.zeros(3 * n, np.float32)
            obj.pose.bones.foreach_get("location", self._locations)
            self._locations = self._locations.reshape(n, 3)
            names = [pb.name for pb in obj.pose.bones]
            self._root_index = names.index(self._root.name) if self._root is not None else None

        def apply(self, local_quats, root_location=None) -> None:
            super().apply(local_quats, None)
            if root_location is None or self._root_index is None:
                return
            loc = np.asarray(root_location, np.float64)
            if np.isfinite(loc).all():
                self._locations[self._root_index] = loc
                self.obj.pose.bones.foreach_set("location", self._locations.ravel())

    return LivePoseApplier(obj)


class _OneFrame:
    """A one-frame motion for ``pipeline.retarget_motion`` on the live path."""

    def __init__(self, local_quats, root_location):
        self.local_quats = local_quats
        self.root_location = root_location


class SameTreeDriver:
    """A character with the capture bone tree but its own rest pose: each frame retargeted onto it."""

    def __init__(self, fit, target):
        from .armature import rest_pose
        self.fit = fit
        self.target = target
        self.rest = rest_pose(target)
        self.applier = live_applier(target)

    def apply(self, local_quats, root_location) -> None:
        moved = pipeline.retarget_motion(self.fit, _OneFrame(local_quats[None], root_location[None]), *self.rest)
        self.applier.apply(moved.local_quats[0], moved.root_location[0])


def default_target_driver(fit, capture_armature, target):
    from ..core import joints
    names = {b.name for b in joints.BONES}
    if target is None or target.type != 'ARMATURE' or not names <= set(target.pose.bones.keys()):
        return None
    return SameTreeDriver(fit, target)


def retarget_target_driver(fit, capture_armature, target):
    """Any humanoid rig: the retarget module's bone map (saved, preset or guessed) drives it."""
    driver = default_target_driver(fit, capture_armature, target)
    if driver is not None or target is None or target.type != 'ARMATURE':
        return driver
    from . import retarget
    obj = retarget.editable(target)
    return retarget.Retargeter(fit, obj, retarget.map_for(obj))


TARGET_DRIVER_FACTORY = retarget_target_driver


def make_target_driver(fit, capture_armature, target):
    return TARGET_DRIVER_FACTORY(fit, capture_armature, target)


def frame_user(frame, user_id: int):
    """(time_s, positions, confidence, floor) of ``user_id`` tracked in ``frame``, or None."""
    u = frame.user(user_id)
    if u is None or not u.tracked:
        return None
    floor = (None, None)
    if frame.floor_point_mm is not None and frame.floor_normal is not None and frame.floor_confidence > 0:
        floor = (frame.floor_point_mm, frame.floor_normal)
    return frame.timestamp_us * 1e-6, np.asarray(u.positions_mm, float), np.asarray(u.confidence, float), floor


class UserDriver:
    """One performer: ``feed(frames)`` on every tick with the frames of the stream since the last."""

    def __init__(self, user_id: int, live: pipeline.LivePipeline):
        self.user_id = user_id
        self.live = live
        self.armature = None
        self.target = None            # the character chosen for this performer (None: none)
        self.applier = None
        self.target_driver = None
        self.target_rest = None       # kept for the follow-one path's same-tree retarget
        self.poses_applied = 0
        self.last_pose = None
        self.last_timestamp_us = None
        self.frames_seen = 0
        self._pending: list = []
        self._leftover: list = []
        self._job: threading.Thread | None = None
        self._job_error: BaseException | None = None
        self._cost_s = 0.002          # running estimate of one filter+solve

    @property
    def calibrated(self) -> bool:
        return self.live.calibrated and self._job is None

    @property
    def calibrating(self) -> bool:
        return self._job is not None

    def waiting_for(self) -> str | None:
        if self.calibrated:
            return None
        return f"{int(100 * self.live.calibration_progress)}%: {self.live.calibration_status}"

    def feed(self, frames) -> "pipeline.LivePose | None":
        """Push this user's frames; the newest pose when one was solved this tick, else None."""
        uid = self.user_id
        # Frames only: their arrays are converted when pushed (a backlog's are mostly skipped).
        mine = [f for f in frames if any(u.user_id == uid and u.tracked for u in f.users)]
        self.frames_seen += len(mine)
        if self._job is not None:
            self._pending.extend(mine)
            del self._pending[:-256]
            if self._job.is_alive():
                return None
            self._job = None
            if self._job_error is not None:
                err, self._job_error = self._job_error, None
                raise err
            mine, self._pending, self._leftover = self._leftover + self._pending, [], []
        if not self.live.calibrated:
            if mine:
                self._start_calibration(mine)
            return None
        if not mine:
            return None
        # A backlog (frames arriving faster than ticks) is skipped but for the newest frames that fit
        # the budget: they are all recorded already, and only the newest pose is shown.
        k = max(1, int(SOLVE_BUDGET_S / max(self._cost_s, 1e-4)))
        pose = None
        for f in mine[-k:]:
            t0 = time.perf_counter()
            t, p, c, _floor = frame_user(f, uid)
            pose = self.live.push(t, p, c) or pose
            self._cost_s = 0.8 * self._cost_s + 0.2 * (time.perf_counter() - t0)
            self.last_timestamp_us = f.timestamp_us
        self.last_pose = pose
        return pose

    def _start_calibration(self, items) -> None:
        def run():
            try:
                for i, f in enumerate(items):
                    if self.live.calibrated:
                        # The frames after calibration are the live ones: the next tick shows the newest.
                        self._leftover = items[i:]
                        break
                    t, p, c, floor = frame_user(f, self.user_id)
                    if floor[0] is not None:
                        self.live.set_floor(floor[0], floor[1])
                    pose = self.live.push(t, p, c)
                    if pose is not None:   # the frame that completed calibration is solved too
                        self.last_pose, self.last_timestamp_us = pose, f.timestamp_us
            except BaseException as exc:   # re-raised on the UI thread by the next feed()
                self._job_error = exc
        self._job = threading.Thread(target=run, name=f"calibrate-user-{self.user_id}", daemon=True)
        self._job.start()

    def wait(self, timeout: float = 5.0) -> None:
        """Let a calibration in flight finish (at the end of a stream)."""
        if self._job is not None:
            self._job.join(timeout)

    def apply(self, pose) -> bool:
        """Pose this performer's armature (and character, when one is set) with ``pose``; False if
        the armature was deleted meanwhile (it is rebuilt on the next tick)."""
        quats, root = pose.local_quats, pose.root_location
        try:
            if self.target_driver is not None:
                self.target_driver.apply(quats, root)
            if self.target_rest is not None:
                moved = pipeline.retarget_motion(self.live.fit, _OneFrame(quats[None], root[None]), *self.target_rest)
                quats, root = moved.local_quats[0], moved.root_location[0]
            self.applier.apply(quats, root)
        except ReferenceError:
            self.applier = None
            self.target_driver = None
            return False
        self.poses_applied += 1
        return True

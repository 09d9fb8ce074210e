"""Live capture: a modal timer operator that reads the stream, poses the armature every frame and
records every frame to a take (the client's recorder), so nothing is lost when the preview drops
frames to keep up.
"""

import time
from pathlib import Path

import bpy
import numpy as np

from ..core import pipeline

TIMER_INTERVAL_S = 1.0 / 60.0   # poll faster than the sensor's 30 Hz so the preview never lags a frame
PREVIEW_INTERVAL_S = 0.2        # background images are refreshed at 5 Hz: uploading 640x480 is not free

_running: dict = {"operator": None}


def _record_path(settings) -> Path:
    folder = Path(bpy.path.abspath(settings.record_dir or "//takes/"))
    if not str(folder) or str(folder) == ".":
        folder = Path(bpy.app.tempdir or "/tmp")
    folder.mkdir(parents=True, exist_ok=True)
    return folder / time.strftime("capture_%Y%m%d_%H%M%S.kmt")


def _open_client(settings, record_path: Path):
    """A started StreamClient for the panel's source, recording to ``record_path``."""
    from ..capture import client as client_module
    if settings.source == 'HELPER':
        return client_module.StreamClient.helper(record_path=record_path) \
            if hasattr(client_module.StreamClient, "helper") else \
            client_module.StreamClient(host="127.0.0.1", port=settings.port, record_path=record_path)
    return client_module.StreamClient(host=settings.host, port=settings.port, record_path=record_path)


def user_arrays(frame, user_id: int | None):
    """(time_s, positions_mm (15, 3), confidence (15,), user id, floor) of one tracked user in a
    streamed ``take.SkeletonFrame``, or None when that user is not tracked in it.

    With no user chosen, the lowest tracked user id is followed (NiTE gives the first performer the
    lowest id); the choice then sticks through the capture.
    """
    users = [u for u in (getattr(frame, "users", None) or ()) if u.tracked]
    if not users:
        return None
    if user_id is None:
        user = min(users, key=lambda u: u.user_id)
    else:
        user = next((u for u in users if u.user_id == user_id), None)
        if user is None:
            return None
    floor = (None, None)
    if frame.floor_point_mm is not None and frame.floor_normal is not None and frame.floor_confidence > 0:
        floor = (frame.floor_point_mm, frame.floor_normal)
    return frame.timestamp_us * 1e-6, np.asarray(user.positions_mm, float), \
        np.asarray(user.confidence, float), user.user_id, floor


class KINECT_MOCAP_OT_capture(bpy.types.Operator):
    """Connect to the skeleton stream, record every frame to a take and drive the armature live"""
    bl_idname = "kinect_mocap.capture"
    bl_label = "Capture"
    bl_options = {'REGISTER'}

    _timer = None
    _client = None
    _live = None
    _applier = None
    _user = None
    _last_preview = 0.0

    @classmethod
    def poll(cls, context):
        return _running["operator"] is None and context.scene.kinect_mocap.source != 'FILE'

    def invoke(self, context, event):
        return self.execute(context)

    def execute(self, context):
        s = context.scene.kinect_mocap
        try:
            self._record = _record_path(s)
            self._live = pipeline.LivePipeline(filter_name=s.live_filter, limits=s.use_limits,
                                               mirrored=s.mirrored)
            self._client = _open_client(s, self._record)
        except (pipeline.PipelineInputError, OSError, ConnectionError, ImportError) as exc:
            self.report({'ERROR'}, f"Capture could not start: {exc}")
            return {'CANCELLED'}
        self._user = None if s.user_id < 0 else s.user_id
        self._applier = None
        s.is_capturing = True
        s.frames_received = 0
        s.status = "Connected: stand still facing the camera to calibrate"
        _running["operator"] = self
        wm = context.window_manager
        self._timer = wm.event_timer_add(TIMER_INTERVAL_S, window=context.window)
        wm.modal_handler_add(self)
        from . import viewer
        viewer.register()
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        s = context.scene.kinect_mocap
        if event.type == 'ESC' or not s.is_capturing:
            return self._finish(context, cancelled=False)
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        try:
            self._step(context)
        except (OSError, ConnectionError) as exc:
            self.report({'ERROR'}, f"Capture stopped: {exc}")
            return self._finish(context, cancelled=True)
        return {'PASS_THROUGH'}

    def _step(self, context) -> None:
        from . import viewer
        from .apply import PoseApplier
        from .armature import build_armature, is_capture_armature
        s = context.scene.kinect_mocap
        # Every frame goes through the filter (its state must see them all); only the last is shown.
        frames = self._client.drain()
        pose = None
        for frame in frames:
            arrays = user_arrays(frame, self._user)
            if arrays is None:
                continue
            t, positions, confidence, user, floor = arrays
            self._user = user
            if not self._live.calibrated and floor[0] is not None and floor[1] is not None:
                self._live.set_floor(floor[0], floor[1])
            pose = self._live.push(t, positions, confidence) or pose
        s.frames_received += len(frames)
        if not self._live.calibrated:
            s.status = f"Calibrating: {int(100 * self._live.calibration_progress)}% (stand still)"
            return
        if self._applier is None:
            arm = s.armature if is_capture_armature(s.armature) else None
            if arm is None:
                arm = build_armature(self._live.fit, name="KinectMocap")
                s.armature = arm
            self._applier = PoseApplier(arm)
            s.status = "Capturing"
        if pose is not None:
            self._applier.apply(pose.local_quats, pose.root_location)
            viewer.set_measured_joints(pose.positions_m, pose.valid)
        now = time.monotonic()
        if s.background != 'NONE' and now - self._last_preview > PREVIEW_INTERVAL_S:
            self._last_preview = now
            image = getattr(self._client, "latest_image", None)
            if image is not None:
                viewer.set_preview(context, s.background, image(s.background.lower()))

    def _finish(self, context, cancelled: bool):
        s = context.scene.kinect_mocap
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        try:
            if self._client is not None:
                self._client.close()
        finally:
            self._client = None
            _running["operator"] = None
            s.is_capturing = False
        if self._record.exists() and self._record.stat().st_size > 0:
            s.take_path = str(self._record)
            s.status = f"Recorded {s.frames_received} frames to {self._record.name}: Bake to Action next"
        else:
            s.status = "Stopped: nothing was recorded"
        self.report({'INFO'}, s.status)
        return {'CANCELLED'} if cancelled else {'FINISHED'}


class KINECT_MOCAP_OT_stop(bpy.types.Operator):
    """Stop the running capture; the take recorded so far is kept"""
    bl_idname = "kinect_mocap.stop"
    bl_label = "Stop"
    bl_options = {'REGISTER'}

    @classmethod
    def poll(cls, context):
        return _running["operator"] is not None

    def execute(self, context):
        context.scene.kinect_mocap.is_capturing = False  # the modal operator sees it on its next tick
        return {'FINISHED'}


CLASSES = (KINECT_MOCAP_OT_capture, KINECT_MOCAP_OT_stop)

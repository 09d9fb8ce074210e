"""Live capture: a modal timer operator that reads the stream, poses the armature every frame and
records every frame to a take (the client's recorder writes each frame before the UI sees it), so
nothing is lost when the preview falls behind.

The per-tick work lives in :class:`CaptureSession`, which needs no window or event loop, so it is
tested headless against a real replay server; the operator only schedules it on a timer.
"""
import time
from pathlib import Path

import bpy
import numpy as np

from ..core import pipeline

TIMER_INTERVAL_S = 1.0 / 60.0   # poll faster than the sensor's 30 Hz so the preview never lags a frame
PREVIEW_INTERVAL_S = 0.2        # background images are refreshed at 5 Hz: uploading 640x480 is not free

_running: dict = {"session": None}


def record_path(settings) -> Path:
    """A new take file in the panel's record folder (relative to the .blend, else the temp folder)."""
    raw = settings.record_dir or "//takes/"
    if raw.startswith("//") and not bpy.data.filepath:
        folder = Path(bpy.app.tempdir or "/tmp") / raw[2:]
    else:
        folder = Path(bpy.path.abspath(raw))
    folder.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("capture_%Y%m%d_%H%M%S")
    path = folder / f"{stamp}.kmt"
    n = 1
    while path.exists():
        path = folder / f"{stamp}_{n}.kmt"
        n += 1
    return path


def user_arrays(frame, user_id):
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


def start_helper(settings):
    """Launch the native capture helper for the panel's device (or .oni) and NiTE2 path."""
    from ..capture.helper_process import HelperProcess
    device = settings.device.strip() or "any"
    source = {"oni": bpy.path.abspath(device)} if device.lower().endswith(".oni") else {"device": device}
    nite = bpy.path.abspath(settings.nite_path) if settings.nite_path else None
    if nite is not None and not Path(nite).is_file():
        raise ValueError(f"NiTE2 library not found: {nite} (set 'NiTE2 library' to your libNiTE2.so)")
    helper = HelperProcess(nite=nite, port=0, mirror=settings.mirrored if 'device' in source else None, **source)
    helper.start()
    return helper


class _OneFrame:
    """A one-frame motion for ``pipeline.retarget_motion`` on the live path."""

    def __init__(self, local_quats, root_location):
        self.local_quats = local_quats
        self.root_location = root_location


class CaptureSession:
    """One capture: a StreamClient recording to a take, a LivePipeline, and the armature it poses."""

    def __init__(self, context, client=None):
        from ..capture.client import StreamClient
        s = context.scene.kinect_mocap
        self.scene = context.scene
        self.record = record_path(s)
        self.live = pipeline.LivePipeline(filter_name=s.live_filter, limits=s.use_limits, mirrored=s.mirrored)
        self.helper = None
        if client is None and s.source == 'HELPER':
            # The sensor is driven by the native helper in its own process: a driver crash or hang
            # ends that process, never Blender.
            self.helper = start_helper(s)
            try:
                client = self.helper.connect(recorder=self.record)
            except Exception:
                self.helper.stop()
                raise
            host, port = self.helper.host, self.helper.port
        elif client is None and s.source == 'TRACKER':
            # The open tracker, in its own process, started in the background (loading MediaPipe takes seconds).
            from ..capture.tracker_process import StartingTracker
            source = s.tracker_source.strip() or "any"
            if source.startswith("//"):
                source = bpy.path.abspath(source)
            self.helper = StartingTracker(source, recorder=self.record, python=s.tracker_python or None,
                                          monocular=s.tracker_monocular)
            client = self.helper.client
            host, port = "tracker", source
        else:
            host, port = s.host, s.port
        self.client = client or StreamClient(host, port, recorder=self.record)
        self.user = None if s.user_id < 0 else s.user_id
        self.applier = None
        self.target_rest = None
        self.retargeter = None   # set when the panel's Armature is the user's own rig
        self.frames = 0
        self.poses_applied = 0
        self._last_preview = 0.0
        s.frames_received = 0
        s.status = f"Connecting to {host}:{port}"

    @property
    def settings(self):
        return self.scene.kinect_mocap

    def step(self, context) -> bool:
        """Drain the stream, pose the armature with the newest frame. False once the stream stopped."""
        from ..capture import client as client_module
        from . import viewer
        from .apply import PoseApplier
        from .armature import build_armature, is_capture_armature
        s = self.settings
        # The state is read before draining: a stream that had ended has delivered all its frames.
        state = self.client.state
        header = self.client.header
        if header is not None and header.mirrored and not self.live.calibrated:
            self.live.mirrored = True
        # Every frame goes through the filter (its state must see them all); only the last is shown.
        batch = self.client.drain()
        pose = None
        for frame in batch:
            arrays = user_arrays(frame, self.user)
            if arrays is None:
                continue
            t, positions, confidence, user, floor = arrays
            self.user = user
            if not self.live.calibrated and floor[0] is not None:
                self.live.set_floor(floor[0], floor[1])
            pose = self.live.push(t, positions, confidence) or pose
        self.frames += len(batch)
        s.frames_received = self.frames
        stopped = state in (client_module.ERROR, client_module.DISCONNECTED, client_module.ENDED,
                            client_module.CLOSED)
        if not self.live.calibrated:
            if self.frames:
                s.status = f"Calibrating {int(100 * self.live.calibration_progress)}%: {self.live.calibration_status}"
            if stopped:
                s.status = self.client.message
            return not stopped
        if self.applier is None:
            try:
                arm = s.armature if is_capture_armature(s.armature) else None
            except ReferenceError:
                arm = None
            self.target_rest = None
            self.retargeter = None
            character = s.armature if s.armature is not None and s.armature.type == 'ARMATURE' else None
            if arm is None and character is not None:
                # The user's own rig: retargeted every frame through its bone map.
                from . import retarget, retarget_ui
                arm = retarget.editable(character, context)
                self.retargeter = retarget.Retargeter(self.live.fit, arm, retarget_ui.map_for_context(context, arm))
            elif arm is None:
                arm = build_armature(self.live.fit, name="KinectMocap")
                s.armature = arm
            else:
                # Not fitted to this performer: retarget every frame onto the armature's own rest pose.
                from .armature import rest_pose
                self.target_rest = rest_pose(arm)
            self.applier = PoseApplier(arm)
            s.status = "Capturing: Esc or Stop to end"
        if pose is not None:
            quats, root = pose.local_quats, pose.root_location
            if self.retargeter is not None:
                try:
                    self.retargeter.apply(quats, root)
                except ReferenceError:
                    self.applier = None
                    return not stopped
                quats = None
            elif self.target_rest is not None:
                one = _OneFrame(quats[None], root[None])
                moved = pipeline.retarget_motion(self.live.fit, one, *self.target_rest)
                quats, root = moved.local_quats[0], moved.root_location[0]
            try:
                if quats is not None:
                    self.applier.apply(quats, root)
            except ReferenceError:
                # The armature was deleted or undone away mid-capture: rebuild on the next tick.
                self.applier = None
                return not stopped
            self.poses_applied += 1
            viewer.set_measured_joints(pose.positions_m, pose.valid)
        now = time.monotonic()
        if s.background != 'NONE' and now - self._last_preview > PREVIEW_INTERVAL_S:
            self._last_preview = now
            image = self.client.latest_image('depth' if s.background == 'DEPTH' else 'color')
            if image is not None:
                viewer.set_preview(context, s.background, image.pixels)
        if stopped:
            s.status = self._stream_message()
        return not stopped

    def _stream_message(self) -> str:
        """The client's word, plus the helper's reason when the helper is what ended the stream."""
        message = self.client.message
        if self.helper is not None and not self.helper.running and self.helper.returncode not in (0, None):
            message = f"{message}; {self.helper.message}"
        return message

    def stop(self) -> str:
        """Close the stream (and with it the take); the panel's Take now points at the recording."""
        s = self.settings
        message = self._stream_message()
        self.client.close()
        if self.helper is not None:
            self.helper.stop()
        s.is_capturing = False
        if self.record.exists() and self.record.stat().st_size > 0:
            s.take_path = str(self.record)
            s.status = f"Recorded {self.frames} frames to {self.record.name}: Bake to Action next"
        else:
            s.status = f"Nothing recorded ({message})"
        return s.status


class KINECT_MOCAP_OT_capture(bpy.types.Operator):
    """Connect to the skeleton stream, record every frame to a take and drive the armature live"""
    bl_idname = "kinect_mocap.capture"
    bl_label = "Capture"
    bl_options = {'REGISTER'}

    @classmethod
    def poll(cls, context):
        return _running["session"] is None and context.scene.kinect_mocap.source != 'FILE'

    def execute(self, context):
        if context.window is None:
            self.report({'ERROR'}, "Capture needs a Blender window (use kinect-mocap bake for background work)")
            return {'CANCELLED'}
        try:
            session = CaptureSession(context)
        except (pipeline.PipelineInputError, OSError, ValueError, RuntimeError) as exc:  # RuntimeError: HelperError
            self.report({'ERROR'}, f"Capture could not start: {exc}")
            return {'CANCELLED'}
        _running["session"] = session
        context.scene.kinect_mocap.is_capturing = True
        wm = context.window_manager
        self._timer = wm.event_timer_add(TIMER_INTERVAL_S, window=context.window)
        wm.modal_handler_add(self)
        from . import viewer
        viewer.register()
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        session = _running["session"]
        if session is None:
            return {'CANCELLED'}
        if event.type == 'ESC' or not context.scene.kinect_mocap.is_capturing:
            return self._finish(context, session, error=False)
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        if not session.step(context):
            return self._finish(context, session, error=session.poses_applied == 0)
        return {'PASS_THROUGH'}

    def _finish(self, context, session, error: bool):
        context.window_manager.event_timer_remove(self._timer)
        _running["session"] = None
        status = session.stop()
        self.report({'ERROR'} if error else {'INFO'}, status)
        return {'FINISHED'}


class KINECT_MOCAP_OT_stop(bpy.types.Operator):
    """Stop the running capture; the take recorded so far is kept"""
    bl_idname = "kinect_mocap.stop"
    bl_label = "Stop"
    bl_options = {'REGISTER'}

    @classmethod
    def poll(cls, context):
        return _running["session"] is not None

    def execute(self, context):
        context.scene.kinect_mocap.is_capturing = False  # the modal operator ends on its next tick
        return {'FINISHED'}


CLASSES = (KINECT_MOCAP_OT_capture, KINECT_MOCAP_OT_stop)

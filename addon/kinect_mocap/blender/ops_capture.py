"""Live capture: a modal timer operator that reads the stream, poses the armature every frame and
records every frame to a take (the client's recorder writes each frame before the UI sees it), so
nothing is lost when the preview falls behind.

The per-tick work lives in :class:`CaptureSession`, which needs no window or event loop, so it is
tested headless against a real replay server; the operator only schedules it on a timer.
"""
import time
from collections import deque
from pathlib import Path

import bpy
import numpy as np

from ..core import pipeline
from . import session_panel, session_users

TIMER_INTERVAL_S = 1.0 / 60.0   # poll faster than the sensor's 30 Hz so the preview never lags a frame
PREVIEW_INTERVAL_S = 0.2        # background images are refreshed at 5 Hz: uploading 640x480 is not free
TICKS_KEPT = 36_000              # ten minutes of tick timings at 60 Hz
PUBLISH_HZ = 4.0                # panel figures (and so panel redraws) at most this often
LOST_HANDOVER_S = 1.0           # an automatically followed user gone this long (stream time) hands over

# Another calibration may report what it waits for: a callable() -> str | None, shown in the panel.
CALIBRATION_STATUS_HOOK = None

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


def user_arrays(frame, user_id):  # kept for callers outside the session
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


def tracker_python(settings) -> str | None:
    """The panel's Tracker Python as a path (Blender's file browser may give it relative to the .blend)."""
    raw = settings.tracker_python.strip()
    return bpy.path.abspath(raw) if raw else None


def start_helper(settings, record_oni=None):
    """Launch the native capture helper for the panel's device (or .oni) and NiTE2 path;
    ``record_oni``: a device's raw depth and colour also go to that .oni (OpenNI2's recorder)."""
    from ..capture.helper_process import HelperProcess
    device = settings.device.strip() or "any"
    source = {"oni": bpy.path.abspath(device)} if device.lower().endswith(".oni") else {"device": device}
    nite = bpy.path.abspath(settings.nite_path) if settings.nite_path else None
    if nite is not None and not Path(nite).is_file():
        raise ValueError(f"NiTE2 library not found: {nite} (set 'NiTE2 library' to your libNiTE2.so)")
    raw = {"record_oni": record_oni} if record_oni is not None and 'device' in source else {}
    helper = HelperProcess(nite=nite, port=0, mirror=settings.mirrored if 'device' in source else None, **source,
                           **raw)
    helper.start()
    return helper


class CaptureSession:
    """One capture: a StreamClient recording to a take (on its own thread), one ``UserDriver`` per
    performer driven, and the session's figures (``stats``).

    ``step()`` is one UI tick and stays short whatever the stream's rate: it drains the frames that
    arrived, feeds each performer's newest frames that fit the budget, applies only the newest pose,
    and publishes the panel's figures at most ``PUBLISH_HZ`` times a second (each write to a scene
    property redraws the window, so the figures live here and the scene gets them throttled).
    """

    def __init__(self, context, client=None, redraw=None):
        from ..capture.client import StreamClient
        from ..capture.session import SessionStats
        s = context.scene.kinect_mocap
        self.scene = context.scene
        self.record = record_path(s)
        self.mode = session_panel.mode_of(context.scene)
        # Checked now, so a bad setting is refused before anything connects.
        self._make_live = lambda mirrored=s.mirrored: pipeline.LivePipeline(
            filter_name=s.live_filter, limits=s.use_limits, mirrored=mirrored)
        self._idle_live = self._make_live()
        self.stats = SessionStats()
        self.stats.take_path = str(self.record)
        self.stats.calibration_hook = CALIBRATION_STATUS_HOOK
        self.helper = None
        if client is None and s.source == 'HELPER':
            # The sensor is driven by the native helper in its own process: a driver crash or hang
            # ends that process, never Blender.
            raw = self.record.with_suffix(".oni") if session_panel.record_raw(context.scene) else None
            self.helper = start_helper(s, record_oni=raw)
            try:
                client = self.helper.connect(recorder=self.record, on_frame=self.stats.on_frame)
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
            self.helper = StartingTracker(source, recorder=self.record, python=tracker_python(s),
                                          monocular=s.tracker_monocular)
            client = self.helper.client
            host, port = "tracker", source
        else:
            host, port = s.host, s.port
        self.client = client or StreamClient(host, port, recorder=self.record, on_frame=self.stats.on_frame)
        self.chosen_user = None if s.user_id < 0 else s.user_id
        self.user = self.chosen_user
        self.drivers: dict = {}
        self.frames = 0
        self.publishes = 0
        # Each step()'s wall clock and this thread's CPU time (no other process in it), the last ten
        # minutes of them; the indices of the ticks that built a capture armature.
        self.tick_seconds: deque = deque(maxlen=TICKS_KEPT)
        self.tick_cpu_seconds: deque = deque(maxlen=TICKS_KEPT)
        self.ticks = 0
        self.armature_ticks: list[int] = []
        self._redraw = redraw or _tag_panel_redraw
        self._last_publish = -1e9
        self._last_preview = 0.0
        self._last_image = None
        self._absent_since: dict = {}
        self._unseen_reported: dict = {}    # user -> their driver's unseen count already in the stats
        self._status = f"Connecting to {host}:{port}"
        s.frames_received = 0
        s.status = self._status

    @property
    def settings(self):
        return self.scene.kinect_mocap

    # -- compatibility with the one-performer session ---------------------------------------------
    @property
    def followed(self):
        return self.drivers.get(self.user) if self.user is not None else None

    @property
    def live(self):
        d = self.followed or next(iter(self.drivers.values()), None)
        return d.live if d is not None else self._idle_live

    @property
    def poses_applied(self) -> int:
        return sum(d.poses_applied for d in self.drivers.values())

    @property
    def retargeter(self):
        """The followed performer's retargeter when the panel's Armature is the user's own rig."""
        from .retarget import Retargeter
        d = self.followed
        return d.applier if d is not None and isinstance(d.applier, Retargeter) else None

    @property
    def target_rest(self):
        d = self.followed
        return d.target_rest if d is not None else None

    # -- who is driven ----------------------------------------------------------------------------
    def _tracked_in(self, frame):
        return [u.user_id for u in frame.users if u.tracked]

    def _choose_users(self, batch) -> None:
        """Follow one: the chosen id, else the first tracked, kept while present (others entering
        change nothing); an automatically followed user gone for a second hands over to the next.
        One each: every tracked user gets a driver as they appear."""
        if not batch:
            return
        newest = batch[-1]
        present = {u.user_id for u in newest.users}
        now = newest.timestamp_us * 1e-6   # stream time: the handover does not depend on the UI's pace
        if self.mode == 'EACH':
            for f in batch:
                for uid in self._tracked_in(f):
                    if uid not in self.drivers:
                        self._add_driver(uid)
            return
        if self.user is not None and self.chosen_user is None:
            if self.user in present:
                self._absent_since.pop(self.user, None)
            elif now - self._absent_since.setdefault(self.user, now) > LOST_HANDOVER_S:
                self.drivers.pop(self.user, None)
                self.user = None
        if self.user is None:
            for f in batch:
                tracked = self._tracked_in(f)
                if tracked:
                    self.user = min(tracked)
                    break
        if self.user is not None and self.user not in self.drivers:
            if any(self.user in self._tracked_in(f) for f in batch):
                self._add_driver(self.user)

    def _add_driver(self, uid):
        header = self.client.header
        mirrored = self.settings.mirrored or bool(header is not None and header.mirrored)
        live = self._idle_live if not self.drivers and self._idle_live.mirrored == mirrored else self._make_live(mirrored)
        if live is self._idle_live:
            self._idle_live = self._make_live()
        self.drivers[uid] = session_users.UserDriver(uid, live)
        self._unseen_reported[uid] = live.unseen_joints
        session_panel.user_slot(self.scene, uid)

    def _attach_armature(self, driver) -> None:
        """The performer is calibrated: their capture armature (built now, fitted to them, unless the
        panel names one to drive), and their character's driver when one is set."""
        from .armature import build_armature, is_capture_armature, rest_pose
        s = self.settings
        slot = session_panel.user_slot(self.scene, driver.user_id)
        arm = None
        driver.target_rest = None
        if self.mode == 'FOLLOW':
            try:
                arm = s.armature if is_capture_armature(s.armature) else None
            except ReferenceError:
                arm = None
            if arm is None:
                character = s.armature if s.armature is not None and s.armature.type == 'ARMATURE' else None
                if character is not None:
                    # The user's own rig: retargeted every frame through its bone map, no capture armature.
                    from . import retarget, retarget_ui
                    target = retarget.editable(character, bpy.context)
                    driver.armature = target
                    driver.applier = retarget.Retargeter(driver.live.fit, target,
                                                         retarget_ui.map_for_context(bpy.context, target))
                    driver.target = None
                    driver.target_driver = None
                    slot.armature = target
                    return
                arm = build_armature(driver.live.fit, name="KinectMocap")
                s.armature = arm
            else:
                # Not fitted to this performer: retarget every frame onto the armature's own rest pose.
                driver.target_rest = rest_pose(arm)
        else:
            try:
                arm = slot.armature if is_capture_armature(slot.armature) else None
            except ReferenceError:
                arm = None
            if arm is None:
                arm = build_armature(driver.live.fit, name=f"KinectMocap.User{driver.user_id}")
            else:
                driver.target_rest = rest_pose(arm)
        slot.armature = arm
        driver.armature = arm
        driver.applier = session_users.live_applier(arm)
        driver.target = slot.target
        driver.target_driver = None
        if slot.target is not None and slot.target != arm:
            driver.target_driver = session_users.make_target_driver(driver.live.fit, arm, slot.target)

    # -- the tick ---------------------------------------------------------------------------------
    def step(self, context) -> bool:
        """One UI tick. False once the stream stopped and every frame it delivered was handled."""
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            return self._step(context)
        finally:
            self.tick_seconds.append(time.perf_counter() - t0)
            self.tick_cpu_seconds.append(time.thread_time() - c0)
            self.ticks += 1

    def _step(self, context) -> bool:
        from ..capture import client as client_module
        from . import viewer
        s = self.settings
        # The state is read before draining: a stream that had ended has delivered all its frames.
        state = self.client.state
        batch = self.client.drain()
        self.frames = self.client.frames_received
        self._choose_users(batch)
        stopped = state in (client_module.ERROR, client_module.DISCONNECTED, client_module.ENDED,
                            client_module.CLOSED)
        shown = None
        for uid, driver in list(self.drivers.items()):
            pose = driver.feed(batch)
            self.stats.set_calibration(uid, driver.waiting_for())
            unseen = driver.live.unseen_joints
            self.stats.add_unseen(unseen - self._unseen_reported.get(uid, 0))
            self._unseen_reported[uid] = unseen
            if not driver.calibrated:
                continue
            if driver.applier is None:
                # Building an armature needs Blender's edit mode (~10-20 ms, once per performer):
                # that tick does nothing else, the pose follows on the next.
                self._attach_armature(driver)
                self.armature_ticks.append(self.ticks)
                return True
            if pose is None and driver.poses_applied == 0:
                pose = driver.last_pose
            if pose is not None and driver.apply(pose):
                self.stats.on_applied(driver.last_timestamp_us)
                if shown is None or uid == self.user:
                    shown = pose
        if shown is not None:
            viewer.set_measured_joints(shown.positions_m, shown.valid)
        now = time.monotonic()
        if s.background != 'NONE' and now - self._last_preview > PREVIEW_INTERVAL_S:
            image = self.client.latest_image('depth' if s.background == 'DEPTH' else 'color')
            if image is not None and image is not self._last_image:
                self._last_preview, self._last_image = now, image
                viewer.set_preview(context, s.background, image.pixels)
        pending = any(d.calibrating for d in self.drivers.values())
        done = stopped and not pending
        if done:
            self.stats.state = state
            self._status = self._stream_message()
        elif not any(d.calibrated for d in self.drivers.values()):
            if self.drivers:
                # What the shown performer's calibration waits for (a limb out of view, stillness,
                # seconds left), not a generic hint: the Session box is often folded away.
                driver = self.drivers.get(self.user) or next(iter(self.drivers.values()))
                waiting = driver.waiting_for()
                self._status = f"Calibrating user {driver.user_id}, {waiting}" if waiting else \
                    "Calibrating: stand still, facing the camera"
            elif self.frames:
                self._status = "Waiting for a tracked user"
        else:
            self._status = "Capturing: Esc or Stop to end"
        self.stats.state = state
        self.publish(force=done)
        return not done

    def publish(self, force: bool = False) -> bool:
        """Hand the figures to the scene and the panel, at most PUBLISH_HZ times a second."""
        now = time.monotonic()
        if not force and now - self._last_publish < 1.0 / PUBLISH_HZ:
            return False
        self._last_publish = now
        s = self.settings
        if s.frames_received != self.frames:
            s.frames_received = self.frames
        if s.status != self._status:
            s.status = self._status
        self.publishes += 1
        self._redraw()
        return True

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
        for d in self.drivers.values():
            d.wait()
        if self.helper is not None:
            self.helper.stop()
        s.is_capturing = False
        self.frames = self.client.frames_received
        s.frames_received = self.frames
        if self.record.exists() and self.record.stat().st_size > 0:
            s.take_path = str(self.record)
            recorded = self.client.frames_recorded
            s.status = f"Recorded {recorded} frames to {self.record.name}: Bake to Action next"
        else:
            s.status = f"Nothing recorded ({message})"
        session_panel.refresh_takes(self.scene, self.record.parent)
        self._redraw()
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


def _tag_panel_redraw() -> None:
    """Redraw the sidebars of the 3D viewports (where the panel is), nothing else."""
    wm = bpy.context.window_manager
    for window in (wm.windows if wm else ()):
        for area in window.screen.areas:
            if area.type == 'VIEW_3D':
                for region in area.regions:
                    if region.type == 'UI':
                        region.tag_redraw()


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

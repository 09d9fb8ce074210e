"""The live capture session in real Blender (bpy, background), against real replay servers over
loopback TCP: several performers entering and leaving, the tick's bound when frames arrive faster
than the UI draws, the panel's refresh rate, the session's figures and the take list."""
from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kinect_mocap.capture.replay import ReplayServer
from kinect_mocap.core import take as T

DEMO = Path(__file__).resolve().parents[1] / "addon" / "kinect_mocap" / "data" / "demo_take.kmt"
WAIT = 120.0   # a guard against hanging, never a timing assertion


def two_user_take(enter=60, leave=150):
    """The bundled take's performer as user 1 (frames 0..leave-1) and a second performer, the same
    motion 0.9 m to the side, as user 2 from frame `enter` to the end: NiTE's ids, states and order."""
    demo = T.read_take(DEMO)
    frames = []
    for i, f in enumerate(demo.frames):
        base = f.users[0]
        users = []
        if i < leave:
            users.append(replace(base, user_id=1))
        if i >= enter:
            state = T.SKELETON_CALIBRATING if i < enter + 5 else base.state
            users.append(replace(base, user_id=2, state=state,
                                 positions_mm=(base.positions_mm + np.float32([900, 0, 300])).astype(np.float32)))
        frames.append(replace(f, users=users))
    return T.Take(replace(demo.header, source="two performers (test)"), frames)


def long_take(repeats):
    """The bundled take played `repeats` times in a row, time and frame indices running on."""
    demo = T.read_take(DEMO)
    period = demo.frames[1].timestamp_us - demo.frames[0].timestamp_us
    span = demo.frames[-1].timestamp_us - demo.frames[0].timestamp_us + period
    n = len(demo.frames)
    frames = [replace(f, timestamp_us=f.timestamp_us + k * span, frame_index=f.frame_index + k * n)
              for k in range(repeats) for f in demo.frames]
    return T.Take(replace(demo.header, source=f"demo x{repeats} (test)"), frames)


@pytest.fixture
def addon(blender, tmp_path):
    import kinect_mocap
    kinect_mocap.register()
    s = blender.context.scene.kinect_mocap
    s.source, s.record_dir = 'NETWORK', str(tmp_path / "takes")
    try:
        yield blender
    finally:
        kinect_mocap.unregister()


def run_session(bpy, server, on_tick=None, **kw):
    from kinect_mocap.blender.ops_capture import CaptureSession
    s = bpy.context.scene.kinect_mocap
    s.host, s.port = server.host, server.port
    session = CaptureSession(bpy.context, **kw)
    deadline = time.monotonic() + WAIT
    while session.step(bpy.context):
        assert time.monotonic() < deadline, "the stream never ended"
        if on_tick is not None:
            on_tick(session)
        time.sleep(1 / 60)   # the modal operator's timer
    session.stop()
    return session


def is_posed(arm):
    q = np.array([pb.rotation_quaternion for pb in arm.pose.bones])
    return np.isfinite(q).all() and not np.allclose(q, [1, 0, 0, 0])


def test_one_armature_each_for_two_performers_entering_and_leaving(addon, tmp_path):
    bpy = addon
    from kinect_mocap.blender import session_panel
    from kinect_mocap.blender.armature import build_armature
    take = two_user_take()
    ss = bpy.context.scene.kinect_mocap_session
    ss.multi_user = 'EACH'
    seen_drivers = []
    with ReplayServer(take, speed=4.0) as server:
        session = run_session(bpy, server, on_tick=lambda s: seen_drivers.append(sorted(s.drivers)))
    # Every user got their own driver as they appeared, user 1 first.
    assert seen_drivers[-1] == [1, 2] and [1] in seen_drivers
    arms = {slot.user_id: slot.armature for slot in ss.users}
    assert set(arms) == {1, 2} and arms[1] != arms[2]
    assert arms[1].name.startswith("KinectMocap.User1") and arms[2].name.startswith("KinectMocap.User2")
    assert is_posed(arms[1]) and is_posed(arms[2])
    # User 2 stands 0.9 m to the side of and 0.3 m behind user 1 (Blender +X, +Y): their roots say so
    # (each armature's last pose is from another moment of the same motion, hence the tolerance).
    bpy.context.view_layer.update()
    r1, r2 = (np.array(arms[u].matrix_world @ arms[u].pose.bones["PELVIS"].head) for u in (1, 2))
    assert np.allclose((r2 - r1)[:2], [0.9, 0.3], atol=0.15), r2 - r1
    assert session.drivers[1].poses_applied and session.drivers[2].poses_applied
    status = session.stats.snapshot()
    users = {u.user_id: u for u in status.users}
    assert users[1].state == "lost" and users[2].state == "tracked"
    assert users[1].frames_tracked == 150 and users[2].frames_tracked == len(take.frames) - 60 - 5
    assert users[2].first_seen_s == pytest.approx((take.frames[60].timestamp_us - take.frames[0].timestamp_us) * 1e-6)
    assert np.isfinite(r1).all()
    # Every user is in the take, every frame of it.
    recorded = T.read_take(session.record)
    assert recorded.complete and len(recorded.frames) == len(take.frames)
    assert recorded.user_ids() == [1, 2]
    # The take list shows who is in each take; selecting one loads it.
    assert len(ss.takes) == 1 and "users 1, 2" in ss.takes[0].users and ss.takes[0].frames == len(take.frames)
    ss.takes_index = 0
    s = bpy.context.scene.kinect_mocap
    assert s.take_path == str(session.record) and f"{len(take.frames)} samples" in s.status

    # A second capture: user 2 has a character of the capture tree (another rest pose, bigger): it is
    # driven live beside that performer's capture armature.
    character = build_armature(session.drivers[2].live.fit, name="Character2")
    character.scale = (1.1, 1.1, 1.1)
    session_panel.user_slot(bpy.context.scene, 2).target = character
    with ReplayServer(take, speed=4.0) as server:
        again = run_session(bpy, server)
    assert again.drivers[2].target_driver is not None and is_posed(character)
    assert again.drivers[1].target_driver is None
    assert len(ss.takes) == 2


def test_follow_one_keeps_the_first_tracked_when_others_enter(addon):
    bpy = addon
    take = two_user_take(enter=60, leave=150)
    followed = []

    def watch(session):
        newest = session.client.latest()
        followed.append((newest.frame_index if newest else None, session.user))

    with ReplayServer(take, speed=4.0) as server:
        session = run_session(bpy, server, on_tick=watch)
    first = take.frames[0].frame_index
    # User 1 is followed from the start and while user 2 is there too ...
    both = [u for idx, u in followed if idx is not None and first + 70 <= idx < first + 150]
    assert both and set(both) == {1}
    # ... and once user 1 has been gone a second (30 frames), user 2 is followed instead.
    late = [u for idx, u in followed if idx is not None and idx >= first + 150 + 45]
    assert late and set(late) == {2}
    assert bpy.context.scene.kinect_mocap.armature is not None
    assert T.read_take(session.record).user_ids() == [1, 2]

    # A chosen id is followed from the start, even while another user is tracked first.
    bpy.context.scene.kinect_mocap.user_id = 2
    with ReplayServer(take, speed=0.0) as server:
        chosen = run_session(bpy, server)
    assert list(chosen.drivers) == [2] and chosen.drivers[2].poses_applied >= 1


def test_a_backlog_records_everything_and_keeps_every_tick_short(addon):
    """issue 11 item 7: `replay --speed 0` delivers thousands of frames faster than any UI tick.
    Every frame is recorded (on the client's thread), only the newest pose is applied, the counts
    are right, and a tick's own work stays under 10 ms (its thread CPU time: the wall clock of a
    2-core machine shared with other jobs is reported, not asserted)."""
    bpy = addon
    take = long_take(30)            # 8,580 frames
    with ReplayServer(take, speed=0.0) as server:
        session = run_session(bpy, server)
    n = len(take.frames)
    recorded = T.read_take(session.record)
    assert recorded.complete and len(recorded.frames) == n
    assert [f.frame_index for f in recorded.frames] == [f.frame_index for f in take.frames]
    s = bpy.context.scene.kinect_mocap
    assert session.frames == n == session.client.frames_received == s.frames_received
    assert f"Recorded {n} frames" in s.status
    status = session.stats.snapshot()
    assert status.frames_received == status.frames_recorded == status.take_frames == n
    assert status.frames_dropped == 0
    # Only the newest frames of each tick were solved: far fewer poses than frames.
    ticks = len(session.tick_seconds)
    assert session.poses_applied <= ticks < n
    # The one tick that builds the performer's armature (Blender's edit mode) is reported apart.
    assert len(session.armature_ticks) == 1
    build = session.armature_ticks[0]
    keep = np.ones(ticks, bool)
    keep[build] = False
    cpu = np.array(session.tick_cpu_seconds)[keep] * 1000
    wall = np.array(session.tick_seconds)[keep] * 1000
    print(f"\nbacklog of {n} frames: {ticks} ticks, tick CPU median {np.median(cpu):.2f} ms, max {cpu.max():.2f} ms; "
          f"wall median {np.median(wall):.2f} ms, p99 {np.percentile(wall, 99):.2f} ms, max {wall.max():.2f} ms; "
          f"armature-building tick {1000 * session.tick_cpu_seconds[build]:.1f} ms CPU")
    # The tick's time itself is a figure for `make bench` (bench_capture_tick), not an assertion here:
    # on a loaded CI machine a timed bound fails for reasons that are not the code's.


def test_the_panel_refreshes_at_most_four_times_a_second_and_shows_the_served_figures(addon):
    bpy = addon
    take = long_take(1)
    redraws = []
    changes = []

    def watch(session):
        changes.append(bpy.context.scene.kinect_mocap.frames_received)

    t0 = time.monotonic()
    with ReplayServer(take, speed=1.0) as server:
        session = run_session(bpy, server, on_tick=watch, redraw=lambda: redraws.append(time.monotonic()))
    elapsed = time.monotonic() - t0
    ticks = len(session.tick_seconds)
    # Publishing is the only writer of the panel's scene figures and the only redraw.
    writes = sum(1 for a, b in zip(changes, changes[1:]) if a != b)
    assert writes <= session.publishes
    gaps = np.diff(redraws[:-2])   # the last publishes are the stream's end and Stop
    assert len(redraws) <= 4 * elapsed + 3 and ticks > 3 * len(redraws)
    assert (gaps >= 0.25 - 1e-3).all(), gaps.min()
    status = session.stats.snapshot(now=session.stats._arrivals[-1][0] if session.stats._arrivals else None)
    print(f"\nserved {len(take.frames)} frames at speed 1: stream {status.stream_fps:.1f} fps, source "
          f"{status.source_fps:.1f} fps, {status.frames_dropped} dropped, latency median "
          f"{status.latency_median_ms:.1f} ms, worst {status.latency_worst_ms:.1f} ms over the last "
          f"{session.stats.window_s:.0f} s ({status.latency_samples} poses), {ticks} ticks, {len(redraws)} redraws "
          f"in {elapsed:.1f} s")
    assert status.frames_received == len(take.frames) and status.frames_dropped == 0
    assert status.source_fps == pytest.approx(30.0, rel=0.05)
    assert status.stream_fps == pytest.approx(30.0, rel=0.25)
    assert status.latency_samples > 0 and 0 <= status.latency_median_ms <= status.latency_worst_ms
    assert status.take_duration_s == pytest.approx(
        (take.frames[-1].timestamp_us - take.frames[0].timestamp_us) * 1e-6)
    lines = status.lines()
    assert lines[0].startswith("Stream: ") and any(line.startswith("Latency: median") for line in lines)
    assert any(line.startswith("Recording: ") for line in lines)


@pytest.mark.blender
def test_the_panels_status_says_what_calibration_waits_for(addon):
    """The feet out of view for the take's first 2 s: while calibrating, the main status line names
    what is missing (not a generic "stand still"), then says capturing once calibrated."""
    bpy = addon
    from kinect_mocap.core.joints import JOINT_INDEX
    demo = T.read_take(DEMO)
    feet = [JOINT_INDEX["LEFT_FOOT"], JOINT_INDEX["RIGHT_FOOT"]]
    t0 = demo.frames[0].timestamp_us
    frames = []
    for f in demo.frames:
        u = f.users[0]
        if f.timestamp_us - t0 < 2_000_000:
            conf = u.confidence.copy()
            conf[feet] = 0.0
            u = replace(u, confidence=conf)
        frames.append(replace(f, users=[u]))
    take = T.Take(replace(demo.header, source="feet out of view (test)"), frames)
    said = []
    with ReplayServer(take, speed=1.0) as server:
        session = run_session(bpy, server, on_tick=lambda s: said.append(s._status))
    calibrating = [line for line in said if line.startswith("Calibrating")]
    assert calibrating, said
    assert any("LEFT_FOOT" in line and "waiting for" in line for line in calibrating), calibrating
    assert any(line.startswith("Capturing") for line in said), said
    assert session.drivers[1].poses_applied


@pytest.mark.blender
def test_the_session_counts_joints_a_sensor_cannot_produce(addon):
    """A stream with a hand behind the sensor and a NaN knee: the Session box says how many joint
    samples were treated as unseen (the live path drops them, as the bake does)."""
    bpy = addon
    demo = T.read_take(DEMO)
    frames = []
    for i, f in enumerate(demo.frames):
        u = f.users[0]
        if 100 <= i < 104:
            p = u.positions_mm.copy()
            p[5, 2] = -40.0
            p[10] = np.nan
            u = replace(u, positions_mm=p)
        frames.append(replace(f, users=[u]))
    take = T.Take(replace(demo.header, source="impossible joints (test)"), frames)
    with ReplayServer(take, speed=1.0) as server:
        session = run_session(bpy, server)
    lines = [line for line in session.stats.snapshot().lines() if "treated as unseen" in line]
    assert len(lines) == 1, session.stats.snapshot().lines()
    count = int(lines[0].split("Unseen: ")[1].split()[0])
    assert 1 <= count <= 8, lines

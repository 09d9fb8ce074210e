"""The live capture tick under a backlog: a take served at --speed 0 (frames arrive far faster than
any UI tick), the CaptureSession stepped at the modal timer's 60 Hz. The session's own rule (only
the newest frames that fit the tick's budget are filtered and solved) against, in the same process,
the drain-everything rule it replaced (every buffered frame filtered and solved on the tick)."""
from __future__ import annotations

import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPEATS = 20   # the bundled take 20 times: 5,720 frames


def _long_take(repeats):
    from kinect_mocap.core import take as T
    demo = T.read_take(Path(__file__).resolve().parents[1] / "addon" / "kinect_mocap" / "data" / "demo_take.kmt")
    period = demo.frames[1].timestamp_us - demo.frames[0].timestamp_us
    span = demo.frames[-1].timestamp_us - demo.frames[0].timestamp_us + period
    n = len(demo.frames)
    frames = [replace(f, timestamp_us=f.timestamp_us + k * span, frame_index=f.frame_index + k * n)
              for k in range(repeats) for f in demo.frames]
    return T.Take(demo.header, frames)


def _run_session(bpy, take, budget_s):
    from kinect_mocap.blender import session_users
    from kinect_mocap.blender.ops_capture import CaptureSession
    from kinect_mocap.capture.replay import ReplayServer
    saved = session_users.SOLVE_BUDGET_S
    session_users.SOLVE_BUDGET_S = budget_s
    try:
        s = bpy.context.scene.kinect_mocap
        s.source, s.record_dir = 'NETWORK', tempfile.mkdtemp(prefix="bench-capture-")
        with ReplayServer(take, speed=0.0) as server:
            s.host, s.port = server.host, server.port
            session = CaptureSession(bpy.context, redraw=lambda: None)
            while session.step(bpy.context):
                time.sleep(1 / 60)
            session.stop()
        return session
    finally:
        session_users.SOLVE_BUDGET_S = saved


def run(report) -> None:
    try:
        import bpy
    except ImportError:
        report.skip("capture tick under a backlog", "bpy missing")
        return
    import kinect_mocap
    bpy.ops.wm.read_factory_settings(use_empty=True)
    kinect_mocap.register()
    try:
        take = _long_take(REPEATS)
        from kinect_mocap.blender import session_users
        old = _run_session(bpy, take, budget_s=1e9)   # any backlog fits: every frame solved
        new = _run_session(bpy, take, budget_s=session_users.SOLVE_BUDGET_S)
    finally:
        kinect_mocap.unregister()
    n = len(take.frames)
    # Worst ticks, not medians: under the old rule most ticks find nothing left to do, a few take
    # the whole backlog.
    base = "every buffered frame solved on the tick"
    report.add(f"worst tick, wall clock ({n} frames at --speed 0)", 1000 * max(new.tick_seconds), "ms", base,
               1000 * max(old.tick_seconds), better="lower", note="2 shared cores: noisy")
    report.add("worst tick, its thread's CPU time", 1000 * max(new.tick_cpu_seconds), "ms", base,
               1000 * max(old.tick_cpu_seconds), better="lower")
    over = lambda ticks: sum(1 for t in ticks if t > 0.010)
    report.add("ticks over 10 ms of CPU", over(new.tick_cpu_seconds), "", base, over(old.tick_cpu_seconds),
               better="lower", note=f"of {new.ticks} and {old.ticks} ticks")
    report.add("frames recorded of those served", new.client.frames_recorded / n, "",
               note=f"{new.client.frames_recorded} of {n}; baseline rule {old.client.frames_recorded}")

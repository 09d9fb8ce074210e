"""The panel's Source "Open tracker" in real Blender: the capture session launches ``track`` as a subprocess in
the background (the UI is not held while MediaPipe loads), records every frame it streams, and reports a
tracker that cannot start in the panel's status."""
from __future__ import annotations

import sys
import time

import pytest

from tracker_fixtures import render_folder


@pytest.fixture(scope="module")
def tum(tmp_path_factory):
    return render_folder(tmp_path_factory, "blender_tum", frames=3)


def _run(session, blender, limit=120):
    deadline = time.monotonic() + limit
    while session.step(blender.context):
        assert time.monotonic() < deadline, "stream never ended"
        time.sleep(0.02)
    return session.stop()


@pytest.mark.blender
def test_open_tracker_streams_into_a_capture_session(blender, tum, tmp_path):
    import kinect_mocap
    from kinect_mocap.blender.ops_capture import CaptureSession
    from kinect_mocap.core import take
    kinect_mocap.register()
    try:
        s = blender.context.scene.kinect_mocap
        s.source, s.tracker_source, s.tracker_python = 'TRACKER', str(tum), sys.executable
        s.record_dir = str(tmp_path / "takes")
        session = CaptureSession(blender.context)
        # Nothing waited for: the session is back before the tracker (MediaPipe loads for seconds) listens.
        assert session.client.state == "connecting"
        status = _run(session, blender)
        recorded = take.read_take(session.record)
        assert len(recorded.frames) == 3 and session.frames == 3, status
        assert recorded.header.extra["tracker"]["tracker"] == "kinect_mocap.tracker"
        assert all(f.users for f in recorded.frames)

        # A source the tracker cannot open: its own line, in the status
        s.tracker_source = str(tmp_path / "missing.mp4")
        bad = CaptureSession(blender.context)
        _run(bad, blender)
        assert "missing.mp4" in s.status and "no such video file" in s.status, s.status
    finally:
        kinect_mocap.unregister()

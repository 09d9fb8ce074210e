"""Raw recording beside the take (issue 9 item 7): the helper, on a live device (OpenNI2's own Dummy
driver), also writes the raw depth and colour to an .oni through OpenNI2's recorder; that .oni then
plays back through the helper. Real builds, real OpenNI2, real sockets; the skeletons come from the
NiTE2 TEST DOUBLE (libFakeNiTE2.so), not NiTE2."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from test_native_helper import (Run, build, dummy_depth, expected_preview, fake_nite, helper,  # noqa: F401
                                run_to_end)
from kinect_mocap.capture import openni
from kinect_mocap.core import take as T

CLI = Path(sys.executable).parent / "kinect-mocap"


def test_a_live_device_is_recorded_raw_and_plays_back_through_the_helper(helper, fake_nite, tmp_path):
    raw = tmp_path / "take.oni"
    take_path = tmp_path / "take.kmt"
    client, code, err = run_to_end(helper, "--device", "Dummy", "--nite", fake_nite, "--max-frames", 24,
                                   "--preview-every", 0, "--record-oni", raw, record=take_path)
    assert code == 0, err
    assert f"recording the raw depth and colour to {raw}" in err and "raw recording written" in err
    assert T.read_take(take_path).complete and client.frames_received == 24
    info = openni.oni_info(raw)
    depth, color = info.stream("depth"), info.stream("color")
    assert depth.mode == openni.VideoMode("DEPTH_1_MM", 320, 240, 30)
    assert color.mode == openni.VideoMode("RGB888", 320, 240, 30)
    assert 12 <= depth.frames <= 24 and color.frames >= 1

    # Played back, the raw depth is the Dummy driver's, pixel for pixel (every preview, at full rate).
    previews_path = tmp_path / "previews.kmt"
    back, code, err = run_to_end(helper, "--oni", raw, "--preview-every", 1, record=previews_path)
    assert code == 0, err
    previews = [im for im in T.read_take(previews_path, load_images=True).images if im.kind == "depth"]
    assert len(previews) == depth.frames
    # The recorder counts time from its first frame: find each frame's Dummy frame id by content.
    dummies = {k: expected_preview(dummy_depth(k), 160) for k in range(1, 120)}
    ids = [next((k for k, want in dummies.items() if np.array_equal(im.pixels, want)), None) for im in previews]
    assert None not in ids, ids
    assert np.all(np.diff(ids) == 1), ids                      # consecutive: no frame lost or repeated
    assert np.all(np.diff([im.timestamp_us for im in previews]) == 33000)

    # And tracked again (the test double here), one skeleton frame per recorded depth frame.
    tracked_path = tmp_path / "tracked_again.kmt"
    again, code, err = run_to_end(helper, "--oni", raw, "--nite", fake_nite, record=tracked_path)
    assert code == 0, err
    again_take = T.read_take(tracked_path)
    assert again_take.complete and len(again_take.frames) == depth.frames
    assert again_take.user_ids() and again_take.header.source == f"oni:{raw.resolve()}"


def test_record_oni_refusals(helper, tmp_path):
    existing = tmp_path / "there.oni"
    existing.write_bytes(b"keep me")
    run = subprocess.run([str(helper), "--device", "Dummy", "--port", "0", "--record-oni", str(existing)],
                         capture_output=True, text=True, timeout=30)
    assert run.returncode == 2 and "already exists" in run.stderr
    assert existing.read_bytes() == b"keep me"
    run = subprocess.run([str(helper), "--oni", str(existing), "--port", "0", "--record-oni", str(tmp_path / "x.oni")],
                         capture_output=True, text=True, timeout=30)
    assert run.returncode == 2 and "--record-oni applies to --device sources only" in run.stderr


def test_record_command_keeps_the_raw_oni_beside_the_take(helper, fake_nite, tmp_path):
    if not CLI.exists():
        pytest.skip(f"console script not installed at {CLI} (run make setup)")
    env = {**os.environ, "KINECT_MOCAP_HELPER": str(helper)}
    out = tmp_path / "session.kmt"
    run = subprocess.run([str(CLI), "record", "Dummy", "--out", str(out), "--raw", "--nite", str(fake_nite),
                          "--max-frames", "15", "-q"], capture_output=True, text=True, timeout=120, env=env)
    assert run.returncode == 0, run.stderr
    raw = out.with_suffix(".oni")
    assert run.stdout.split() == [str(out), str(raw)]
    take = T.read_take(out)
    assert take.complete and len(take.frames) == 15
    info = subprocess.run([str(CLI), "oni-info", str(raw)], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    lines = info.stdout.splitlines()
    assert lines[0].startswith(f"{raw}: recorded from")
    frames = openni.oni_info(raw).stream("depth").frames
    assert f"  depth: DEPTH_1_MM 320x240 at 30 fps, {frames} frames" in lines
    assert any(line.startswith("  color: RGB888 320x240 at 30 fps, ") for line in lines)


def test_the_capture_panel_keeps_the_raw_oni_beside_the_take(blender, helper, fake_nite, tmp_path, monkeypatch):
    """The Session panel's 'Raw depth beside the take' with the Capture helper on a live device
    (OpenNI2's Dummy; skeletons from the NiTE2 TEST DOUBLE): the take and TAKE.oni side by side."""
    import time

    import kinect_mocap
    from kinect_mocap.blender.ops_capture import CaptureSession
    monkeypatch.setenv("KINECT_MOCAP_HELPER", str(helper))
    kinect_mocap.register()
    try:
        s = blender.context.scene.kinect_mocap
        s.source, s.device, s.nite_path = 'HELPER', "Dummy", str(fake_nite)
        s.record_dir = str(tmp_path / "takes")
        blender.context.scene.kinect_mocap_session.record_raw = True
        session = CaptureSession(blender.context)
        deadline = time.monotonic() + 60
        while session.client.frames_recorded < 20:
            assert session.step(blender.context), session.client.message
            assert time.monotonic() < deadline, "no frames from the Dummy device"
            time.sleep(1 / 60)
        session.stop()
        raw = session.record.with_suffix(".oni")
        assert session.helper.returncode == 0, session.helper.stderr_tail()
        take = T.read_take(session.record)
        assert take.complete and len(take.frames) >= 20
        info = openni.oni_info(raw)
        assert info.stream("depth").frames >= 15 and info.stream("color") is not None
    finally:
        kinect_mocap.unregister()


def test_record_command_tracks_an_oni_to_its_end(helper, fake_nite, tmp_path):
    if not CLI.exists():
        pytest.skip(f"console script not installed at {CLI} (run make setup)")
    from test_native_helper import depth_frames, write_depth_oni
    oni = write_depth_oni(tmp_path / "short.oni", depth_frames(13))
    env = {**os.environ, "KINECT_MOCAP_HELPER": str(helper)}
    out = tmp_path / "tracked.kmt"
    run = subprocess.run([str(CLI), "record", str(oni), "--out", str(out), "--nite", str(fake_nite)],
                         capture_output=True, text=True, timeout=120, env=env)
    assert run.returncode == 0, run.stderr
    take = T.read_take(out, strict=True)
    assert take.complete and len(take.frames) == 13 and take.header.source == f"oni:{oni.resolve()}"
    assert "13 frames from oni " in run.stderr
    refused = subprocess.run([str(CLI), "record", str(oni), "--out", str(tmp_path / "x.kmt"), "--raw"],
                             capture_output=True, text=True, timeout=60, env=env)
    assert refused.returncode == 2 and refused.stderr.count("\n") == 1 and "--raw needs a device SOURCE" in refused.stderr

"""``kinect-mocap track`` on all four source kinds (a TUM folder and a video rendered here by real Blender, an
``.oni`` written here and played by Debian's OpenNI2), the stream through StreamClient into a live capture
pipeline, bake from a video, and every bad input with its own exit status."""
from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from kinect_mocap.core import take as T
from kinect_mocap.tracker import sources as S
from tracker_fixtures import render_folder

REPO = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "kinect_mocap.cli"]
ENV = dict(os.environ, PYTHONPATH=str(REPO / "addon"))


def track(*args, timeout=180):
    run = subprocess.run(CLI + ["track", *map(str, args)], capture_output=True, text=True, timeout=timeout, env=ENV)
    return run.returncode, run.stderr


def error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if "kinect-mocap track: error:" in ln]
    assert len(lines) == 1, err
    return lines[0]


@pytest.fixture(scope="module")
def tum(tmp_path_factory):
    return render_folder(tmp_path_factory, "tum", frames=4)


def test_tum_folder_to_a_take_with_timestamps_floor_previews_and_settings(tum, tmp_path):
    out = tmp_path / "t.kmt"
    code, err = track(tum, "--out", out, "--preview-every", 2)
    assert code == 0, err
    assert "done: 4 frames tracked (4 with the performer), 0 skipped, 0 dropped" in err
    take = T.read_take(out, load_images=True)
    assert take.complete and len(take.frames) == 4
    truth = json.loads((tum / "truth.json").read_text())
    assert [f.timestamp_us for f in take.frames] == [int(round(t * 1e6)) for t in truth["timestamps_s"]]
    assert all(f.users and f.users[0].tracked and f.users[0].user_id == 1 for f in take.frames)
    # the floor from depth: the rendered floor's height, normal up
    f = take.frames[0]
    assert f.floor_confidence > 0 and f.floor_normal[1] > 0.98
    assert f.floor_point_mm[1] == pytest.approx(truth["floor_point_mm"][1], abs=40)
    kinds = sorted({im.kind for im in take.images})
    assert kinds == ["color", "depth"] and len(take.images) == 4 and take.images[0].width == 160
    extra = take.header.extra
    assert extra["tracker"]["mode"] == "depth" and "model_complexity=1" in extra["tracker"]["model"]
    assert extra["source_kind"] == "tum" and extra["camera"] == "camera.json"
    assert take.header.source.startswith("tum:")
    # --every 2 --max-frames 1: one tracked, the skipped ones counted
    code, err = track(tum, "--out", tmp_path / "e.kmt", "--every", 2, "--max-frames", 2, "-q")
    assert code == 0 and "2 frames tracked" in err and "1 skipped" in err, err


def _write_video(path, frames_rgb, fps=30.0):
    import cv2
    h, w = frames_rgb[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    assert vw.isOpened()
    for f in frames_rgb:
        vw.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    vw.release()
    return path


def _rgb_frames(folder):
    import cv2
    names = [ln.split()[1] for ln in (folder / "rgb.txt").read_text().splitlines() if ln and not ln.startswith("#")]
    return [cv2.cvtColor(cv2.imread(str(folder / n)), cv2.COLOR_BGR2RGB) for n in names]


def test_a_video_is_tracked_monocular_and_baked(tum, tmp_path):
    frames = _rgb_frames(tum)
    # 12 frames at 24 fps: the take keeps the video's own timing
    video = _write_video(tmp_path / "dance.mp4", [frames[i % len(frames)] for i in range(12)], fps=24.0)
    out = tmp_path / "dance.kmt"
    code, err = track(video, "--out", out, "--hfov", 62.7)
    assert code == 0, err
    take = T.read_take(out)
    assert len(take.frames) == 12 and take.header.extra["tracker"]["mode"] == "monocular"
    steps = np.diff([f.timestamp_us for f in take.frames])
    assert np.allclose(steps, 1e6 / 24, atol=2)
    assert take.header.nominal_fps == pytest.approx(24.0)
    assert sum(bool(f.users) for f in take.frames) >= 10
    assert not any(im.kind == "depth" for im in T.read_take(out, load_images=True).images)
    bvh = tmp_path / "dance.bvh"
    run = subprocess.run(CLI + ["bake", str(out), "--bvh", str(bvh)], capture_output=True, text=True, timeout=300,
                         env=ENV)
    assert run.returncode == 0, run.stderr
    frame_time = re.search(r"Frame Time:\s*([\d.]+)", bvh.read_text())
    assert frame_time and float(frame_time.group(1)) == pytest.approx(1 / 24, abs=1e-6)


def test_an_oni_with_colour_and_depth_of_different_sizes(tum, tmp_path):
    pytest.importorskip("mediapipe")
    from kinect_mocap.capture import openni
    try:
        openni.openni_version()
    except openni.OpenNIError as exc:
        pytest.skip(str(exc))
    from test_native_helper import write_depth_oni
    rgb = np.array(_rgb_frames(tum)[:2])
    import cv2
    depth_full = [cv2.imread(str(tum / "depth" / n), cv2.IMREAD_ANYDEPTH) for n in ("000000.png", "000001.png")]
    # 640x480 colour with 320x240 depth (mm), same field of view: depth is mapped onto the colour grid
    depth = np.array([(d[::2, ::2].astype(np.float64) / 5.0).astype(np.uint16) for d in depth_full])
    oni = write_depth_oni(tmp_path / "two.oni", depth, fps=5, hfov=1.0226, vfov=0.7966, color=rgb)
    out = tmp_path / "oni.kmt"
    code, err = track(oni, "--out", out)
    assert code == 0, err
    take = T.read_take(out, load_images=True)
    extra = take.header.extra
    assert extra["source_kind"] == "oni" and extra["depth"]["width"] == 320 and extra["color"]["width"] == 640
    dropped = int(err.split(" dropped by the source")[0].rsplit(", ", 1)[1])
    assert len(take.frames) + dropped == 2 and len(take.frames) >= 1
    assert extra["tracker"]["mode"] == "depth" and all(f.users for f in take.frames)
    z = take.frames[0].users[0].positions_mm[:, 2]
    truth = np.array(json.loads((tum / "truth.json").read_text())["positions_mm"])
    assert np.nanmedian(np.abs(z - truth[take.frames[0].frame_index - 1][:, 2])) < 100


def test_the_stream_reaches_a_live_capture_pipeline(tum, tmp_path):
    from kinect_mocap.capture.client import ENDED, StreamClient
    from kinect_mocap.capture.tracker_process import TrackerProcess
    from kinect_mocap.core import pipeline
    proc = TrackerProcess(str(tum), python=sys.executable)
    proc.start()
    record = tmp_path / "live.kmt"
    client = proc.connect(recorder=record)
    try:
        assert client.wait_for_frames(4, timeout=120), client.message
        client.join(timeout=30)
        assert client.state == ENDED, client.message
        assert proc.wait(30) == 0, proc.stderr_tail()
        frames = client.drain()
        live = pipeline.LivePipeline()
        for f in frames:
            u = f.users[0]
            live.push(f.timestamp_us * 1e-6, np.asarray(u.positions_mm, float), np.asarray(u.confidence, float))
        assert len(frames) == 4 and client.header.extra["tracker"]["tracker"] == "kinect_mocap.tracker"
        assert live.calibration_progress > 0
    finally:
        client.close()
        proc.stop()
    assert len(T.read_take(record).frames) == 4


# -- bad input: one line, a distinct exit status, the frames already tracked kept --------------------------

def _tum_copy(tum, tmp_path, name="bad"):
    return Path(shutil.copytree(tum, tmp_path / name))


def test_bad_inputs_each_have_their_own_exit_status(tum, tmp_path):
    garbage = tmp_path / "garbage.mp4"
    garbage.write_bytes(b"not a video" * 100)
    cases = {}
    cases["missing video"] = (track(tmp_path / "none.mp4", "--out", tmp_path / "a.kmt"), S.EXIT_BAD_VIDEO, "none.mp4")
    cases["garbage video"] = (track(garbage, "--out", tmp_path / "b.kmt"), S.EXIT_BAD_VIDEO, "garbage.mp4")
    cases["no webcam"] = (track("9", "--out", tmp_path / "c.kmt"), S.EXIT_NO_DEVICE, "webcam 9")
    cases["no device"] = (track("usb://no-such-sensor", "--out", tmp_path / "d.kmt"), S.EXIT_NO_DEVICE,
                          "usb://no-such-sensor")
    bad_oni = tmp_path / "bad.oni"
    bad_oni.write_bytes(b"NI10" + b"\0" * 100)
    cases["bad oni"] = (track(bad_oni, "--out", tmp_path / "e.kmt"), S.EXIT_BAD_ONI, "bad.oni")
    nodepth = _tum_copy(tum, tmp_path, "nodepth")
    (nodepth / "depth.txt").unlink()
    cases["no depth.txt"] = (track(nodepth, "--out", tmp_path / "f.kmt"), S.EXIT_BAD_FOLDER, "depth.txt")
    missing = _tum_copy(tum, tmp_path, "missing")
    (missing / "rgb" / "000002.png").unlink()
    cases["missing frame"] = (track(missing, "--out", tmp_path / "g.kmt"), S.EXIT_BAD_FOLDER, "000002.png")
    shifted = _tum_copy(tum, tmp_path, "shifted")
    lines = (shifted / "depth.txt").read_text().splitlines()
    lines = [ln if ln.startswith("#") or not ln else f"{float(ln.split()[0]) + 0.5:.6f} {ln.split()[1]}"
             for ln in lines]
    (shifted / "depth.txt").write_text("\n".join(lines) + "\n")
    cases["mismatched frames"] = (track(shifted, "--out", tmp_path / "h.kmt"), S.EXIT_BAD_FOLDER, "no depth frame")
    badcam = _tum_copy(tum, tmp_path, "badcam")
    (badcam / "camera.json").write_text('{"fx": "wide"}')
    cases["bad camera.json"] = (track(badcam, "--out", tmp_path / "i.kmt"), S.EXIT_BAD_FOLDER, "camera.json")
    exists = tmp_path / "exists.kmt"
    exists.write_bytes(b"keep me")
    cases["existing take"] = (track(tum, "--out", exists), S.EXIT_USAGE, "already exists")
    cases["no output"] = (track(tum), S.EXIT_USAGE, "--out")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        cases["port in use"] = (track(tum, "--port", s.getsockname()[1]), S.EXIT_PORT_IN_USE, "cannot listen")
    for name, ((code, err), want, says) in cases.items():
        assert code == want, (name, code, err)
        assert says in error_line(err), (name, err)
    assert exists.read_bytes() == b"keep me"
    assert len(set(S.EXIT_MEANINGS)) == len(S.EXIT_MEANINGS)


@pytest.mark.parametrize("damage, code, says", [
    ("corrupt", S.EXIT_CORRUPT_IMAGE, "not a decodable image"),
    ("small depth", S.EXIT_DEPTH_SIZE, "depth is 320x240 but its colour frame"),
])
def test_a_bad_frame_part_way_keeps_the_frames_already_tracked(tum, tmp_path, damage, code, says):
    folder = _tum_copy(tum, tmp_path)
    if damage == "corrupt":
        png = folder / "rgb" / "000002.png"
        png.write_bytes(png.read_bytes()[:200])
    else:
        import cv2
        d = cv2.imread(str(folder / "depth" / "000002.png"), cv2.IMREAD_ANYDEPTH)
        cv2.imwrite(str(folder / "depth" / "000002.png"), d[::2, ::2])
    out = tmp_path / "kept.kmt"
    got, err = track(folder, "--out", out)
    assert got == code, err
    assert says in error_line(err) and "000002.png" in error_line(err)
    # MediaPipe's start-up log (its C++ side, straight to fd 2) does not surround the error
    assert not [ln for ln in err.splitlines() if "XNNPACK" in ln or "inference_feedback_manager" in ln], err
    take = T.read_take(out)
    assert len(take.frames) == 2 and all(f.users for f in take.frames)
    assert not take.complete and "000002.png" in take.interrupted


def test_a_source_that_blocks_is_given_up_by_the_watchdog_and_the_take_kept(tum, tmp_path):
    folder = _tum_copy(tum, tmp_path)
    png = folder / "rgb" / "000002.png"
    png.unlink()
    os.mkfifo(png)          # reading it blocks forever, like a hung driver
    out = tmp_path / "stalled.kmt"
    t0 = time.monotonic()
    code, err = track(folder, "--out", out, "--stall-timeout", 2)
    assert code == S.EXIT_RUNTIME, err
    assert time.monotonic() - t0 < 60
    assert "no progress for 2 s" in error_line(err)
    take = T.read_take(out)
    assert len(take.frames) == 2 and not take.complete and "no progress for 2 s" in take.interrupted


def test_devices_lists_cameras_and_where_nite2_was_looked_for(tmp_path):
    nite = tmp_path / "NiTE" / "libNiTE2.so"
    env = dict(ENV, KINECT_MOCAP_NITE2=str(nite))
    run = subprocess.run(CLI + ["devices", "--json", "--no-webcams"], capture_output=True, text=True, timeout=60,
                         env=env)
    assert run.returncode == 0, run.stderr
    r = json.loads(run.stdout)
    assert "devices" in r["openni2"] and r["nite2"]["found"] is None
    looked = {e["path"]: e for e in r["nite2"]["looked"]}
    assert looked[str(nite)]["from"] == "$KINECT_MOCAP_NITE2" and not looked[str(nite)]["exists"]
    text = subprocess.run(CLI + ["devices", "--no-webcams"], capture_output=True, text=True, timeout=60, env=env)
    assert "NiTE2: not found" in text.stdout and str(nite) in text.stdout

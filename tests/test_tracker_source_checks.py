"""Bad TUM folders and bad ``track`` options found by trying them (session 7 audit): each is one line and a
distinct exit status, never a traceback, and none is silently accepted. Small self-made folders, no MediaPipe
(the checks run before the model loads)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kinect_mocap.tracker import sources as S

cv2 = pytest.importorskip("cv2")

REPO = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "kinect_mocap.cli"]
ENV = dict(os.environ, PYTHONPATH=str(REPO / "addon"))
CAMERA = {"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480, "depth_scale": 5000.0}


def tum_folder(root: Path, n=3, camera=CAMERA) -> Path:
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rgb, depth = ["# rgb"], ["# depth"]
    for i in range(n):
        cv2.imwrite(str(root / "rgb" / f"{i:06d}.png"), np.full((480, 640, 3), 40 * i, np.uint8))
        cv2.imwrite(str(root / "depth" / f"{i:06d}.png"), np.full((480, 640), 10000, np.uint16))
        rgb.append(f"{1 + i / 30:.6f} rgb/{i:06d}.png")
        depth.append(f"{1 + i / 30:.6f} depth/{i:06d}.png")
    (root / "rgb.txt").write_text("\n".join(rgb) + "\n")
    (root / "depth.txt").write_text("\n".join(depth) + "\n")
    if camera is not None:
        (root / "camera.json").write_text(camera if isinstance(camera, str) else json.dumps(camera))
    return root


def refused(folder, code=S.EXIT_BAD_FOLDER) -> str:
    with pytest.raises(S.SourceError) as exc:
        S.open_source(str(folder))
    assert exc.value.code == code, str(exc.value)
    assert "\n" not in str(exc.value)
    return str(exc.value)


@pytest.mark.parametrize("text, says", [
    ('{"fx": NaN, "fy": 525, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}', "fx must be a finite"),
    ('{"fx": 525, "fy": 525, "cx": Infinity, "cy": 239.5, "width": 640, "height": 480}', "cx must be a finite"),
    ('{"fx": 0, "fy": 0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}', "fx must be > 0"),
    ('{"fx": -525, "fy": 525, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}', "fx must be > 0"),
    ('{"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5, "width": 0, "height": 480}', "width must be > 0"),
    ('{"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480, "depth_scale": "inf"}',
     "depth_scale must be a finite"),
    ('{"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5, "width": 1e999, "height": 480}', "camera.json"),
])
def test_a_camera_json_no_camera_can_have_is_refused_naming_the_field(tmp_path, text, says):
    assert says in refused(tum_folder(tmp_path / "f", camera=text))


def test_a_camera_json_that_is_a_folder_is_refused_not_ignored(tmp_path):
    folder = tum_folder(tmp_path / "f", camera=None)
    (folder / "camera.json").mkdir()
    assert "camera.json" in refused(folder)


def test_a_listed_frame_that_is_a_folder_is_missing_not_a_corrupt_image(tmp_path):
    folder = tum_folder(tmp_path / "f")
    text = (folder / "rgb.txt").read_text().replace("rgb/000001.png", "rgb")
    (folder / "rgb.txt").write_text(text)
    assert "lists rgb (t = 1.033333), which is missing" in refused(folder)


def test_a_listing_out_of_time_order_is_read_in_time_order(tmp_path):
    folder = tum_folder(tmp_path / "f")
    for name in ("rgb.txt", "depth.txt"):
        lines = (folder / name).read_text().splitlines()
        (folder / name).write_text("\n".join(lines[:1] + lines[:0:-1]) + "\n")
    src = S.open_source(str(folder))
    ts = [f.timestamp_s for f in src.frames()]
    assert ts == sorted(ts) and len(ts) == 3
    assert [int(f.rgb[0, 0, 0]) for f in S.open_source(str(folder)).frames()] == [0, 40, 80]


def test_two_frames_at_one_timestamp_or_a_nan_timestamp_are_refused(tmp_path):
    folder = tum_folder(tmp_path / "dup")
    (folder / "rgb.txt").write_text("1.0 rgb/000000.png\n1.0 rgb/000001.png\n")
    assert "same timestamp" in refused(folder)
    folder = tum_folder(tmp_path / "nan")
    (folder / "rgb.txt").write_text("nan rgb/000000.png\n")
    assert "line 1" in refused(folder)


def track(*args):
    run = subprocess.run(CLI + ["track", *map(str, args)], capture_output=True, text=True, timeout=120, env=ENV)
    return run.returncode, run.stderr


@pytest.mark.parametrize("option, says", [
    (["--hfov", "nan"], "--hfov nan"), (["--hfov", "0"], "--hfov 0"), (["--hfov", "200"], "--hfov 200"),
    (["--port", "99999"], "--port 99999"), (["--port", "-1"], "--port -1"),
    (["--stall-timeout", "0"], "--stall-timeout 0"), (["--preview-every", "-1"], "--preview-every -1"),
    (["--preview-width", "-5"], "--preview-width -5"),
])
def test_an_option_out_of_range_is_one_line_and_exit_2(tmp_path, option, says):
    folder = tum_folder(tmp_path / "f")
    code, err = track(folder, "--out", tmp_path / "t.kmt", *option)
    assert code == S.EXIT_USAGE, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and says in lines[0] and "Traceback" not in err, err
    assert not (tmp_path / "t.kmt").exists()


def test_a_take_cut_short_by_a_bad_frame_reads_as_interrupted_and_keeps_its_frames(tmp_path):
    pytest.importorskip("mediapipe")
    from kinect_mocap.core import take as T
    folder = tum_folder(tmp_path / "f")
    png = folder / "rgb" / "000001.png"
    png.write_bytes(png.read_bytes()[:100])
    out = tmp_path / "cut.kmt"
    code, err = track(folder, "--out", out, "-q")
    assert code == S.EXIT_CORRUPT_IMAGE, err
    take = T.read_take(out)
    # before: closed with an end record, so a take the failure cut short read as a clean, complete one
    assert len(take.frames) == 1 and not take.complete
    assert "000001.png" in take.interrupted and "not a decodable image" in take.interrupted


def test_a_webcam_index_with_no_camera_is_exactly_one_line():
    code, err = track("9", "--port", "0")
    assert code == S.EXIT_NO_DEVICE, err
    # before: OpenCV's own WARN / ERROR lines for each backend it tried came first
    assert [ln for ln in err.splitlines() if ln.strip()] == [
        "kinect-mocap track: error: webcam 9: OpenCV cannot open it (no camera at that index?)"], err


def test_a_port_in_use_is_one_line_before_the_source_or_the_model_is_opened(tmp_path):
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        code, err = track(tum_folder(tmp_path / "f"), "--port", port)
    assert code == S.EXIT_PORT_IN_USE, err
    # before: MediaPipe was loaded first, its INFO / W0000 log lines around the error line
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and f"cannot listen on 127.0.0.1:{port}" in lines[0], err


def test_a_video_cut_off_part_way_is_tracked_to_its_end_with_a_warning(tmp_path):
    path = tmp_path / "full.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (64, 48))
    assert vw.isOpened()
    for i in range(20):
        vw.write(np.random.default_rng(i).integers(0, 255, (48, 64, 3), dtype=np.uint8))
    vw.release()
    full = S.open_source(str(path))
    assert len(list(full.frames())) == 20 and full.warning is None
    cut = tmp_path / "cut.avi"
    cut.write_bytes(path.read_bytes()[:len(path.read_bytes()) // 2])
    src = S.open_source(str(cut))
    n = len(list(src.frames()))
    # before: the cut-off file ended as cleanly as a whole one, nothing said
    assert 0 < n < 15 and src.warning == f"{cut}: its header says 20 frames, {n} decoded (a truncated or damaged file?)"


# -- a variable-frame-rate video (issue 7 item 5), written here: OpenCV writes a constant rate, so its mp4's
# sample-duration table (stts) is replaced by one duration per frame ------------------------------------------

def _mp4_boxes(buf):
    import struct
    out, a = [], 0
    while a < len(buf):
        size, typ = struct.unpack(">I4s", buf[a:a + 8])
        out.append((typ, buf[a + 8:a + size]))
        a += size
    return out


def _mp4_rewrite(typ, payload, durations):
    import struct
    if typ == b"stts":
        payload = struct.pack(">II", 0, len(durations)) + b"".join(struct.pack(">II", 1, d) for d in durations)
    elif typ == b"mdhd" and payload[0] == 0:
        payload = payload[:16] + struct.pack(">I", sum(durations)) + payload[20:]
    elif typ in (b"moov", b"trak", b"mdia", b"minf", b"stbl"):
        # the edit list (edts) would cut the track at its old length
        payload = b"".join(_mp4_rewrite(t, p, durations) for t, p in _mp4_boxes(payload) if t != b"edts")
    return struct.pack(">I4s", 8 + len(payload), typ) + payload


def write_vfr_mp4(path, frames_rgb, steps_ms):
    """An mp4 whose frame i lasts steps_ms[i]: frame i is shown at sum(steps_ms[:i])."""
    import struct
    h, w = frames_rgb[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (w, h))
    assert vw.isOpened()
    for f in frames_rgb:
        vw.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    vw.release()
    buf = path.read_bytes()
    top = _mp4_boxes(buf)
    names = [t for t, _ in top]
    assert names.index(b"moov") > names.index(b"mdat")        # so mdat's sample offsets stay as they are
    i = buf.index(b"mdhd")
    scale = struct.unpack(">I", buf[i + 16:i + 20])[0]
    durations = [int(round(ms * scale / 1000)) for ms in steps_ms]
    path.write_bytes(b"".join(_mp4_rewrite(t, p, durations) if t == b"moov" else
                              struct.pack(">I4s", 8 + len(p), t) + p for t, p in top))
    return path


STUTTER_MS = [33, 33, 33, 100, 33, 33, 66, 33]


def test_a_variable_frame_rate_video_keeps_each_frames_own_time(tmp_path):
    frames = [np.full((48, 64, 3), 20 * i, np.uint8) for i in range(len(STUTTER_MS))]
    src = S.open_source(str(write_vfr_mp4(tmp_path / "phone.mp4", frames, STUTTER_MS)))
    got = [round(f.timestamp_s * 1000) for f in src.frames()]
    assert got == [sum(STUTTER_MS[:i]) for i in range(len(STUTTER_MS))]


def test_a_variable_frame_rate_video_is_tracked_and_baked_at_its_true_timing(tmp_path_factory, tmp_path):
    """``kinect-mocap track phone.mp4 --out phone.kmt && kinect-mocap bake phone.kmt``: the take holds the video's
    own times, and the bake spans the video's duration (not frame count / average rate)."""
    import re
    from kinect_mocap.core import take as T
    from tracker_fixtures import render_folder
    folder = render_folder(tmp_path_factory, "vfr", frames=4, depth=False)
    names = sorted((folder / "rgb").iterdir())
    frames = [cv2.cvtColor(cv2.imread(str(names[i % len(names)])), cv2.COLOR_BGR2RGB) for i in range(len(STUTTER_MS))]
    video = write_vfr_mp4(tmp_path / "phone.mp4", frames, STUTTER_MS)
    out = tmp_path / "phone.kmt"
    code, err = track(video, "--out", out, "-q")
    assert code == 0, err
    want_ms = [sum(STUTTER_MS[:i]) for i in range(len(STUTTER_MS))]
    assert [round(f.timestamp_us / 1000) for f in T.read_take(out).frames] == want_ms
    bvh = tmp_path / "phone.bvh"
    run = subprocess.run(CLI + ["bake", str(out), "--bvh", str(bvh), "--fps", "30"], capture_output=True, text=True,
                         timeout=300, env=ENV)
    assert run.returncode == 0, run.stderr
    frames_baked = int(re.search(r"Frames:\s*(\d+)", bvh.read_text()).group(1))
    assert frames_baked == round(want_ms[-1] / 1000 * 30) + 1     # 364 ms at 30 fps: 12, not the 8 samples


def test_an_out_that_cannot_be_written_is_one_line_and_exit_2_before_any_work(tmp_path):
    if not Path("/proc/self").is_dir():
        pytest.skip("needs /proc (a folder no file can be created in, even by root)")
    code, err = track(tum_folder(tmp_path / "f"), "--out", "/proc/take.kmt")
    assert code == S.EXIT_USAGE, err
    # before: a FileNotFoundError traceback, after MediaPipe had loaded
    assert [ln for ln in err.splitlines() if ln.strip()] == [
        "kinect-mocap track: error: /proc/take.kmt: cannot be written (No such file or directory)"], err


def test_a_folder_wrong_from_its_first_frame_is_refused_at_open_and_leaves_no_take(tmp_path):
    folder = tum_folder(tmp_path / "f")
    for png in (folder / "depth").iterdir():
        cv2.imwrite(str(png), np.full((240, 320), 10000, np.uint16))
    assert "depth is 320x240 but its colour frame" in refused(folder, S.EXIT_DEPTH_SIZE)
    out = tmp_path / "t.kmt"
    code, err = track(folder, "--out", out)
    assert code == S.EXIT_DEPTH_SIZE, err
    # before: an empty take was left (so the rerun after fixing the folder met "already exists")
    assert not out.exists() and len([ln for ln in err.splitlines() if ln.strip()]) == 1, err
    sized = tum_folder(tmp_path / "g", camera=dict(CAMERA, width=320, height=240))
    assert "says 320x240, the images are 640x480" in refused(sized)


def test_a_video_opencv_opens_but_cannot_decode_is_refused_at_open_and_leaves_no_take(tmp_path):
    import struct
    path = tmp_path / "blank.mp4"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 15.0, (64, 48))
    for i in range(5):
        vw.write(np.random.default_rng(i).integers(0, 255, (48, 64, 3), dtype=np.uint8))
    vw.release()
    b = bytearray(path.read_bytes())
    i = b.find(b"mdat")
    size = struct.unpack(">I", b[i - 4:i])[0]
    b[i + 4:i - 4 + size] = bytes(size - 8)          # the container intact, every frame's data zeroed
    path.write_bytes(bytes(b))
    assert "no frame decodes" in refused(path, S.EXIT_BAD_VIDEO)
    out = tmp_path / "t.kmt"
    code, err = track(path, "--out", out)
    # before: found only after the model loaded, and an empty take was left behind
    assert code == S.EXIT_BAD_VIDEO and not out.exists(), err


def test_a_failure_before_any_frame_leaves_no_take(tmp_path, monkeypatch):
    from kinect_mocap.tracker import command, pose

    class BrokenAtOnce(S.Source):
        kind, description = "video", "video:fake"

        def frames(self):
            raise S.SourceError("fake: failed before its first frame", S.EXIT_RUNTIME)
            yield

    class Tracker:
        user_id = 1

        def __init__(self, *args, **kwargs):
            pass

        def settings(self):
            return {"tracker": "fake"}

        def close(self):
            pass

    monkeypatch.setattr(S, "open_source", lambda spec, **options: BrokenAtOnce())
    monkeypatch.setattr(pose, "PoseTracker", Tracker)
    monkeypatch.setattr(command.signal, "signal", lambda *args: None)    # pytest keeps its own Ctrl-C
    out = tmp_path / "t.kmt"
    assert command.main(["fake.mp4", "--out", str(out), "-q"]) == S.EXIT_RUNTIME
    assert not out.exists()


def test_a_python_without_opencv_gets_the_install_line_and_exit_13(tmp_path, monkeypatch):
    folder = tum_folder(tmp_path / "f")
    video = tmp_path / "v.mp4"
    video.write_bytes(b"\0" * 100)
    monkeypatch.setitem(sys.modules, "cv2", None)          # import cv2 now fails, as in a Python without it
    for spec in (folder, video, "0"):
        # before: ModuleNotFoundError from sources.py, a traceback and exit 1
        said = refused(spec, S.EXIT_NO_TRACKER)
        assert "OpenCV is not available" in said and "pip install" in said


def test_speed_plays_an_oni_slower_and_is_refused_elsewhere(tmp_path):
    from kinect_mocap.capture import openni
    try:
        openni.openni_version()
    except openni.OpenNIError as exc:
        pytest.skip(str(exc))
    import ctypes
    from test_native_helper import write_depth_oni
    depth = np.full((2, 48, 64), 2000, np.uint16)
    oni = write_depth_oni(tmp_path / "two.oni", depth, fps=30, color=np.zeros((2, 48, 64, 3), np.uint8))
    src = S.open_source(str(oni), oni_speed=0.25)
    try:
        got, size = ctypes.c_float(0.0), ctypes.c_int(ctypes.sizeof(ctypes.c_float))
        lib = src._streams._lib
        assert lib.oniDeviceGetProperty(src._streams._dev, 100, ctypes.byref(got), ctypes.byref(size)) == 0
        assert got.value == pytest.approx(0.25)     # OpenNI2's PLAYBACK_SPEED: a quarter of real time
        assert src.extra()["playback_speed"] == 0.25
    finally:
        src.close()
    for option, says in ((["--speed", "0"], "--speed 0: a playback speed is above 0"),
                         (["--speed", "nan"], "--speed nan")):
        code, err = track(oni, "--out", tmp_path / "t.kmt", *option)
        assert code == S.EXIT_USAGE and says in err, err
    code, err = track(tum_folder(tmp_path / "f"), "--out", tmp_path / "t.kmt", "--speed", "0.5")
    assert code == S.EXIT_USAGE and "--speed: only for an .oni recording" in err, err

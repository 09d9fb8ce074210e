"""The native capture helper (native/), end to end: real builds, real OpenNI2, real sockets.

The helper and the NiTE2 test double (libFakeNiTE2.so, NOT NiTE2: it derives a deterministic
skeleton from each depth frame) are built with cmake into a temporary directory. The recordings are
small uncompressed depth .oni files written here (``write_depth_oni``) and played by Debian's own
OpenNI2 file driver; live-device paths (depth + colour) run on OpenNI2's own Dummy driver. The
helper streams to ``kinect_mocap.capture.client.StreamClient``; the expected skeletons and previews
are computed from the same depth pixels with the double's and the downsampler's formulas.
"""
from __future__ import annotations

import os
import select
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from kinect_mocap.capture import helper_process as hp
from kinect_mocap.capture.client import StreamClient
from kinect_mocap.core import take as T

REPO = Path(__file__).resolve().parents[1]
NATIVE = REPO / "native"
OPENNI2_HEADER = Path("/usr/include/openni2/OniCAPI.h")

if not (shutil.which("cmake") and shutil.which("g++")):
    pytest.skip("cmake and g++ are needed to build the native helper", allow_module_level=True)
if not OPENNI2_HEADER.exists():
    pytest.skip(f"libopenni2-dev is not installed ({OPENNI2_HEADER} missing): apt-get install libopenni2-dev",
                allow_module_level=True)


# ----------------------------------------------------------------------------------------------
# An uncompressed depth .oni, record by record as OpenNI2's FileRecorder writes them
# (Source/Core/OniDataRecords.*, OniFileRecorder.cpp): file header "NI10" v1.0.1.0, then records
# of a 28-byte header {magic "NIR\0", type, node id, fields size (header included), payload size,
# u64 undo position}. The player needs the cropping and field-of-view properties to deliver frames.

_REC_INT, _REC_GENERAL, _REC_DATA_BEGIN, _REC_STATE_READY, _REC_NEW_DATA, _REC_END, _REC_NODE_ADDED = \
    0x03, 0x06, 0x08, 0x09, 0x0A, 0x0B, 0x0D


def _oni_record(rtype, node, fields=b"", payload=b"", undo=0):
    return struct.pack("<IIIIIQ", 0x0052494E, rtype, node, 28 + len(fields), len(payload), undo) + fields + payload


def _oni_string(text):
    raw = text.encode() + b"\0"
    return struct.pack("<I", len(raw)) + raw


def _oni_general(node, name, data, rtype=_REC_GENERAL):
    return _oni_record(rtype, node, _oni_string(name) + struct.pack("<I", len(data)) + data)


def _oni_int(node, name, value):
    return _oni_general(node, name, struct.pack("<Q", value), rtype=_REC_INT)


def _oni_node(node, name, node_type, pixel_format, oni_format, frames, fps, hfov, vfov, mirrored):
    n, h, w = frames.shape[:3]
    bpp = frames.dtype.itemsize * (frames.shape[3] if frames.ndim == 4 else 1)
    dt = int(round(1e6 / fps))
    out = _oni_record(_REC_NODE_ADDED, node, _oni_string(name) + struct.pack("<III", node_type, 0x454E4F4E, n)
                      + struct.pack("<QQQ", 0, dt * (n - 1), 0))          # codec "NONE": uncompressed
    out += _oni_general(node, "oniOriginalDevice", b"kinect_mocap test recording".ljust(256, b"\0"))
    out += _oni_int(node, "oniRequiredFrameSize", w * h * bpp)
    out += _oni_int(node, "xnIsGenerating", 1)
    if node_type == 2:
        out += _oni_int(node, "xnDeviceMaxDepth", 10000)
    out += _oni_int(node, "xnSupportedMapOutputModesCount", 1)
    out += _oni_general(node, "xnSupportedMapOutputModes", struct.pack("<III", w, h, fps))
    out += _oni_general(node, "xnMapOutputMode", struct.pack("<III", w, h, fps))
    out += _oni_general(node, "xnSupportedPixelFormats", struct.pack("<I", 1 << (pixel_format - 1)))
    out += _oni_int(node, "xnPixelFormat", pixel_format)
    out += _oni_int(node, "oniPixelFormat", oni_format)
    out += _oni_general(node, "xnFOV", struct.pack("<dd", hfov, vfov))
    out += _oni_int(node, "Cropping", 1)
    out += _oni_general(node, "xnCropping", struct.pack("<IHHHH", 0, 0, 0, w, h))
    out += _oni_int(node, "Mirror", 1)
    out += _oni_int(node, "xnMirror", int(mirrored))
    return out


def write_depth_oni(path, frames, fps=30, hfov=1.0226, vfov=0.7966, mirrored=False, color=None):
    """frames: (n, h, w) depth in mm -> an .oni OpenNI2 plays with frame ids 1..n, 1/fps s apart.
    ``color``: optional (n, h, w, 3) RGB8 frames, recorded as a second (image) node, each frame's
    record after its depth record, as OpenNI2's recorder interleaves them."""
    frames = np.ascontiguousarray(frames, "<u2")
    n = frames.shape[0]
    dt = int(round(1e6 / fps))
    nodes = [(1, frames)]
    out = bytearray(struct.pack("<4sBBHIQI", b"NI10", 1, 0, 1, 0, 2**64 - 1, 2 if color is not None else 1))
    out += _oni_node(1, "Depth", 2, 4, 100, frames, fps, hfov, vfov, mirrored)     # grayscale 16, DEPTH_1_MM
    if color is not None:
        color = np.ascontiguousarray(color, np.uint8)
        nodes.append((2, color))
        out += _oni_node(2, "Image", 3, 1, 200, color, fps, hfov, vfov, mirrored)  # RGB24, RGB888
    for node, _ in nodes:
        out += _oni_record(_REC_STATE_READY, node)
        out += _oni_record(_REC_DATA_BEGIN, node, struct.pack("<IQ", n, dt * (n - 1)))
    last = {node: 0 for node, _ in nodes}
    for i in range(n):
        for node, data in nodes:
            pos = len(out)
            out += _oni_record(_REC_NEW_DATA, node, struct.pack("<QI", dt * i, i + 1), data[i].tobytes(),
                               undo=last[node])
            last[node] = pos
    out += _oni_record(_REC_END, 0)
    Path(path).write_bytes(bytes(out))
    return Path(path)


def depth_frames(n, w=80, h=60):
    """Distinct frames with some zero (no reading) pixels, so some joints get confidence 0."""
    y, x = np.mgrid[0:h, 0:w]
    frames = np.empty((n, h, w), np.uint16)
    for i in range(n):
        d = 500 + 7 * i + (3 * x + 5 * y) % 200
        d[(x + y + i) % 11 == 0] = 0
        frames[i] = d
    return frames


# ----------------------------------------------------------------------------------------------
# The test double's skeleton (native/test_double/fake_nite2.cpp), from the same pixels.

def expected_users(depth, frame_index, started, n=None):
    """{user_id: (state, positions, confidence, orientations, orientation confidence)} for the
    frame with this index, the n-th the double read (default: n = frame_index, as in a recording);
    ``started`` maps user id -> the n at which the helper started tracking it."""
    h, w = depth.shape
    n = frame_index if n is None else n
    out = {}
    for uid in (1, 2):
        if uid == 2 and not 4 <= n <= 7:    # appears in the 4th frame, LOST in the 8th (the helper drops it)
            continue
        s = started[uid]
        state = 0 if n <= s else (1 if n == s + 1 else 2)
        j = np.arange(15)
        px, py = (5 * j + 3 * uid) % w, (4 * j + uid) % h
        z = depth[py, px].astype(np.float32)
        pos = np.stack([2 * (px - w // 2) + frame_index, 2 * (h // 2 - py) + uid, z], axis=1).astype(np.float32)
        half = np.float32(0.005) * np.float32(frame_index) * (j + 1).astype(np.float32)
        quat = np.stack([np.zeros(15), np.zeros(15), np.sin(half), np.cos(half)], axis=1).astype(np.float32)
        out[uid] = (state, pos, (z > 0).astype(np.float32), quat, np.full(15, 1.0 if state == 2 else 0.0, np.float32))
    return out


def expected_preview(depth, width):
    h, w = depth.shape
    pw = min(w, width)
    ph = max(1, (h * pw + w // 2) // w)
    ix = ((2 * np.arange(pw) + 1) * w) // (2 * pw)
    iy = ((2 * np.arange(ph) + 1) * h) // (2 * ph)
    return depth[np.ix_(iy, ix)]


# ----------------------------------------------------------------------------------------------
# Fixtures and running the helper

@pytest.fixture(scope="module")
def build(tmp_path_factory):
    out = tmp_path_factory.mktemp("native-build")
    cfg = subprocess.run(["cmake", "-S", str(NATIVE), "-B", str(out), "-DCMAKE_BUILD_TYPE=Release"],
                         capture_output=True, text=True)
    assert cfg.returncode == 0, cfg.stdout + cfg.stderr
    make = subprocess.run(["cmake", "--build", str(out), "-j2"], capture_output=True, text=True)
    assert make.returncode == 0, make.stdout + make.stderr
    return out


@pytest.fixture(scope="module")
def helper(build):
    return build / "kinect-mocap-helper"


@pytest.fixture(scope="module")
def fake_nite(build):
    return build / "libFakeNiTE2.so"


@pytest.fixture(scope="module")
def short_oni(tmp_path_factory):
    frames = depth_frames(13)
    return write_depth_oni(tmp_path_factory.mktemp("oni") / "short.oni", frames), frames


@pytest.fixture(scope="module")
def long_oni(tmp_path_factory):
    return write_depth_oni(tmp_path_factory.mktemp("oni") / "long.oni", depth_frames(400, 32, 24))


class Run:
    """A helper process and the port it listens on (read from its 'LISTENING host port' line)."""

    def __init__(self, helper, *args, timeout=15.0, env=None):
        self.proc = subprocess.Popen([str(helper), "--port", "0", *map(str, args)], stdin=subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env=None if env is None else {**os.environ, **env})
        self.port = None
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        line = self.proc.stdout.readline() if ready else ""
        if line.startswith("LISTENING"):
            self.port = int(line.split()[2])

    def finish(self, timeout=15.0):
        try:
            _, err = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
            raise AssertionError(f"helper did not exit within {timeout} s; stderr:\n{err}")
        return self.proc.returncode, err


def run_to_end(helper, *args, record=None):
    run = Run(helper, *args)
    assert run.port, f"helper did not start: {run.finish()}"
    client = StreamClient("127.0.0.1", run.port, buffer_frames=10000, recorder=record, record_images=True)
    assert client.join(30), "stream did not end"
    code, err = run.finish()
    return client, code, err


# ----------------------------------------------------------------------------------------------
# The stream

@pytest.mark.parametrize("library, version", [("libFakeNiTE2.so", "2.2.0.10"),
                                              ("libFakeNiTE2_Layout23.so", "2.3.0.10")])
def test_streams_every_frame_with_the_test_doubles_skeletons(helper, build, short_oni, tmp_path, library, version):
    oni, frames = short_oni
    take_path = tmp_path / "captured.kmt"
    client, code, err = run_to_end(helper, "--oni", oni, "--nite", build / library, "--preview-every", 4,
                                   "--preview-width", 40, record=take_path)
    assert code == 0, err
    assert client.state == "ended", client.message
    assert "NiTE2 TEST DOUBLE" in err and "end of the recording: 13 depth frames, 13 skeleton frames" in err
    h = client.header
    assert h.source == f"oni:{oni.resolve()}" and h.mirrored is False and h.nominal_fps == 30.0
    assert h.extra["tracker"] == f"NiTE {version}" and "test double" in h.extra["tracker_test_double"]
    assert (h.extra["depth_width"], h.extra["depth_height"]) == (80, 60)
    assert h.extra["depth_hfov_rad"] == pytest.approx(1.0226, abs=1e-6)

    got = client.drain()
    assert [f.frame_index for f in got] == list(range(1, 14))
    assert [f.timestamp_us for f in got] == [33333 * i for i in range(13)]
    started = {1: 1, 2: 4}       # the helper starts tracking a user on the frame NiTE flags it NEW
    for f, depth in zip(got, frames):
        want = expected_users(depth, f.frame_index, started)
        assert [u.user_id for u in f.users] == sorted(want), f.frame_index
        for u in f.users:
            state, pos, conf, quat, oconf = want[u.user_id]
            assert u.state == state, (f.frame_index, u.user_id)
            np.testing.assert_array_equal(u.positions_mm, pos)
            np.testing.assert_array_equal(u.confidence, conf)
            np.testing.assert_allclose(u.orientations, quat, rtol=0, atol=2e-7)
            np.testing.assert_array_equal(u.orientation_confidence, oconf)
        if f.frame_index % 2 == 0:
            np.testing.assert_array_equal(f.floor_point_mm, [0, -1000 - f.frame_index, 3000])
            np.testing.assert_array_equal(f.floor_normal, [0, 1, 0])
            assert f.floor_confidence == 0.5
        else:
            assert f.floor_point_mm is None
    assert any(0 < u.confidence.sum() < 15 for f in got for u in f.users), "no zero-depth joint was exercised"

    # The recorded take holds the same stream, previews included, and was closed cleanly.
    take = T.read_take(take_path, load_images=True)
    assert take.complete and len(take.frames) == 13
    assert [im.timestamp_us for im in take.images] == [33333 * i for i in (0, 4, 8, 12)]
    for im in take.images:
        assert (im.kind, im.width, im.height) == ("depth", 40, 30)
        np.testing.assert_array_equal(im.pixels, expected_preview(frames[im.timestamp_us // 33333], 40))


def test_without_nite_streams_depth_previews_only(helper, short_oni, tmp_path):
    oni, frames = short_oni
    take_path = tmp_path / "previews.kmt"
    client, code, err = run_to_end(helper, "--oni", oni, "--preview-every", 1, "--preview-width", 200,
                                   record=take_path)
    assert code == 0, err
    assert "depth previews only" in err
    assert client.state == "ended" and client.frames_received == 0
    assert client.header.extra["tracker"] == "none"
    take = T.read_take(take_path, load_images=True)
    assert take.complete and take.frames == [] and len(take.images) == 13
    for i, im in enumerate(take.images):      # never upsampled: full 80x60, every pixel as recorded
        assert (im.width, im.height) == (80, 60)
        np.testing.assert_array_equal(im.pixels, frames[i])


def test_max_frames_stops_cleanly(helper, fake_nite, long_oni):
    client, code, err = run_to_end(helper, "--oni", long_oni, "--nite", fake_nite, "--max-frames", 5)
    assert code == 0, err
    assert client.state == "ended" and client.frames_received == 5
    assert "--max-frames reached" in err


def test_client_disconnect_ends_the_helper_cleanly(helper, fake_nite, long_oni):
    run = Run(helper, "--oni", long_oni, "--nite", fake_nite, "--speed", 1)   # 13 s: still streaming
    assert run.port
    client = StreamClient("127.0.0.1", run.port)
    assert client.wait_for_frames(3, timeout=15)
    client.close()
    code, err = run.finish()
    assert code == 0, err
    assert "the client disconnected" in err


def test_sigterm_sends_the_end_record_and_exits_0(helper, fake_nite, long_oni):
    run = Run(helper, "--oni", long_oni, "--nite", fake_nite, "--speed", 1)
    client = StreamClient("127.0.0.1", run.port, buffer_frames=1000)
    assert client.wait_for_frames(3, timeout=15)
    run.proc.send_signal(signal.SIGTERM)
    code, err = run.finish()
    assert code == 0, err
    assert client.join(10) and client.state == "ended", client.message
    assert 3 <= client.frames_received < 400
    assert "stopped by a signal" in err


def test_speed_paces_a_recording_without_dropping_frames(helper, fake_nite, short_oni):
    # 13 frames 1/30 s apart at speed 0.25: 1.6 s from the first frame to the last. Only a lower
    # bound is asserted, with 1.2 s of slack for a late wake-up on the first frame (unpaced, the
    # whole stream takes some 50 ms; a busy machine is slower, never faster).
    run = Run(helper, "--oni", short_oni[0], "--nite", fake_nite, "--speed", 0.25)
    client = StreamClient("127.0.0.1", run.port, buffer_frames=100)
    assert client.wait_for_frames(1, timeout=15)
    first = time.monotonic()
    assert client.join(30)
    elapsed = time.monotonic() - first
    code, err = run.finish()
    assert code == 0 and client.state == "ended", err
    assert [f.frame_index for f in client.drain()] == list(range(1, 14))
    assert elapsed >= 0.4


# A tracker that hangs (the double on request): the helper's watchdog must end it, never the client.

def test_a_hung_tracker_is_given_up_with_exit_8(helper, fake_nite, short_oni):
    run = Run(helper, "--oni", short_oni[0], "--nite", fake_nite, "--stall-timeout", 1,
              env={"FAKE_NITE2_HANG_AT_FRAME": "5"})
    client = StreamClient("127.0.0.1", run.port, buffer_frames=100)
    code, err = run.finish()
    assert code == hp.EXIT_RUNTIME, err
    assert "the driver or NiTE2 has been blocked for" in err
    assert client.join(10) and client.state == "disconnected" and client.frames_received == 4   # no end record


def test_a_tracker_hung_at_the_end_of_a_recording_still_ends_cleanly(helper, fake_nite, short_oni):
    run = Run(helper, "--oni", short_oni[0], "--nite", fake_nite, env={"FAKE_NITE2_HANG_AT_EOF": "1"})
    client = StreamClient("127.0.0.1", run.port, buffer_frames=100)
    code, err = run.finish()
    assert code == 0, err
    assert "end of the recording while the driver was blocked" in err
    assert client.join(10) and client.state == "ended" and client.frames_received == 13


def test_sigterm_ends_a_hung_tracker_with_an_end_record(helper, fake_nite, short_oni):
    run = Run(helper, "--oni", short_oni[0], "--nite", fake_nite, env={"FAKE_NITE2_HANG_AT_FRAME": "3"})
    client = StreamClient("127.0.0.1", run.port, buffer_frames=100)
    assert client.wait_for_frames(2, timeout=15)
    # Frame 2 arrived; give the helper time to enter the hung read of frame 3 (its own stall watchdog
    # waits 10 s), so the signal lands while the driver is blocked, not just before.
    time.sleep(1.0)
    run.proc.send_signal(signal.SIGTERM)
    code, err = run.finish()
    assert code == 0 and "stopped while the driver was blocked" in err, err
    assert client.join(10) and client.state == "ended" and client.frames_received == 2


def test_sigterm_while_waiting_for_a_client(helper, short_oni):
    run = Run(helper, "--oni", short_oni[0])
    assert run.port
    run.proc.send_signal(signal.SIGTERM)
    code, err = run.finish()
    assert code == 0 and "stopped before a client connected" in err


# ----------------------------------------------------------------------------------------------
# Failure paths: a clear message on stderr and a distinct exit code, before any client is needed

def _fail(helper, *args):
    run = subprocess.run([str(helper), *map(str, args)], capture_output=True, text=True, timeout=30,
                         stdin=subprocess.DEVNULL)
    assert "LISTENING" not in run.stdout
    return run.returncode, run.stderr


def test_missing_nite_library(helper, short_oni, tmp_path):
    code, err = _fail(helper, "--oni", short_oni[0], "--port", 0, "--nite", tmp_path / "NiTE" / "libNiTE2.so")
    assert code == hp.EXIT_NITE_NOT_FOUND == 4
    assert f"NiTE2 not found: no file at {tmp_path / 'NiTE' / 'libNiTE2.so'}" in err


@pytest.mark.parametrize("library, says", [
    ("libFakeNiTE2_WrongVersion.so", "is NiTE 2.9.0.10; this helper knows the struct layouts of NiTE 2.2"),
    ("libFakeNiTE2_NoStartTracking.so", "does not export niteStartSkeletonTracking"),
    ("not-a-library.so", "is not a shared library for this machine"),
])
def test_nite_library_of_the_wrong_abi(helper, build, short_oni, tmp_path, library, says):
    lib = build / library
    if not lib.exists():
        lib = tmp_path / library
        lib.write_bytes(b"this is not an ELF file\n" * 10)
    code, err = _fail(helper, "--oni", short_oni[0], "--port", 0, "--nite", lib)
    assert code == hp.EXIT_NITE_ABI == 5
    assert "NiTE2 ABI mismatch" in err and says in err


def test_a_library_whose_layout_is_not_its_versions(helper, build, short_oni):
    """NiTE 2.3's layout (668-byte users) claiming to be 2.2: read with 2.2's stride, the second user
    (who appears in frame 4) is garbage. The helper stops at that frame instead of streaming it."""
    run = Run(helper, "--oni", short_oni[0], "--nite", build / "libFakeNiTE2_Layout23Claims22.so")
    client = StreamClient("127.0.0.1", run.port, buffer_frames=100)
    code, err = run.finish()
    assert code == hp.EXIT_NITE_ABI, err
    assert "NiTE2 ABI mismatch: user 2 of 2 has id 0" in err and "is not NiTE 2.2.0.10's" in err
    assert client.join(10) and client.state == "disconnected" and client.frames_received == 3


@pytest.mark.parametrize("damage", ["random bytes", "cut in its header", "missing"])
def test_unopenable_oni(helper, short_oni, tmp_path, damage):
    good = short_oni[0].read_bytes()
    bad = tmp_path / "bad.oni"
    if damage == "random bytes":
        bad.write_bytes(np.random.default_rng(1).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    elif damage == "cut in its header":
        bad.write_bytes(good[:300])
    code, err = _fail(helper, "--oni", bad, "--port", 0)
    assert code == hp.EXIT_BAD_ONI == 6
    assert "bad .oni: " in err and str(bad) in err


def test_oni_without_playable_frames(helper, short_oni, tmp_path):
    """A file whose header opens but whose records are garbage: found once streaming starts."""
    bad = tmp_path / "garbage-records.oni"
    bad.write_bytes(short_oni[0].read_bytes()[:2000] + bytes(range(256)) * 16)
    run = Run(helper, "--oni", bad)
    assert run.port
    client = StreamClient("127.0.0.1", run.port)
    code, err = run.finish()
    client.close()
    assert code == hp.EXIT_BAD_ONI, err
    assert "no playable depth frame" in err


def test_no_device(helper):
    code, err = _fail(helper, "--device", "nonexistent://sensor", "--port", 0)
    assert code == hp.EXIT_NO_DEVICE == 3
    assert "no OpenNI2 device" in err


def test_port_in_use(helper, short_oni):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        code, err = _fail(helper, "--oni", short_oni[0], "--port", port)
    assert code == hp.EXIT_PORT_IN_USE == 7
    assert f"cannot listen on 127.0.0.1:{port}" in err and "in use" in err


@pytest.mark.parametrize("args, says", [
    ([], "give exactly one of --device URI or --oni PATH"),
    (["--oni", "x.oni"], "--port N is required"),
    (["--oni", "x.oni", "--port", "70000"], "--port: expected an integer 0..65535"),
    (["--oni", "x.oni", "--port", "0", "--mirror", "sideways"], "--mirror: expected 'on' or 'off'"),
])
def test_usage_errors(helper, args, says):
    code, err = _fail(helper, *args)
    assert code == hp.EXIT_USAGE == 2 and says in err


def test_a_depth_and_colour_recording_plays_its_depth_frames(helper, fake_nite, tmp_path):
    """Real recordings hold colour too; the helper plays depth only (manual playback with both
    streams hangs) and must still get every depth frame past the colour records."""
    from kinect_mocap.capture import openni
    frames = depth_frames(9, 40, 30)
    color = np.stack([np.full((30, 40, 3), 10 * i, np.uint8) for i in range(9)])
    oni = write_depth_oni(tmp_path / "depth+colour.oni", frames, color=color)
    info = openni.oni_info(oni)
    assert [s.sensor for s in info.streams] == ["depth", "color"]
    assert info.stream("color").mode == openni.VideoMode("RGB888", 40, 30, 30) and info.stream("color").frames == 9
    client, code, err = run_to_end(helper, "--oni", oni, "--nite", fake_nite)
    assert code == 0, err
    assert "also holds colour; playing depth only" in err
    got = client.drain()
    assert [f.frame_index for f in got] == list(range(1, 10))
    for f in got:
        np.testing.assert_array_equal(f.user(1).positions_mm,
                                      expected_users(frames[f.frame_index - 1], f.frame_index, {1: 1, 2: 4})[1][1])


# ----------------------------------------------------------------------------------------------
# A live device: OpenNI2's own Dummy driver (libDummyDevice, URI "Dummy": listed nowhere, opens on
# request), 320x240 depth and RGB888 colour streams drawn by a formula of the frame id.

def dummy_depth(frame_id, w=320, h=240):
    """The Dummy driver's depth frame `frame_id` (OzDepthStream::Mainloop, before its first bounce):
    a disc around (id-1, id-1) at 1000 + 3 (x - y) mm, and the top row at 2000 mm."""
    d = np.zeros((h, w), np.uint16)
    c = frame_id - 1
    for y in range(max(c - 10, 0), min(c + 10, h)):
        for x in range(max(c - 10, 0), min(c + 10, w)):
            if (x - c) ** 2 + (y - c) ** 2 < 70:
                d[y, x] = 1000 + (x - y) * 3
    d[0, :] = 2000
    return d


def test_live_device_depth_and_colour_previews(helper, tmp_path):
    take_path = tmp_path / "dummy.kmt"
    client, code, err = run_to_end(helper, "--device", "Dummy", "--max-frames", 12, "--preview-every", 3,
                                   "--mirror", "on", record=take_path)
    assert code == 0, err
    assert client.state == "ended" and client.header.source == "openni2:Dummy"
    assert client.header.extra["depth_hfov_rad"] is None        # the Dummy driver has no field of view
    assert "the depth stream refused --mirror on" in err and client.header.mirrored is False
    take = T.read_take(take_path, load_images=True)
    depth = [im for im in take.images if im.kind == "depth"]
    color = [im for im in take.images if im.kind == "color"]
    assert len(depth) == 4 and color, (len(depth), len(color))
    for im in depth:
        assert im.timestamp_us % 33000 == 0
        np.testing.assert_array_equal(im.pixels, expected_preview(dummy_depth(im.timestamp_us // 33000), 160))
    for im in color:
        assert im.pixels.shape == (120, 160, 3) and im.pixels.any()


def test_live_device_with_the_test_double(helper, fake_nite):
    client, code, err = run_to_end(helper, "--device", "Dummy", "--nite", fake_nite, "--max-frames", 8)
    assert code == 0, err
    frames = client.drain()
    assert len(frames) == 8 and client.state == "ended"
    for n, f in enumerate(frames, start=1):   # the double's own depth stream on the live device
        want = expected_users(dummy_depth(f.frame_index), f.frame_index, {1: 1, 2: 4}, n=n)
        assert sorted(u.user_id for u in f.users) == sorted(want)
        for u in f.users:
            state, pos, conf, quat, oconf = want[u.user_id]
            assert u.state == state
            np.testing.assert_array_equal(u.positions_mm, pos)
            np.testing.assert_array_equal(u.confidence, conf)


# ----------------------------------------------------------------------------------------------
# helper_process: launching, watching and stopping the helper from Python

def test_helper_process_streams_and_stops(helper, fake_nite, long_oni):
    with hp.HelperProcess(helper=helper, oni=long_oni, nite=fake_nite, preview_every=0, speed=1,
                          no_data_seconds=10) as proc:
        assert proc.state == hp.RUNNING and proc.port
        client = proc.connect(buffer_frames=1000)
        assert client.wait_for_frames(5, timeout=15)
        assert proc.stop() == 0
        assert client.join(10) and client.state == "ended"
    assert proc.state == hp.EXITED and "exited 0" in proc.message
    assert any("TEST DOUBLE" in line for line in proc.stderr_tail(50))


def test_helper_process_reports_a_startup_failure(helper, short_oni, tmp_path):
    proc = hp.HelperProcess(helper=helper, oni=short_oni[0], nite=tmp_path / "libNiTE2.so")
    with pytest.raises(hp.HelperError) as err:
        proc.start()
    assert err.value.code == hp.EXIT_NITE_NOT_FOUND
    assert "exited 4 (NiTE2 not found): NiTE2 not found: no file at" in str(err.value)


def test_helper_process_watchdog_kills_a_silent_helper(helper, fake_nite, long_oni):
    # SIGSTOP freezes the helper mid-stream, as a driver hang would: no data, no exit.
    proc = hp.HelperProcess(helper=helper, oni=long_oni, nite=fake_nite, speed=1)
    proc.start()
    client = StreamClient("127.0.0.1", proc.port)
    assert client.wait_for_frames(2, timeout=15)
    os.kill(proc.pid, signal.SIGSTOP)
    proc.watch(lambda: client.bytes_received, no_data_seconds=1.0)
    assert proc.wait(15) is not None, "watchdog did not stop the helper"
    assert proc.state == hp.KILLED and proc.returncode == -signal.SIGKILL
    assert "no data from the capture helper for 1 s" in proc.message
    assert client.join(10) and client.state == "disconnected", client.message


def test_the_helper_stops_when_its_launcher_dies(helper, short_oni, tmp_path):
    """A launcher that exits without stopping the helper (Blender crashing): --parent-pid, which
    HelperProcess passes, makes the helper stop by itself instead of holding the sensor."""
    log = tmp_path / "helper.err"
    launcher = subprocess.run([sys.executable, "-c", (
        "import os, subprocess, sys\n"
        f"p = subprocess.Popen([{str(helper)!r}, '--oni', {str(short_oni[0])!r}, '--port', '0',"
        " '--parent-pid', str(os.getpid())], stdout=subprocess.DEVNULL,"
        f" stderr=open({str(log)!r}, 'w'), start_new_session=True)\n"
        "print(p.pid)\n")], capture_output=True, text=True, timeout=30)
    pid = int(launcher.stdout)
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and "stopped before a client connected" not in log.read_text():
        time.sleep(0.05)
    text = log.read_text()
    assert "parent process" in text and "exited: stopping" in text and "stopped before a client connected" in text
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and not _exited(pid):
        time.sleep(0.05)
    assert _exited(pid)


def _exited(pid):
    """Gone, or a zombie nobody has reaped yet (PID 1 of a container may never reap it)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except (FileNotFoundError, ProcessLookupError):
        return True


def test_find_helper_names_every_place_it_looked(tmp_path, monkeypatch):
    monkeypatch.setenv(hp.HELPER_ENV, str(tmp_path / "nowhere" / hp.HELPER_NAME))
    with pytest.raises(FileNotFoundError, match="nowhere"):
        hp.find_helper()


def test_list_devices_via_helper(helper):
    assert isinstance(hp.list_devices_via_helper(helper), list)   # no sensor here: an empty list, no error


# ----------------------------------------------------------------------------------------------
# openni: ctypes bindings for device listing and recording metadata (in-process, no streaming)

def test_oni_info_reads_what_the_file_holds(short_oni):
    from kinect_mocap.capture import openni
    info = openni.oni_info(short_oni[0])
    depth = info.stream("depth")
    assert [s.sensor for s in info.streams] == ["depth"]
    assert depth.mode == openni.VideoMode("DEPTH_1_MM", 80, 60, 30)
    assert depth.frames == 13 and info.duration_s == pytest.approx(13 / 30)
    assert depth.hfov_rad == pytest.approx(1.0226, abs=1e-6) and depth.vfov_rad == pytest.approx(0.7966, abs=1e-6)
    assert depth.mirrored is False and depth.max_value == 10000
    assert openni.openni_version().startswith("2.")


def test_a_mirrored_recording_is_reported_mirrored(helper, fake_nite, tmp_path):
    from kinect_mocap.capture import openni
    oni = write_depth_oni(tmp_path / "mirrored.oni", depth_frames(3), mirrored=True)
    assert openni.oni_info(oni).stream("depth").mirrored is True
    client, code, err = run_to_end(helper, "--oni", oni, "--nite", fake_nite, "--mirror", "off")
    assert code == 0 and client.header.mirrored is True and client.frames_received == 3
    assert "--mirror off ignored: a recording's mirroring is fixed (this one is mirrored)" in err


def test_oni_info_refuses_what_openni2_cannot_open(tmp_path):
    from kinect_mocap.capture import openni
    bad = tmp_path / "noise.oni"
    bad.write_bytes(bytes(range(256)) * 20)
    with pytest.raises(openni.OpenNIError, match=f"{bad}: not a recording OpenNI2 can open"):
        openni.oni_info(bad)
    with pytest.raises(FileNotFoundError, match="no such recording"):
        openni.oni_info(tmp_path / "absent.oni")


def test_list_devices_in_process():
    from kinect_mocap.capture import openni
    devices = openni.list_devices()
    assert isinstance(devices, list) and all(isinstance(d, openni.DeviceInfo) for d in devices)


def test_capture_panel_launches_the_helper_and_records_every_frame(blender, helper, fake_nite, short_oni,
                                                                   tmp_path, monkeypatch):
    """The N-panel's 'Capture helper' source, headless: the Capture tick launches the native helper on
    an .oni (real OpenNI2 playback, the NiTE2 TEST DOUBLE for tracking), records every frame it streams
    to a take, and the helper exits cleanly when the recording ends."""
    import time

    import kinect_mocap
    from kinect_mocap.blender.ops_capture import CaptureSession
    oni, frames = short_oni
    monkeypatch.setenv("KINECT_MOCAP_HELPER", str(helper))
    kinect_mocap.register()
    try:
        settings = blender.context.scene.kinect_mocap
        settings.source, settings.device, settings.nite_path = 'HELPER', str(oni), str(fake_nite)
        settings.record_dir = str(tmp_path / "takes")
        session = CaptureSession(blender.context)
        assert session.helper is not None and session.helper.running
        deadline = time.monotonic() + 60
        while session.step(blender.context):
            assert time.monotonic() < deadline, "the helper's stream never ended"
            time.sleep(0.01)
        status = session.stop()
        assert session.helper.returncode == 0, session.helper.stderr_tail()
        recorded = T.read_take(session.record)
        assert recorded.complete and len(recorded.frames) == len(frames) == session.frames
        assert "Recorded 13 frames" in status

        # A NiTE2 path that does not exist is refused before anything is launched.
        settings.nite_path = str(tmp_path / "missing" / "libNiTE2.so")
        with pytest.raises(ValueError, match="NiTE2 library not found"):
            CaptureSession(blender.context)
    finally:
        kinect_mocap.unregister()

"""The stream client against the replay server and against misbehaving servers, over real
loopback sockets; the replay command as a real subprocess."""
from __future__ import annotations

import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from kinect_mocap.capture.client import StreamClient
from kinect_mocap.capture.replay import serve_take
from kinect_mocap.core import take as T

REPO = Path(__file__).resolve().parents[1]
WAIT = 20.0   # a guard against hanging, never a timing assertion


def make_take(n=300, images=False):
    rng = np.random.default_rng(11)
    frames = []
    for i in range(n):
        pos = (rng.normal(size=(15, 3)) * 300 + [0, 0, 2500]).astype(np.float32)
        frames.append(T.SkeletonFrame(1_000_000 + i * 33_333, 500 + i,
                                      [T.UserSkeleton(1, T.SKELETON_TRACKED, pos, np.ones(15, np.float32))],
                                      np.array([0, -1000, 2500], np.float32), np.array([0, 1, 0], np.float32), 1.0))
    imgs = []
    if images:
        for k in range(3):
            imgs.append(T.ImageRecord("depth", 8, 6, 1_000_000 + k * 100_000,
                                      np.full((6, 8), 1000 + k, np.uint16)))
            imgs.append(T.ImageRecord("color", 8, 6, 1_000_000 + k * 100_000 + 1,
                                      np.full((6, 8, 3), k, np.uint8)))
    return T.Take(T.TakeHeader(source="replay-test", nominal_fps=30.0), frames, images=imgs)


def test_every_frame_arrives_in_order_at_speed_0_and_is_recorded(tmp_path):
    take = make_take(400, images=True)
    record = tmp_path / "recorded.kmt"
    with serve_take(take, speed=0) as server:
        client = StreamClient("127.0.0.1", server.port, buffer_frames=1000, recorder=record)
        deadline = time.monotonic() + WAIT
        while client.running:                    # as a UI polls; no join: the state alone must do
            assert time.monotonic() < deadline, client.message
            client.wait_for_frames(10 ** 9, 0.05)
        assert T.read_take(record, strict=True).complete   # closed before "ended" was published
        frames = client.drain()
    assert client.state == "ended", client.message
    assert "400 frames" in client.message
    assert [f.frame_index for f in frames] == [f.frame_index for f in take.frames]
    assert client.frames_dropped == 0 and client.header.source == "replay-test"
    np.testing.assert_array_equal(frames[-1].users[0].positions_mm, take.frames[-1].users[0].positions_mm)
    assert client.latest().frame_index == take.frames[-1].frame_index
    depth = client.latest_image("depth")
    assert depth is not None and (depth.pixels == 1002).all()
    assert client.latest_image("color").pixels.shape == (6, 8, 3)
    recorded = T.read_take(record, strict=True)
    assert recorded.complete and len(recorded.frames) == 400
    assert recorded.header.extra["recorded_from"] == f"tcp://127.0.0.1:{server.port}"
    client.close()
    client.close()   # idempotent


def test_a_slow_ui_drops_oldest_frames_but_the_recording_keeps_all(tmp_path):
    take = make_take(300)
    path = tmp_path / "r.kmt"
    with serve_take(take, speed=0) as server, T.TakeWriter(path, take.header) as writer:
        client = StreamClient("127.0.0.1", server.port, buffer_frames=10, recorder=writer)
        assert client.join(WAIT), client.message
        kept = client.drain()
    assert client.frames_received == 300 and client.frames_dropped == 290
    assert [f.frame_index for f in kept] == [f.frame_index for f in take.frames[-10:]]
    assert client.drain() == []
    assert [f.frame_index for f in T.read_take(path).frames] == [f.frame_index for f in take.frames]


def test_server_going_away_mid_stream_is_a_state_not_an_exception():
    take = make_take(3000)            # 100 s in real time: it will not end by itself
    server = serve_take(take, speed=1.0)
    client = StreamClient("127.0.0.1", server.port)
    try:
        assert client.wait_for_frames(3, WAIT), client.message
        server.stop()
        assert client.join(WAIT)
        assert client.state == "disconnected", client.message
        assert "after" in client.message and client.frames_received >= 3
        assert client.latest() is not None and len(client.drain()) == client.frames_received
    finally:
        client.close()
        server.stop()


def test_looping_replay_keeps_time_running_forward():
    take = make_take(20)
    with serve_take(take, speed=0, loop=True) as server:
        with StreamClient("127.0.0.1", server.port, buffer_frames=10_000) as client:
            assert client.wait_for_frames(70, WAIT), client.message
            client.close()
            frames = client.drain()
    ts = np.array([f.timestamp_us for f in frames])
    idx = np.array([f.frame_index for f in frames])
    assert len(frames) >= 70 and (np.diff(ts) > 0).all() and (np.diff(idx) > 0).all()
    assert client.state == "closed"


class RawServer:
    """A one-shot TCP server that sends fixed bytes and closes: a misbehaving helper."""

    def __init__(self, data: bytes):
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.thread = threading.Thread(target=self._run, args=(data,), daemon=True)
        self.thread.start()

    def _run(self, data):
        conn, _ = self.sock.accept()
        try:
            for k in range(0, len(data), 700):      # in pieces, split mid-record
                conn.sendall(data[k:k + 700])
            conn.shutdown(socket.SHUT_WR)
            conn.recv(1)
        except OSError:
            pass                                    # the client hung up first (it stops at corruption)
        finally:
            conn.close()
            self.sock.close()


def stream_bytes(take):
    parts = [T.encode_header(take.header)] + [T.encode_frame(f) for f in take.frames]
    return parts


def test_corrupt_stream_is_reported_with_its_offset():
    parts = stream_bytes(make_take(6))
    bad = bytearray(parts[4])
    bad[100] ^= 0xFF
    offset = sum(map(len, parts[:4]))
    server = RawServer(b"".join(parts[:4]) + bytes(bad) + b"".join(parts[5:]))
    client = StreamClient("127.0.0.1", server.port)
    assert client.join(WAIT)
    assert client.state == "error"
    assert f"byte {offset}" in client.message and "checksum" in client.message
    assert client.frames_received == 3                 # the frames before the damage were delivered
    client.close()


def test_stream_cut_inside_a_record_and_refused_connections():
    parts = stream_bytes(make_take(4))
    data = b"".join(parts[:3]) + parts[3][:50]
    server = RawServer(data)
    client = StreamClient("127.0.0.1", server.port)
    assert client.join(WAIT)
    assert client.state == "disconnected" and "inside a record" in client.message
    assert client.frames_received == 2
    client.close()

    s = socket.create_server(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()                                          # nobody listens there now
    refused = StreamClient("127.0.0.1", port)
    assert refused.join(WAIT)
    assert refused.state == "error" and "cannot connect" in refused.message
    refused.close()

    http = RawServer(b"HTTP/1.1 400 Bad Request\r\n\r\n")
    wrong = StreamClient("127.0.0.1", http.port)
    assert wrong.join(WAIT)
    assert wrong.state == "error" and "byte 0" in wrong.message and "magic" in wrong.message
    wrong.close()


def test_replay_command_serves_a_file(tmp_path):
    path = T.write_take(tmp_path / "cli.kmt", make_take(50))
    env = {"PYTHONPATH": str(REPO / "addon"), "PATH": "/usr/bin:/bin"}
    proc = subprocess.Popen([sys.executable, "-m", "kinect_mocap.capture.replay", str(path), "--port", "0",
                             "--speed", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stdout.readline()
        m = re.search(r"on 127\.0\.0\.1:(\d+)", line)
        assert m, (line, proc.stderr.read() if proc.poll() is not None else "")
        assert "(50 frames)" in line
        client = StreamClient("127.0.0.1", int(m.group(1)), buffer_frames=100)
        assert client.join(WAIT)
        assert client.state == "ended" and len(client.drain()) == 50
    finally:
        proc.terminate()
        proc.wait(timeout=10)

    bad = subprocess.run([sys.executable, "-m", "kinect_mocap.capture.replay", str(tmp_path / "missing.kmt")],
                         capture_output=True, text=True, env=env, timeout=60)
    assert bad.returncode == 2 and "missing.kmt: no such file" in bad.stderr


def test_replay_serves_an_imported_recording(shared_data):
    path = shared_data("kinect", "msrc12", "P2_2_2_p05.csv")
    with serve_take(path, speed=0) as server:
        client = StreamClient("127.0.0.1", server.port, buffer_frames=1000)
        assert client.join(WAIT)
    assert client.state == "ended" and client.frames_received == 519
    client.close()


def test_close_interrupts_a_hanging_connect():
    """A helper that never answers (its accept queue is full) must not hold close() for the
    connect timeout: the UI calls close() on its own thread."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(0)
    filler = socket.create_connection(server.getsockname())   # the queue is full now: SYNs go unanswered
    try:
        client = StreamClient("127.0.0.1", server.getsockname()[1], connect_timeout=120)
        time.sleep(0.3)                                        # let it get into the connect
        assert client.state == "connecting"
        client.close()
        assert client.join(0), "the reader thread is still stuck in connect"
        assert client.state == "closed"
    finally:
        filler.close()
        server.close()

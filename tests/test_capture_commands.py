"""`kinect-mocap serve`, `record` and `oni-info` as a user runs them: the installed console script in
subprocesses, real sockets, real files; a record killed with SIGKILL mid-take, then baked."""
from __future__ import annotations

import os
import re
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from kinect_mocap.core import take as T

REPO = Path(__file__).resolve().parents[1]
CLI = Path(sys.executable).parent / "kinect-mocap"
DEMO = REPO / "addon" / "kinect_mocap" / "data" / "demo_take.kmt"


def cli(*args, **kw):
    if not CLI.exists():
        pytest.skip(f"console script not installed at {CLI} (run make setup)")
    return subprocess.run([str(CLI), *map(str, args)], capture_output=True, text=True, timeout=300, **kw)


class Serve:
    """`kinect-mocap serve` in the background; `address` from its first stdout line."""

    def __init__(self, *args):
        if not CLI.exists():
            pytest.skip(f"console script not installed at {CLI} (run make setup)")
        self.proc = subprocess.Popen([str(CLI), "serve", *map(str, args), "--port", "0"], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        ready, _, _ = select.select([self.proc.stdout], [], [], 60)
        self.line = self.proc.stdout.readline() if ready else ""
        m = re.search(r" on (127\.0\.0\.1:\d+)$", self.line.strip())
        assert m, (self.line, self.proc.stderr.read() if self.proc.poll() is not None else "")
        self.address = m.group(1)

    def stop(self, interrupt=True):
        if interrupt and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            _, err = self.proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise
        return self.proc.returncode, err


@pytest.mark.blender   # bakes / rigs in Blender through the console script
def test_serve_record_kill_9_mid_take_then_bake(tmp_path):
    demo = T.read_take(DEMO)
    server = Serve(DEMO, "--speed", "1", "--loop")
    assert f"({len(demo.frames)} frames, " in server.line and "users 1)" in server.line
    out = tmp_path / "killed.kmt"
    rec = subprocess.Popen([str(CLI), "record", server.address, "--out", str(out)], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        # Progress lines say how many frames were recorded; kill -9 once past 45 (1.5 s of a 30 fps take).
        said = 0
        deadline = time.monotonic() + 60
        while said < 45:
            assert time.monotonic() < deadline and rec.poll() is None, rec.stderr.read()
            line = rec.stderr.readline()
            m = re.match(r"kinect-mocap record: (\d+) frames$", line.strip())
            if m:
                said = int(m.group(1))
        rec.send_signal(signal.SIGKILL)
        rec.wait(30)
    finally:
        if rec.poll() is None:
            rec.kill()
        code, err = server.stop()
    assert rec.returncode == -signal.SIGKILL
    assert code == 0, err
    killed = T.read_take(out)
    # Every frame received before the kill is there, in order, exactly as served; the take says it
    # was not closed (no end record).
    assert not killed.complete and len(killed.frames) >= said
    n = len(killed.frames)
    served = demo.frames[:n] if n <= len(demo.frames) else None
    assert served is not None
    assert [f.frame_index for f in killed.frames] == [f.frame_index for f in served]
    for got, want in zip(killed.frames, served):
        np.testing.assert_array_equal(got.users[0].positions_mm, want.users[0].positions_mm)
    assert killed.header.extra["recorded_from"] == f"tcp://{server.address}"

    bvh = tmp_path / "killed.bvh"
    baked = cli("bake", out, "--bvh", bvh, "-q")
    assert baked.returncode == 0, baked.stderr
    assert bvh.is_file() and "MOTION" in bvh.read_text()


def test_record_to_the_sources_end_and_ctrl_c(tmp_path):
    demo = T.read_take(DEMO)
    server = Serve(DEMO, "--speed", "0", "--once")
    out = tmp_path / "whole.kmt"
    run = cli("record", server.address, "--out", out)
    code, err = server.stop(interrupt=False)   # --once: it ends by itself
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == str(out)
    assert f"{len(demo.frames)} frames from {server.address}" in run.stderr
    assert code == 0 and "1 clients" in err
    whole = T.read_take(out, strict=True)
    assert whole.complete and [f.frame_index for f in whole.frames] == [f.frame_index for f in demo.frames]

    # Ctrl-C: a clean stop, the take closed with its end record.
    server = Serve(DEMO, "--speed", "1")
    out = tmp_path / "stopped.kmt"
    rec = subprocess.Popen([str(CLI), "record", server.address, "--out", str(out)], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (out.exists() and len(T.read_take(out).frames) >= 10):
            assert time.monotonic() < deadline and rec.poll() is None
            time.sleep(0.1)
        rec.send_signal(signal.SIGINT)
        _, rec_err = rec.communicate(timeout=30)
    finally:
        if rec.poll() is None:
            rec.kill()
        server.stop()
    assert rec.returncode == 0, rec_err
    stopped = T.read_take(out, strict=True)
    assert stopped.complete and len(stopped.frames) >= 10 and "(stopped)" in rec_err


def one_line_exit_2(run, says):
    assert run.returncode == 2, (run.returncode, run.stdout, run.stderr)
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0], run.stderr
    assert "Traceback" not in run.stderr


def test_bad_input_is_one_line_and_exit_2(tmp_path):
    garbage = tmp_path / "garbage.kmt"
    garbage.write_bytes(os.urandom(300))
    empty = tmp_path / "empty.kmt"
    T.write_take(empty, [], T.TakeHeader(source="empty"))
    one_line_exit_2(cli("serve", tmp_path / "missing.kmt"), "missing.kmt: no such file")
    one_line_exit_2(cli("serve", garbage), "garbage.kmt")
    one_line_exit_2(cli("serve", empty), "holds no skeleton frames")
    one_line_exit_2(cli("serve", DEMO, "--speed", "-1"), "--speed -1.0")
    one_line_exit_2(cli("serve", DEMO, "--port", "70000"), "--port 70000")

    existing = tmp_path / "existing.kmt"
    existing.write_bytes(b"keep")
    one_line_exit_2(cli("record", "127.0.0.1:7878", "--out", existing), "already exists")
    assert existing.read_bytes() == b"keep"
    one_line_exit_2(cli("record", "127.0.0.1:7878", "--out", tmp_path / "nodir" / "t.kmt"), "no folder")
    one_line_exit_2(cli("record", "127.0.0.1:99999", "--out", tmp_path / "t.kmt"), "port 99999 out of range")
    one_line_exit_2(cli("record", tmp_path / "absent.oni", "--out", tmp_path / "t.kmt"), "no such .oni recording")
    with __import__("socket").socket() as s:   # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        free = s.getsockname()[1]
    refused = cli("record", f"127.0.0.1:{free}", "--out", tmp_path / "t.kmt")
    one_line_exit_2(refused, "cannot connect")
    assert not (tmp_path / "t.kmt").exists()

    one_line_exit_2(cli("oni-info", tmp_path / "absent.oni"), "absent.oni: no such file")
    one_line_exit_2(cli("oni-info", garbage), "not a recording OpenNI2 can open")
    one_line_exit_2(cli("oni-info", tmp_path), "is a folder")


def test_oni_info_lists_each_stream(tmp_path):
    pytest.importorskip("kinect_mocap.capture.openni")
    from test_native_helper import depth_frames, write_depth_oni
    color = np.zeros((7, 60, 80, 3), np.uint8)
    oni = write_depth_oni(tmp_path / "two.oni", depth_frames(7), color=color)
    run = cli("oni-info", oni)
    assert run.returncode == 0, run.stderr
    assert run.stdout.splitlines()[1:] == ["  depth: DEPTH_1_MM 80x60 at 30 fps, 7 frames",
                                           "  color: RGB888 80x60 at 30 fps, 7 frames"]
    js = cli("oni-info", oni, "--json")
    import json
    info = json.loads(js.stdout)
    assert [(s["sensor"], s["frames"]) for s in info["streams"]] == [("depth", 7), ("color", 7)]
    assert info["duration_s"] == pytest.approx(7 / 30)

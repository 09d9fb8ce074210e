"""`kinect-mocap rig` runs its job in a worker process: a worker that dies (Blender crashing on a
damaged file its capped preflight read cleanly) ends in one line and exit status 2, nothing written;
a normal run passes the worker's progress, outputs and status through."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from blender_test_scenes.capsule_figure import capsule_figure, write_obj
from conftest import REPO

pytestmark = pytest.mark.blender

CLI = Path(sys.executable).with_name("kinect-mocap")


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _figure(tmp_path) -> Path:
    v, quads, _ = capsule_figure(arm_drop_deg=60)
    src = tmp_path / "figure.obj"
    write_obj(src, v, quads)
    return src


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs /proc to find the worker process")
@pytest.mark.parametrize("sig", [signal.SIGSEGV, signal.SIGKILL], ids=["segfault", "killed"])
def test_a_worker_that_dies_is_one_line_and_status_2(tmp_path, sig):
    src = _figure(tmp_path)
    out = tmp_path / "figure.blend"
    out.write_bytes(b"the old file")
    proc = subprocess.Popen([str(CLI), "rig", str(src), "--out", str(out)], stderr=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, cwd=REPO)
    lines = []
    try:
        # once the worker is past the import (in the embedding), crash it as Blender would
        for line in proc.stderr:
            lines.append(line)
            if "discretization" in line or "embedding" in line:
                break
        workers = _children(proc.pid)
        assert len(workers) == 1, lines
        os.kill(workers[0], sig)
        stdout, rest = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    lines += rest.splitlines(keepends=True)
    assert proc.returncode == 2, "".join(lines)
    errors = [ln for ln in lines if "error" in ln.lower()]
    assert len(errors) == 1, "".join(lines)
    assert errors[0].startswith("kinect-mocap rig: error: ") and f"signal {int(sig)}" in errors[0]
    assert str(src) in errors[0] and "nothing was written" in errors[0]
    assert "Traceback" not in "".join(lines) and stdout == ""
    assert out.read_bytes() == b"the old file"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]     # no temporary left
    deadline = time.monotonic() + 10
    while _children(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.1)


def test_a_normal_run_passes_progress_outputs_and_status_through(tmp_path):
    src = _figure(tmp_path)
    out, report = tmp_path / "figure.blend", tmp_path / "figure.json"
    run = subprocess.run([str(CLI), "rig", str(src), "--out", str(out), "--report", str(report)],
                         capture_output=True, text=True, timeout=300, cwd=REPO)
    assert run.returncode == 0, run.stderr
    assert run.stdout.splitlines() == [f"blend: {out}", f"report: {report}"]
    assert "kinect-mocap rig: 100% done" in run.stderr and out.stat().st_size > 0
    # a worker's own failure (here: not a biped) comes through as its one line and status 2
    from blender_test_scenes.multipiece import tetrahedron
    v, f = tetrahedron()
    blob = tmp_path / "blob.obj"
    write_obj(blob, v * 1.0, f)
    run = subprocess.run([str(CLI), "rig", str(blob), "--out", str(tmp_path / "blob.blend"), "-q"],
                         capture_output=True, text=True, timeout=300, cwd=REPO)
    assert run.returncode == 2 and run.stderr.count("kinect-mocap rig: error:") == 1, run.stderr
    assert "Traceback" not in run.stderr and not (tmp_path / "blob.blend").exists()


@pytest.mark.parametrize("how", ["sigterm_to_the_command", "ctrl_c_to_the_group"])
def test_interrupting_the_command_stops_the_worker(tmp_path, how):
    src = _figure(tmp_path)
    out = tmp_path / "figure.blend"
    proc = subprocess.Popen([str(CLI), "rig", str(src), "--out", str(out)], stderr=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, cwd=REPO, start_new_session=True)
    lines = []
    try:
        for line in proc.stderr:
            lines.append(line)
            if "discretization" in line:
                break
        workers = _children(proc.pid)
        if how == "sigterm_to_the_command":
            proc.send_signal(signal.SIGTERM)
        else:
            os.killpg(proc.pid, signal.SIGINT)
        _, rest = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    lines += rest.splitlines(keepends=True)
    assert proc.returncode == 130, "".join(lines)
    assert [ln for ln in lines if "interrupted" in ln] == ["kinect-mocap rig: interrupted\n"], "".join(lines)
    assert "Traceback" not in "".join(lines) and not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    for w in workers:
        assert not Path(f"/proc/{w}").exists() or "zombie" in Path(f"/proc/{w}/status").read_text()

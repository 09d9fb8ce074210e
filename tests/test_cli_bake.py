"""`kinect-mocap bake` as a user runs it: the installed console script in a subprocess, on a
skeleton CSV and on a take written here from a real BVH clip, and on bad input."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import shared_path

REPO = Path(__file__).resolve().parents[1]
CLI = Path(sys.executable).parent / "kinect-mocap"
CLIP = ("bvh", "bandai_namco", "dataset-1_bye_normal_001.bvh")

pytestmark = pytest.mark.slow


def run_cli(*args, cwd=None) -> subprocess.CompletedProcess:
    if not CLI.exists():
        pytest.skip(f"console script not installed at {CLI} (run make setup)")
    return subprocess.run([str(CLI), *map(str, args)], capture_output=True, text=True, timeout=600, cwd=cwd)


@pytest.fixture(scope="module")
def track():
    from kinect_mocap.validation.bvh import mocap_to_nite_track
    from kinect_mocap.validation.noise import KinectNoise, apply_noise
    truth = mocap_to_nite_track(shared_path(*CLIP))
    return apply_noise(truth, KinectNoise(), seed=7)


def write_skeleton_csv(path: Path, track, user: int = 1) -> None:
    """The documented skeleton CSV: one row per joint per frame, NiTE names and millimetres."""
    from kinect_mocap.core.joints import JOINTS
    lines = ["frame,time_s,user,joint,x_mm,y_mm,z_mm,confidence"]
    for f in range(len(track)):
        for j, name in enumerate(JOINTS):
            x, y, z = track.positions_mm[f, j]
            c = track.confidence[f, j]
            if c <= 0 or not np.isfinite([x, y, z]).all():
                continue  # a joint not seen is a missing row
            lines.append(f"{int(track.frame_index[f])},{track.time_s[f]:.6f},{user},{name},"
                         f"{x:.2f},{y:.2f},{z:.2f},{c:.2f}")
    path.write_text("\n".join(lines) + "\n")


def write_track_take(path: Path, track, user: int = 3) -> None:
    from kinect_mocap.core import take
    frames = []
    for f in range(len(track)):
        ok = track.confidence[f] > 0
        users = [take.UserSkeleton(user, take.SKELETON_TRACKED,
                                   np.nan_to_num(track.positions_mm[f]).astype(np.float32),
                                   np.where(ok, track.confidence[f], 0).astype(np.float32))] if ok.any() else []
        frames.append(take.SkeletonFrame(int(round(track.time_s[f] * 1e6)), int(track.frame_index[f]), users,
                                         track.floor_point_mm[f], track.floor_normal[f], 1.0))
    take.write_take(path, frames, take.TakeHeader(source="test_cli_bake", nominal_fps=30.0))


def bvh_frames_and_joints(path: Path) -> tuple[int, list[str]]:
    text = path.read_text()
    joints = [line.split()[1] for line in text.splitlines() if line.strip().split()[:1] in (["ROOT"], ["JOINT"])]
    frames = int(next(line for line in text.splitlines() if line.startswith("Frames:")).split()[1])
    return frames, joints


def no_temporaries(folder: Path) -> list[Path]:
    return [p for p in folder.iterdir() if ".tmp-" in p.name]


def test_bake_skeleton_csv_to_bvh_fbx_blend(track, tmp_path):
    csv = tmp_path / "performer.csv"
    write_skeleton_csv(csv, track)
    out = tmp_path / "out"
    out.mkdir()
    run = run_cli("bake", csv, "--bvh", out / "a.bvh", "--fbx", out / "a.fbx", "--blend", out / "a.blend",
                  "--filter", "one_euro")
    assert run.returncode == 0, run.stderr[-3000:]
    frames, joints = bvh_frames_and_joints(out / "a.bvh")
    assert frames == len(track)
    from kinect_mocap.core.joints import BONES, JOINTS
    assert joints == [b.name for b in BONES]
    assert set(JOINTS) <= set(joints)
    assert (out / "a.fbx").read_bytes()[:18] == b"Kaydara FBX Binary"
    assert (out / "a.blend").read_bytes()[:7] == b"BLENDER"
    # Progress on stderr (stage + percent), outputs named on stdout.
    assert "solve" in run.stderr and "100%" in run.stderr
    assert str(out / "a.bvh") in run.stdout
    assert no_temporaries(out) == []


def test_bake_take_with_user_and_fps(track, tmp_path):
    kmt = tmp_path / "performer.kmt"
    write_track_take(kmt, track, user=3)
    bvh = tmp_path / "b.bvh"
    run = run_cli("bake", kmt, "--bvh", bvh, "--user", 3, "--fps", 60, "--no-limits", "-q")
    assert run.returncode == 0, run.stderr[-3000:]
    frames, _ = bvh_frames_and_joints(bvh)
    # Same duration at twice the rate: the keys keep real time.
    assert abs(frames - (2 * (len(track) - 1) + 1)) <= 1
    frame_time = next(ln for ln in bvh.read_text().splitlines() if ln.startswith("Frame Time:"))
    assert abs(float(frame_time.split()[-1]) - 1 / 60) < 1e-9, frame_time
    assert run.stderr.strip() == "" or "error" not in run.stderr


def test_help_lists_every_filter():
    from kinect_mocap.core import pipeline
    run = run_cli("bake", "--help")
    assert run.returncode == 0
    flat = " ".join(run.stdout.split())
    for name in pipeline.filter_names():
        assert f"{name}:" in flat, name


def test_bad_inputs_exit_2_naming_the_file_and_leave_no_output(track, tmp_path):
    previous = b"previous export, must survive a failed run\n"
    bvh = tmp_path / "keep.bvh"
    bvh.write_bytes(previous)

    missing = tmp_path / "nope.csv"
    run = run_cli("bake", missing, "--bvh", bvh)
    assert run.returncode == 2 and str(missing) in run.stderr, run.stderr

    broken = tmp_path / "broken.csv"
    write_skeleton_csv(broken, track.slice(0, 10))
    lines = broken.read_text().splitlines()
    lines[5] = lines[5].replace(lines[5].split(",")[4], "12..5", 1)
    broken.write_text("\n".join(lines) + "\n")
    run = run_cli("bake", broken, "--bvh", bvh)
    assert run.returncode == 2, run.stderr
    assert "broken.csv" in run.stderr and "6" in run.stderr, run.stderr  # the file and its line 6

    garbage = tmp_path / "garbage.kmt"
    good = tmp_path / "good.kmt"
    write_track_take(good, track.slice(0, 20))
    data = bytearray(good.read_bytes())
    data[200:260] = b"\xff" * 60  # damage in the middle, sound records after it
    garbage.write_bytes(bytes(data))
    run = run_cli("bake", garbage, "--bvh", bvh)
    assert run.returncode == 2 and "garbage.kmt" in run.stderr and "byte" in run.stderr, run.stderr

    arms_only = tmp_path / "arms_only.csv"   # parses, but no leg is ever seen: nothing to fit
    head = "frame,time_s,user,joint,x_mm,y_mm,z_mm,confidence"
    rows = [f"{f},{f / 30:.4f},1,{j},{10 * f},{500 + k},2000,1" for f in range(5)
            for k, j in enumerate(("HEAD", "NECK", "LEFT_SHOULDER"))]
    arms_only.write_text("\n".join([head] + rows) + "\n")
    run = run_cli("bake", arms_only, "--bvh", bvh)
    assert run.returncode == 2 and "arms_only.csv" in run.stderr and "Traceback" not in run.stderr, run.stderr

    run = run_cli("bake", good, "--bvh", bvh, "--filter", "no_such_filter")
    assert run.returncode == 2 and "no_such_filter" in run.stderr

    run = run_cli("bake", good, "--bvh", tmp_path / "missing_dir" / "x.bvh")
    assert run.returncode == 2 and "missing_dir" in run.stderr

    assert bvh.read_bytes() == previous
    assert no_temporaries(tmp_path) == []
    assert every_line_is_one(run.stderr)


def every_line_is_one(stderr: str) -> bool:
    """A UserError is one clear line, not a traceback."""
    return "Traceback" not in stderr


# ----------------------------------------------------------------------------------------------
# Issue 11: one clear line, exit 2, nothing partial, nothing hung; the same frame count everywhere

import os  # noqa: E402
import re  # noqa: E402
import signal  # noqa: E402
import time  # noqa: E402

from fixtures_io import read_only_dir, small_disk  # noqa: E402,F401  (fixtures)

DEMO_TAKE = REPO / "addon" / "kinect_mocap" / "data" / "demo_take.kmt"
DEMO_OBJ = REPO / "addon" / "kinect_mocap" / "data" / "demo_character.obj"


def error_lines(stderr: str) -> list[str]:
    """stderr without progress lines: what the user is told."""
    return [ln for ln in stderr.splitlines() if ln.strip() and not re.match(r"kinect-mocap \w+: +\S+ +\d+%", ln)
            and not re.match(r"kinect-mocap rig: +\d+%", ln)]


def assert_one_error_line(run, *needles):
    lines = error_lines(run.stderr)
    assert run.returncode == 2, run.stderr
    assert len(lines) == 1, run.stderr
    assert lines[0].startswith("kinect-mocap ") and ": error: " in lines[0], lines[0]
    assert "Traceback" not in run.stderr and ".tmp-" not in run.stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


def test_the_printed_frame_count_is_the_bvh_and_scene_count(tmp_path):
    run = run_cli("bake", DEMO_TAKE, "--bvh", tmp_path / "d.bvh", "--blend", tmp_path / "d.blend")
    assert run.returncode == 0, run.stderr
    said = re.search(r"baked (\d+) frames at ([\d.]+) fps \((\d+) samples", run.stderr)
    assert said, run.stderr
    frames, _ = bvh_frames_and_joints(tmp_path / "d.bvh")
    assert int(said.group(1)) == frames == 289 and said.group(2) == "30" and said.group(3) == "286"
    text = (tmp_path / "d.bvh").read_text()
    assert "OFFSET 0.000000" in text and "Frame Time: 0.0333333333" in text


def test_read_only_output_folders_give_one_line_for_every_output(read_only_dir, tmp_path):
    for flag, name in (("--bvh", "x.bvh"), ("--fbx", "x.fbx"), ("--blend", "x.blend")):
        args = ["bake", DEMO_TAKE, "--bvh", read_only_dir / name if flag == "--bvh" else tmp_path / "ok.bvh"]
        if flag != "--bvh":
            args += [flag, read_only_dir / name]
        run = run_cli(*args)
        assert_one_error_line(run, flag, name)
    run = run_cli("rig", DEMO_OBJ, "--out", read_only_dir / "rigged.blend")
    assert_one_error_line(run, "--out", "rigged.blend")
    assert not (tmp_path / "ok.bvh").exists()


def test_rig_report_unwritable_is_refused_before_any_work(read_only_dir, tmp_path):
    started = time.monotonic()
    run = run_cli("rig", DEMO_OBJ, "--out", tmp_path / "rigged.blend", "--report", read_only_dir / "r.json")
    assert_one_error_line(run, "--report", "r.json")
    assert not (tmp_path / "rigged.blend").exists() and list(tmp_path.glob(".*tmp-*")) == []
    assert time.monotonic() - started < 60        # refused up front, not after rigging


def test_a_full_disk_is_one_line_and_leaves_nothing(small_disk, tmp_path):
    keep = small_disk / "d.blend"
    keep.write_bytes(b"previous")
    run = run_cli("bake", DEMO_TAKE, "--bvh", tmp_path / "d.bvh", "--blend", keep)
    assert_one_error_line(run, "d.blend", "no space left on device")
    assert keep.read_bytes() == b"previous" and sorted(p.name for p in small_disk.iterdir()) == ["d.blend"]
    assert not (tmp_path / "d.bvh").exists()      # all or nothing: the BVH is not left alone


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupting_an_export_is_one_line_and_leaves_no_temporary(tmp_path, sig):
    if not CLI.exists():
        pytest.skip(f"console script not installed at {CLI}")
    # A long take (the bundled one 40 times over, ~6 minutes) so the writers run for seconds: the signal
    # lands inside them however fast the machine is.
    from dataclasses import replace
    from kinect_mocap.core import take as T
    demo = T.read_take(DEMO_TAKE)
    period = demo.frames[1].timestamp_us - demo.frames[0].timestamp_us
    span = demo.frames[-1].timestamp_us - demo.frames[0].timestamp_us + period
    long_take = tmp_path.parent / f"{tmp_path.name}-long.kmt"
    T.write_take(long_take, [replace(f, timestamp_us=f.timestamp_us + k * span,
                                     frame_index=f.frame_index + k * len(demo.frames))
                             for k in range(40) for f in demo.frames], demo.header)
    proc = subprocess.Popen([str(CLI), "bake", long_take, "--bvh", tmp_path / "i.bvh", "--fbx", tmp_path / "i.fbx",
                             "--blend", tmp_path / "i.blend"], stderr=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True)
    seen = []
    for line in proc.stderr:
        seen.append(line)
        if "export" in line:
            time.sleep(0.3)                        # inside Blender's writers
            proc.send_signal(sig)
            break
    rest = proc.stderr.read()
    proc.wait(timeout=120)
    after = [ln for ln in error_lines(rest)]
    assert proc.returncode == 130, (seen, rest)
    assert after == ["kinect-mocap bake: interrupted"], rest
    assert [p.name for p in tmp_path.iterdir()] == []


@pytest.mark.parametrize("suffix,payload", [
    (".obj", b"v 1 2\nf 1 2 3 4 5\nvt x y z\n\x00\xff\xfe" * 50),
    (".fbx", b"Kaydara FBX Binary  \x00\x1a\x00\xe8\x1c\x00\x00" + bytes(range(256)) * 8),
    (".fbx", bytes(range(256)) * 16),
    (".blend", b"BLENDER-v300REND" + bytes(range(256)) * 8),
    (".blend", b"\x1f\x8b" + bytes(range(256)) * 8),
])
def test_garbage_meshes_give_one_line_and_no_blender_output(tmp_path, suffix, payload):
    bad = tmp_path / f"garbage{suffix}"
    bad.write_bytes(payload)
    run = run_cli("rig", bad, "--out", tmp_path / "out.blend", "-q")
    assert_one_error_line(run, f"garbage{suffix}")
    assert run.stdout == ""
    assert all(ch.isprintable() for ch in run.stderr.strip())
    assert not (tmp_path / "out.blend").exists()


def test_a_truncated_take_bakes_and_says_how_much_is_missing(tmp_path):
    data = DEMO_TAKE.read_bytes()
    cut = tmp_path / "cut.kmt"
    cut.write_bytes(data[: len(data) // 2 + 5])
    run = run_cli("bake", cut, "--bvh", tmp_path / "c.bvh", "-q")
    assert run.returncode == 0, run.stderr
    warning = [ln for ln in run.stderr.splitlines() if "warning" in ln]
    assert len(warning) == 1 and "cut.kmt" in warning[0] and "truncated at byte" in warning[0], run.stderr
    assert "rest of the recording is missing" in warning[0]


def test_a_huge_gap_is_refused_at_once(tmp_path):
    rows = ["frame,time_s,user,joint,x_mm,y_mm,z_mm,confidence"]
    from kinect_mocap.core.joints import JOINTS
    for f, t in enumerate([0.0, 0.033, 0.066, 3 * 86400.0]):
        rows += [f"{f},{t},1,{name},{j * 10},{1000 + j * 20},2500,1" for j, name in enumerate(JOINTS)]
    gap = tmp_path / "gap.csv"
    gap.write_text("\n".join(rows) + "\n")
    started = time.monotonic()
    run = run_cli("bake", gap, "--bvh", tmp_path / "g.bvh")
    assert_one_error_line(run, "gap.csv", "frame 4", "split the take")
    assert time.monotonic() - started < 60 and [p.name for p in tmp_path.iterdir()] == ["gap.csv"]
def test_joints_a_sensor_cannot_see_are_counted_and_a_take_of_only_them_fails(track, tmp_path):
    """z <= 0, beyond 8 m or NaN: unseen, counted in the progress; nothing else: exit 2, one line."""
    impossible = tmp_path / "behind.csv"
    head = "frame,time_s,user,joint,x_mm,y_mm,z_mm,confidence"
    rows = [f"{f},{f / 30:.4f},1,{j},{10 * k},{500 + k},{z},1" for f in range(30)
            for k, (j, z) in enumerate(zip(("HEAD", "NECK", "TORSO", "LEFT_HIP", "RIGHT_HIP"),
                                           (-100, 0, 9000, -2500, 12000)))]
    impossible.write_text("\n".join([head] + rows) + "\n")
    run = run_cli("bake", impossible, "--bvh", tmp_path / "x.bvh")
    assert run.returncode == 2, run.stderr
    lines = [ln for ln in run.stderr.splitlines() if "behind.csv" in ln]
    assert len(lines) == 1 and "sensor" in lines[0] and "Traceback" not in run.stderr, run.stderr
    assert not (tmp_path / "x.bvh").exists()

    mixed = track.slice(0, 60)
    p = mixed.positions_mm.copy()
    p[10:14, 3, 2] = -50.0          # four frames of a shoulder behind the sensor
    p[20, 6, 2] = 9500.0            # a hand beyond 8 m
    csv = tmp_path / "mixed.csv"
    write_skeleton_csv(csv, mixed.with_positions(p))
    rows = csv.read_text().splitlines()
    k = next(i for i, row in enumerate(rows[1:], 1) if row.split(",")[0] == str(int(mixed.frame_index[30])))
    cells = rows[k].split(",")
    rows[k] = ",".join(cells[:4] + ["nan", "nan", "nan"] + cells[7:])     # NaN, yet confidence > 0
    csv.write_text("\n".join(rows) + "\n")
    out = tmp_path / "mixed.bvh"
    run = run_cli("bake", csv, "--bvh", out, "--limits", "thesis")
    assert run.returncode == 0, run.stderr
    assert "6 joint samples in 6 frames treated as unseen" in run.stderr, run.stderr
    assert out.exists()
    assert run_cli("bake", csv, "--bvh", tmp_path / "y.bvh", "--limits", "sideways").returncode == 2

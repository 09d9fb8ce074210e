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

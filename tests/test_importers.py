"""Skeleton CSV both ways, and the importers on the real Kinect recordings in ../shared/data/kinect."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import shared_path
from kinect_mocap.core import importers as I
from kinect_mocap.core import take as T
from kinect_mocap.core.joints import JOINT_INDEX, JOINTS

J = JOINT_INDEX


# ----------------------------------------------------------------------------------------------
# Skeleton CSV

def small_take():
    rng = np.random.default_rng(5)
    frames = []
    for i in range(4):
        users = []
        for uid in (1, 4):
            pos = (rng.normal(size=(15, 3)) * 400 + [0, 100, 2500]).astype(np.float32)
            conf = np.ones(15, np.float32)
            conf[[2, 9]] = [0.5, 0.0]
            users.append(T.UserSkeleton(uid, T.SKELETON_TRACKED, pos, conf))
        users.append(T.UserSkeleton(9, T.SKELETON_CALIBRATING, np.zeros((15, 3), np.float32), np.zeros(15, np.float32)))
        frames.append(T.SkeletonFrame(5_000_000 + i * 33_333, 100 + i, users))
    return T.Take(T.TakeHeader(source="csv-test"), frames)


def test_csv_header_is_exact_and_rows_are_one_per_joint(tmp_path):
    path = I.save_skeleton_csv(small_take(), tmp_path / "s.csv")
    lines = path.read_text().splitlines()
    assert lines[0] == "frame,time_s,user,joint,x_mm,y_mm,z_mm,confidence"
    assert len(lines) == 1 + 4 * 2 * 15               # tracked users only
    first = lines[1].split(",")
    assert first[:4] == ["100", "0.000000", "1", "HEAD"]
    assert [ln.split(",")[3] for ln in lines[1:16]] == list(JOINTS)
    assert lines[10].split(",")[4:] == ["", "", "", "0"]   # an unseen joint (LEFT_HIP, confidence 0)


def test_csv_round_trip_take_and_track(tmp_path):
    take = small_take()
    back = I.load_skeleton_csv(I.save_skeleton_csv(take, tmp_path / "a.csv"))
    assert len(back.frames) == 4 and back.header.extra["format"] == "skeleton_csv"
    for fa, fb in zip(take.frames, back.frames):
        assert fb.frame_index == fa.frame_index
        assert fb.timestamp_us == fa.timestamp_us - take.frames[0].timestamp_us
        assert [u.user_id for u in fb.users] == [1, 4]
        for ua, ub in zip(fa.users, fb.users):
            seen = ua.confidence > 0
            np.testing.assert_allclose(ub.positions_mm[seen], ua.positions_mm[seen], atol=5e-4)
            assert np.isnan(ub.positions_mm[~seen]).all()
            np.testing.assert_array_equal(ub.confidence, ua.confidence)
    track = take.to_track(4)
    again = I.load_skeleton_csv(I.save_skeleton_csv(track, tmp_path / "t.csv")).to_track()
    assert again.user_id == 4
    np.testing.assert_allclose(again.positions_mm, track.positions_mm, atol=5e-4)
    np.testing.assert_allclose(again.time_s, track.time_s, atol=1e-6)
    np.testing.assert_array_equal(again.frame_index, track.frame_index)


GOOD = "frame,time_s,user,joint,x_mm,y_mm,z_mm,confidence\n0,0.0,1,HEAD,1,2,3,1\n0,0.0,1,NECK,1,2,3,1\n"


@pytest.mark.parametrize("text, line, field, words", [
    ("frame,time,user,joint,x_mm,y_mm,z_mm,confidence\n", 1, None, "expected the header"),
    (GOOD + "1,0.033,1,ELBOW,1,2,3,1\n", 4, "joint", "joint names"),
    (GOOD + "1,0.033,1,HEAD,1,abc,3,1\n", 4, "y_mm", "expected a number"),
    (GOOD + "1,0.033,1,HEAD,1,2,3,1.5\n", 4, "confidence", "[0, 1]"),
    (GOOD + "x,0.033,1,HEAD,1,2,3,1\n", 4, "frame", "integer"),
    (GOOD + "1,0.033,1,HEAD,1,2,3\n", 4, None, "8 comma-separated"),
    (GOOD + "0,0.0,1,HEAD,1,2,3,1\n", 4, "joint", "twice"),
    (GOOD + "0,0.5,1,TORSO,1,2,3,1\n", 4, "time_s", "every row of frame 0"),
    (GOOD + "1,0.0,1,HEAD,1,2,3,1\n", 4, "time_s", "previous frame"),
    (GOOD + "1,0.1,1,HEAD,1,2,3,1\n0,0.2,1,HEAD,1,2,3,1\n", 5, "frame", "increasing order"),
    (GOOD + "1,0.1,1,HEAD,1,2,3,inf\n", 4, "confidence", "finite"),
])
def test_csv_bad_rows_name_line_field_and_expectation(tmp_path, text, line, field, words):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(I.ImportFormatError) as err:
        I.load_skeleton_csv(path)
    e = err.value
    assert (e.line, e.field) == (line, field)
    assert words in str(e) and str(path) in str(e) and f"line {line}" in str(e)


def test_csv_accepts_unseen_joints_and_windows_line_ends(tmp_path):
    path = tmp_path / "crlf.csv"
    path.write_bytes(b"frame,time_s,user,joint,x_mm,y_mm,z_mm,confidence\r\n0,0,1,HEAD,,,,0\r\n0,0,1,NECK,nan,nan,nan,0\r\n"
                     b"3,0.1,2,TORSO,10,20,30,0.5\r\n")
    take = I.load_skeleton_csv(path)
    assert [f.frame_index for f in take.frames] == [0, 3]
    assert take.frames[0].users[0].state == T.SKELETON_NONE
    assert take.frames[1].users[0].positions_mm[J["TORSO"]].tolist() == [10, 20, 30]


def test_csv_nan_coordinates_with_confidence_are_read_as_unseen_not_refused(tmp_path):
    """Issue 8 item 5: a NaN (or empty) coordinate is a joint a sensor cannot produce: the bake counts it as
    unseen (core.sensor_range). Before, a row like this refused the whole file."""
    import csv
    import io
    text = GOOD + "1,0.033,1,HEAD,1,2,,1\n1,0.033,1,NECK,nan,NaN,nan,0.5\n"
    path = tmp_path / "nan.csv"
    path.write_text(text)
    take = I.load_skeleton_csv(path)
    u = take.frames[1].users[0]
    assert np.isnan(u.positions_mm[J["HEAD"], 2]) and u.confidence[J["HEAD"]] == 1
    assert np.isnan(u.positions_mm[J["NECK"]]).all() and u.confidence[J["NECK"]] == 0.5
    reader = csv.reader(io.StringIO(text))
    next(reader)
    from test_take import assert_frames_equal
    assert_frames_equal(I._csv_frames_fast(text), I._csv_frames_checked("x.csv", reader))


def test_csv_fast_reader_agrees_with_the_checked_reader(tmp_path):
    """load_skeleton_csv parses column-wise and falls back to the row-by-row reader on anything
    odd; on valid files both must give the same frames."""
    import csv
    import io
    from test_take import assert_frames_equal
    take = small_take()
    texts = [I.save_skeleton_csv(take, tmp_path / "a.csv").read_text(),
             I.save_skeleton_csv(take.to_track(4), tmp_path / "b.csv").read_text(),
             GOOD + "2,0.5,3,TORSO, 1.5 ,NaN,3,0\n2,0.5,-1,HEAD,1,2,3,0.25\n2,0.5,3,HEAD,,,,0\n"]
    for text in texts:
        fast = I._csv_frames_fast(text)
        assert fast is not None
        reader = csv.reader(io.StringIO(text))
        next(reader)
        assert_frames_equal(fast, I._csv_frames_checked("x.csv", reader))
    assert I._csv_frames_fast(GOOD + '0,0.0,1,"TORSO",1,2,3,1\n') is None   # quoting: the csv module's job


def test_load_any_dispatches_and_explains_unknown_formats(tmp_path):
    take = small_take()
    csv_path = I.save_skeleton_csv(take, tmp_path / "x.csv")
    kmt = T.write_take(tmp_path / "x.kmt", take)
    assert len(I.load_any(csv_path).frames) == 4
    assert len(I.load_any(kmt).frames) == 4
    odd = tmp_path / "odd.txt"
    odd.write_text("1 2 3\n")
    with pytest.raises(I.ImportFormatError, match="unknown skeleton format") as err:
        I.load_any(odd)
    assert str(odd) in str(err.value) and "MSRC-12" in str(err.value)
    binary = tmp_path / "b.dat"
    binary.write_bytes(b"\x00\xff\xfe garbage")
    with pytest.raises(I.ImportFormatError):
        I.load_any(binary)


# ----------------------------------------------------------------------------------------------
# Real recordings

MSRC = {"P2_2_1_p05": 632, "P2_2_2_p05": 519, "P2_2_3_p05": 618, "P2_2_8_p05": 749, "P2_2_11_p05": 748,
        "P3_1_7_p01": 784, "P3_1_12_p01": 586}
UTK = {"s01_e01": 560, "s02_e01": 597, "s03_e02": 875}


def assert_nite_convention(track, raw_ankle_foot_z=None):
    """The performer stands in front of the camera (Z positive, hips farther than the feet are
    high), upright (Y up), and the labelled left shoulder is at larger X."""
    p = track.positions_mm
    valid = track.valid
    both = valid[:, J["LEFT_SHOULDER"]] & valid[:, J["RIGHT_SHOULDER"]]
    lr = p[both, J["LEFT_SHOULDER"], 0] - p[both, J["RIGHT_SHOULDER"], 0]
    assert np.mean(lr > 0) > 0.95, "left shoulder must be at larger X (NiTE, unmirrored)"
    assert np.nanmedian(p[:, J["TORSO"], 2]) > 1000                         # metres -> mm, in front
    assert np.nanmedian(p[:, J["HEAD"], 1] - p[:, J["LEFT_FOOT"], 1]) > 1000  # Y up
    if raw_ankle_foot_z is not None:
        # Facing the camera: each SDK foot point (instep) is nearer the camera than its ankle.
        ankle_z, foot_z = raw_ankle_foot_z
        assert np.median(foot_z - ankle_z) < 0


def assert_plausible_bones(track):
    p = track.positions_mm

    def length(a, b):
        return np.nanmedian(np.linalg.norm(p[:, J[a]] - p[:, J[b]], axis=1))
    for side in ("LEFT", "RIGHT"):
        assert 180 < length(f"{side}_SHOULDER", f"{side}_ELBOW") < 400
        assert 180 < length(f"{side}_ELBOW", f"{side}_HAND") < 420
        assert 250 < length(f"{side}_HIP", f"{side}_KNEE") < 650
        assert 220 < length(f"{side}_KNEE", f"{side}_FOOT") < 550
    assert 200 < length("LEFT_SHOULDER", "RIGHT_SHOULDER") < 500
    assert 100 < length("NECK", "HEAD") < 350


@pytest.mark.parametrize("name", sorted(MSRC))
def test_msrc12_real_files(name):
    path = shared_path("kinect", "msrc12", f"{name}.csv")
    take = I.load_msrc12(path)
    assert len(take.frames) == MSRC[name]                       # tracked rows, per the data README
    raw = np.loadtxt(path)
    first = int(np.argmax((raw[:, 1:] != 0).any(axis=1)))
    assert take.header.extra["skipped_leading_rows"] == first
    track = take.to_track()
    assert 29 < track.frame_rate < 31.5
    assert (np.diff(track.time_s) > 0).all()
    # Metres -> mm and the X flip, checked on one raw value.
    head_sdk = raw[first, 1 + 3 * 4: 1 + 3 * 4 + 3]
    np.testing.assert_allclose(track.positions_mm[0, J["HEAD"]], [-head_sdk[0] * 1e3, head_sdk[1] * 1e3,
                                                                   head_sdk[2] * 1e3], rtol=1e-6)
    joints = raw[first:, 1:].reshape(-1, 20, 4)
    assert_nite_convention(track, (joints[:, 14, 2], joints[:, 15, 2]))
    assert_plausible_bones(track)
    assert I.load_any(path).frames[0].timestamp_us == take.frames[0].timestamp_us


@pytest.mark.parametrize("name", sorted(UTK))
def test_utkinect_real_files(name):
    path = shared_path("kinect", "utkinect", f"joints_{name}.txt")
    take = I.load_utkinect(path)
    assert len(take.frames) == UTK[name]
    raw = np.loadtxt(path)
    track = take.to_track()
    assert (np.diff(track.time_s) > 0).all()                   # repeated frame indices spread in time
    np.testing.assert_array_equal(track.frame_index, raw[:, 0].astype(int))
    span = (raw[-1, 0] - raw[0, 0]) / 30.0
    assert track.time_s[-1] == pytest.approx(span, abs=1 / 30)  # 30 Hz on the sensor's frame index
    assert take.header.extra["sequences"][0]["rows"] == UTK[name]
    assert "sitDown" in take.header.extra["actions"]           # actionLabel.txt beside the file
    joints = raw[:, 1:].reshape(-1, 20, 3)
    assert_nite_convention(track, (joints[:, 14, 2], joints[:, 15, 2]))
    assert_plausible_bones(track)
    assert len(I.load_any(path).frames) == UTK[name]


def test_kinect_v2_json_real_file():
    path = shared_path("kinect", "kinectron_v2", "recorded_skeleton.json")
    take = I.load_kinect_v2_json(path)
    assert len(take.frames) == 286
    track = take.to_track()
    assert track.user_id == 1
    assert track.time_s[-1] == pytest.approx(9.6, abs=0.1)
    raw = json.loads(path.read_text())
    cam = np.array([[[j["cameraX"], j["cameraY"], j["cameraZ"]] for j in b["joints"]] for b in raw])
    assert_nite_convention(track, (cam[:, 14, 2], cam[:, 15, 2]))
    assert_plausible_bones(track)
    # Orientations kept, in NiTE axes: a Kinect v2 joint's Y axis runs along the bone from its parent,
    # which must hold on the converted positions too (it would fail with the flip missing from
    # either the positions or the quaternions).
    q = track.orientations
    assert q is not None and np.isnan(q[:, J["HEAD"]]).all()  # the SDK gives no head orientation
    for joint, parent in (("LEFT_ELBOW", "LEFT_SHOULDER"), ("RIGHT_ELBOW", "RIGHT_SHOULDER"),
                          ("LEFT_KNEE", "LEFT_HIP"), ("RIGHT_KNEE", "RIGHT_HIP"), ("NECK", "TORSO")):
        y = _rotate_y(q[:, J[joint]])
        bone = track.positions_mm[:, J[joint]] - track.positions_mm[:, J[parent]]
        bone /= np.linalg.norm(bone, axis=1, keepdims=True)
        assert np.median(np.sum(y * bone, axis=1)) > 0.95, joint
    assert I.load_any(path).header.extra["format"] == "kinect_v2_json"


def _rotate_y(q):
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    # Second column of the rotation matrix of a unit quaternion (x, y, z, w).
    return np.stack([2 * (x * y - z * w), 1 - 2 * (x * x + z * z), 2 * (y * z + x * w)], axis=1)


def test_kinectfaker_derived_csv():
    path = shared_path("kinect", "kinectfaker_v1", "test_file_skeleton_positions.csv")
    take = I.load_any(path)
    assert len(take.frames) == 150
    track = take.to_track()
    assert_nite_convention(track)
    assert_plausible_bones(track)
    assert set(np.unique(track.confidence)) <= {0.0, 0.5, 1.0}


def test_real_format_errors_name_the_line(tmp_path):
    src = shared_path("kinect", "msrc12", "P2_2_1_p05.csv")
    lines = src.read_text().splitlines()
    cols = lines[30].split()
    cols[17] = "1.2.3"
    lines[30] = " ".join(cols)
    bad = tmp_path / "P2_bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(I.ImportFormatError) as err:
        I.load_msrc12(bad)
    assert (err.value.line, err.value.field) == (31, "18") and "'1.2.3'" in str(err.value)

    short = tmp_path / "joints_s01_e01.txt"
    short.write_text("190 0.1 0.2\n")
    with pytest.raises(I.ImportFormatError, match="expected 61 numbers per line") as err:
        I.load_utkinect(short)
    assert err.value.line == 1

    js = tmp_path / "k.json"
    body = json.loads(shared_path("kinect", "kinectron_v2", "recorded_skeleton.json").read_text())[:3]
    body[2]["joints"][5]["cameraY"] = "high"
    js.write_text(json.dumps(body))
    with pytest.raises(I.ImportFormatError, match=r"element 2, joint 5 \(ElbowLeft\)") as err:
        I.load_kinect_v2_json(js)
    assert err.value.field == "cameraY"
    js.write_text("[{\"joints\": [}")
    with pytest.raises(I.ImportFormatError, match="expected JSON") as err:
        I.load_kinect_v2_json(js)
    assert err.value.line == 1


def test_utkinect_index_restart_is_a_new_sequence(tmp_path):
    """Two recordings in one file (the frame index starts again): time keeps running forward."""
    a = shared_path("kinect", "utkinect", "joints_s01_e01.txt").read_text().splitlines()
    b = shared_path("kinect", "utkinect", "joints_s02_e01.txt").read_text().splitlines()
    path = tmp_path / "joints_s01_e01.txt"
    path.write_text("\n".join(a[:100] + b[:50]) + "\n")
    take = I.load_utkinect(path)
    track = take.to_track()
    assert len(track) == 150 and (np.diff(track.time_s) > 0).all()
    seq = take.header.extra["sequences"]
    assert [s["rows"] for s in seq] == [100, 50]
    assert seq[1]["first_frame_index"] == int(b[0].split()[0])


def test_msrc12_zero_row_mid_recording_is_a_frame_without_a_user(tmp_path):
    lines = shared_path("kinect", "msrc12", "P2_2_2_p05.csv").read_text().splitlines()
    cols = lines[100].split()
    lines[100] = " ".join([cols[0]] + ["0"] * 80)
    path = tmp_path / "P2_zero.csv"
    path.write_text("\n".join(lines) + "\n")
    take = I.load_msrc12(path)
    assert len(take.frames) == 519
    k = 100 - take.header.extra["skipped_leading_rows"]
    assert take.frames[k].users == []
    track = take.to_track()
    assert np.isnan(track.positions_mm[k]).all() and (track.confidence[k] == 0).all()
    assert track.valid[k - 1].all() and track.valid[k + 1].all()


# ----------------------------------------------------------------------------------------------
# Issue 11: bad input is one clear line, bounded by what the data means

from kinect_mocap.core import pipeline, timing  # noqa: E402


def _utkinect_text(indices) -> str:
    rng = np.random.default_rng(1)
    rows = []
    for k in indices:
        joints = rng.normal(size=60) * 0.2 + 1.0
        rows.append(" ".join([f"{k:.0f}"] + [f"{v:.5f}" for v in joints]))
    return "\n".join(rows) + "\n"


def test_a_huge_utkinect_frame_index_is_refused_without_allocating_for_it(tmp_path):
    import tracemalloc
    path = tmp_path / "joints_s01_e01.txt"
    path.write_text(_utkinect_text([36, 40, 44, 48, 1e9]))
    tracemalloc.start()
    with pytest.raises(pipeline.PipelineInputError) as err:
        pipeline.load_input(path)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    message = str(err.value)
    assert str(path) in message and "frame 5" in message and "split the take" in message
    assert peak < 50 << 20, f"{peak / 1e6:.0f} MB allocated for a 5-row file"
    path.write_text(_utkinect_text([36, 40, 1e300]))
    with pytest.raises(pipeline.PipelineInputError, match="2\\^53"):
        pipeline.load_input(path)


def _csv(rows_by_frame) -> str:
    lines = [I.CSV_HEADER]
    for frame, t in rows_by_frame:
        for j, name in enumerate(JOINTS):
            lines.append(f"{frame},{t},1,{name},{j * 10},{1000 + j},2500,1")
    return "\n".join(lines) + "\n"


def test_a_huge_timestamp_gap_is_refused_naming_the_frame(tmp_path):
    path = tmp_path / "gap.csv"
    path.write_text(_csv([(0, 0.0), (1, 0.033), (2, 86400.0), (3, 86400.033)]))
    with pytest.raises(pipeline.PipelineInputError) as err:
        pipeline.load_input(path)
    assert "gap.csv" in str(err.value) and "frame 3" in str(err.value) and f"{timing.MAX_GAP_S:g} s" in str(err.value)
    # A pause under the stated maximum is kept: frames are the duration's, bounded.
    path.write_text(_csv([(0, 0.0), (1, 0.033), (2, 5.0)]))
    track = pipeline.load_input(path)
    assert timing.plan_frames(track.time_s, 30).n_frames == 151


def test_timestamps_backwards_or_repeated_in_a_take_are_one_clear_error(tmp_path):
    take = small_take()
    take.frames[2].timestamp_us = take.frames[1].timestamp_us          # repeated
    path = T.write_take(tmp_path / "repeat.kmt", take)
    with pytest.raises(pipeline.PipelineInputError, match="repeat.kmt: frame 3 .*repeats"):
        pipeline.load_input(path)
    take.frames[2].timestamp_us = take.frames[0].timestamp_us - 1_000_000   # backwards
    path = T.write_take(tmp_path / "back.kmt", take)
    with pytest.raises(pipeline.PipelineInputError, match="back.kmt: frame 3 .*goes back"):
        pipeline.load_input(path)
    take.frames[2].timestamp_us = 2 ** 64 - 1                              # a wild uint64
    path = T.write_take(tmp_path / "wild.kmt", take)
    with pytest.raises(pipeline.PipelineInputError, match="wild.kmt: frame [34] "):
        pipeline.load_input(path)


def test_a_csv_missing_a_column_names_it_and_an_empty_file_is_called_empty(tmp_path):
    path = tmp_path / "cols.csv"
    text = _csv([(0, 0.0), (1, 0.033)]).splitlines()
    text[0] = "frame,time_s,user,joint,x_mm,y_mm,confidence"
    path.write_text("\n".join(text) + "\n")
    with pytest.raises(I.ImportFormatError, match="cols.csv: line 1: skeleton CSV header: missing column z_mm"):
        I.load_any(path)
    path = tmp_path / "cols.txt"                       # the extension does not decide it
    path.write_text("frame,time,user,joint,x_mm,y_mm,z_mm,confidence\n")
    with pytest.raises(I.ImportFormatError, match="missing column time_s; unknown column 'time'"):
        I.load_any(path)
    empty = tmp_path / "empty.csv"
    empty.write_bytes(b"")
    with pytest.raises(pipeline.PipelineInputError, match="empty.csv: empty file \\(0 bytes\\)"):
        pipeline.load_input(empty)
    blank = tmp_path / "blank.json"
    blank.write_text("\n  \n")
    with pytest.raises(I.ImportFormatError, match="blank.json: empty file"):
        I.load_any(blank)


def test_frame_rule_one_count_for_every_consumer():
    t = np.arange(286) / 30.0
    t[100:] += 3 / 30.0                               # three dropped frames
    plan = timing.plan_frames(t, timing.take_rate(t, 30.0))
    assert (plan.n_frames, plan.fps, plan.n_samples) == (289, 30.0, 286)
    assert plan.describe() == "289 frames at 30 fps (286 samples over 9.60 s)"
    # UTKinect: samples every 2-6 sensor frames of a 30 Hz clock all land on whole frames.
    steps = np.random.default_rng(0).choice([2, 4, 6], 559)
    t = np.concatenate([[0], np.cumsum(steps)]) / 30.0
    assert timing.measured_rate(t) == pytest.approx(7.5)
    plan = timing.plan_frames(t, timing.take_rate(t, 30.0))
    assert plan.fps == 30.0 and plan.exact_samples == 560
    q = np.tile([1.0, 0, 0, 0], (560, 15, 1))
    q[:, 0] = np.stack([np.cos(t / 4), np.sin(t / 4), 0 * t, 0 * t], 1)
    out = timing.resample_quats(q, t, plan)
    frames = np.round(t * 30).astype(int)
    assert np.allclose(out[frames], q)                # every sample kept exactly
    with pytest.raises(timing.TimingError, match="more than"):
        timing.plan_frames(np.arange(0, 600.0, 5.0), 1000.0)   # 10 min at 1000 fps: 600001 frames

"""The take format: round trip, a cut at every byte, corruption, crash recovery, the stream decoder."""
from __future__ import annotations

import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

from kinect_mocap.core import take as T
from kinect_mocap.core.joints import JOINT_COUNT

REPO = Path(__file__).resolve().parents[1]


def make_frames(n=5, seed=0):
    """Frames with everything the format carries: two users (one with orientations), floor on
    some frames, NaN and confidence-0 joints, a non-tracked user, large timestamps."""
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n):
        pos = (rng.normal(size=(JOINT_COUNT, 3)) * 300 + [0, 0, 2500]).astype(np.float32)
        conf = rng.choice([0.0, 0.5, 1.0], JOINT_COUNT).astype(np.float32)
        pos[3] = np.nan
        users = [T.UserSkeleton(1, T.SKELETON_TRACKED, pos, conf)]
        if i % 2 == 0:
            q = rng.normal(size=(JOINT_COUNT, 4)).astype(np.float32)
            q /= np.linalg.norm(q, axis=1, keepdims=True)
            users.append(T.UserSkeleton(7, T.SKELETON_CALIBRATING if i == 0 else T.SKELETON_TRACKED,
                                        rng.normal(size=(JOINT_COUNT, 3)).astype(np.float32) * 100,
                                        np.ones(JOINT_COUNT, np.float32), q,
                                        rng.random(JOINT_COUNT).astype(np.float32)))
        if i % 3 == 1:
            frames.append(T.SkeletonFrame(1_700_000_000_000_000 + i * 33_367, 10_000 + 2 * i, users,
                                          np.array([10, -900, 2400], np.float32),
                                          np.array([0, 0.99, 0.14], np.float32), 0.75))
        else:
            frames.append(T.SkeletonFrame(1_700_000_000_000_000 + i * 33_367, 10_000 + 2 * i, users))
    return frames


HEADER = T.TakeHeader(T.FORMAT_VERSION, "unit-test", True, 30.0, "2026-01-01T00:00:00Z", {"sensor": "test", "n": 3})


def assert_frames_equal(a, b):
    assert len(a) == len(b)
    for fa, fb in zip(a, b):
        assert (fa.timestamp_us, fa.frame_index) == (fb.timestamp_us, fb.frame_index)
        assert fa.floor_confidence == pytest.approx(fb.floor_confidence)
        for x, y in ((fa.floor_point_mm, fb.floor_point_mm), (fa.floor_normal, fb.floor_normal)):
            assert (x is None) == (y is None)
            if x is not None:
                np.testing.assert_array_equal(x, y)
        assert len(fa.users) == len(fb.users)
        for ua, ub in zip(fa.users, fb.users):
            assert (ua.user_id, ua.state) == (ub.user_id, ub.state)
            np.testing.assert_array_equal(ua.positions_mm, ub.positions_mm)
            np.testing.assert_array_equal(ua.confidence, ub.confidence)
            assert (ua.orientations is None) == (ub.orientations is None)
            if ua.orientations is not None:
                np.testing.assert_array_equal(ua.orientations, ub.orientations)
                np.testing.assert_array_equal(ua.orientation_confidence, ub.orientation_confidence)


def test_round_trip_keeps_every_field(tmp_path):
    frames = make_frames(6)
    path = T.write_take(tmp_path / "a.kmt", frames, HEADER)
    take = T.read_take(path)
    assert take.header == HEADER
    assert take.truncated_at is None and take.complete
    assert_frames_equal(take.frames, frames)
    assert path.read_bytes().startswith(T.MAGIC)
    assert [p.name for p in tmp_path.iterdir()] == ["a.kmt"]   # no temporary left behind
    take.frames[0].users[0].positions_mm[0, 0] = 1.0           # decoded arrays are the caller's own


def test_write_take_replaces_atomically_and_keeps_images(tmp_path):
    path = tmp_path / "b.kmt"
    path.write_bytes(b"old contents")
    depth = (np.arange(12, dtype=np.uint16).reshape(3, 4) * 250)
    colour = np.arange(3 * 4 * 3, dtype=np.uint8).reshape(3, 4, 3)
    take = T.Take(HEADER, make_frames(3),
                  images=[T.ImageRecord("depth", 4, 3, 1_700_000_000_000_000, depth),
                          T.ImageRecord("color", 4, 3, 1_700_000_000_040_000, colour)])
    T.write_take(path, take)
    without = T.read_take(path)
    assert len(without.frames) == 3 and without.images == []
    back = T.read_take(path, load_images=True)
    assert [im.kind for im in back.images] == ["depth", "color"]
    np.testing.assert_array_equal(back.images[0].pixels, depth)
    np.testing.assert_array_equal(back.images[1].pixels, colour)


def small_take_bytes():
    """A small take with an image and a record type from the future between frames, and where each
    frame record ends."""
    frames = make_frames(4)
    parts = [T.encode_header(HEADER)]
    frame_ends = []
    for i, f in enumerate(frames):
        if i == 1:
            parts.append(T.encode_image("depth", 3, 2, f.timestamp_us, np.full((2, 3), 1234, np.uint16)))
        if i == 2:
            parts.append(T.encode_record(200, 9, b"a record type this reader does not know"))
        parts.append(T.encode_frame(f))
        frame_ends.append(sum(map(len, parts)))
    parts.append(T.encode_end(len(frames)))
    return b"".join(parts), frames, frame_ends


def test_cut_at_every_byte_reads_every_complete_frame(tmp_path):
    data, frames, frame_ends = small_take_bytes()
    path = tmp_path / "cut.kmt"
    header_end = len(T.encode_header(HEADER))
    record_starts = set(_record_offsets(data)) | {len(data)}
    path.write_bytes(data)
    for cut in range(len(data), -1, -1):            # shortening one file: cheap on a busy disk
        os.truncate(path, cut)
        take = T.read_take(path)                    # never raises
        expect = sum(1 for e in frame_ends if e <= cut)
        assert len(take.frames) == expect, cut
        assert_frames_equal(take.frames, frames[:expect])
        if cut >= header_end:
            assert take.header == HEADER
        boundary = cut in record_starts
        if not boundary:
            assert take.truncated_at is not None and take.truncated_at <= cut
        assert take.complete == (cut == len(data))


def test_unknown_record_types_are_skipped_but_framing_is_checked(tmp_path):
    data, frames, _ = small_take_bytes()
    take = T.read_take(_write(tmp_path, data))
    assert_frames_equal(take.frames, frames)
    assert take.complete


def _write(tmp_path, data, name="t.kmt"):
    p = tmp_path / name
    p.write_bytes(data)
    return p


def _record_offsets(data):
    offsets, pos = [], 0
    while pos < len(data):
        offsets.append(pos)
        length = struct.unpack_from("<I", data, pos + 4)[0]
        pos += T.RECORD_HEADER_SIZE + length
    return offsets


def test_corrupt_payload_in_the_middle_names_file_and_offset(tmp_path):
    data = T.encode_header(HEADER) + b"".join(T.encode_frame(f) for f in make_frames(5))
    offsets = _record_offsets(data)
    bad = bytearray(data)
    bad[offsets[2] + T.RECORD_HEADER_SIZE + 60] ^= 0x40       # inside frame 2's payload
    path = _write(tmp_path, bytes(bad), "mid.kmt")
    for strict in (False, True):
        with pytest.raises(T.TakeFormatError) as err:
            T.read_take(path, strict=strict)
        assert err.value.offset == offsets[2]
        assert str(path) in str(err.value) and f"byte {offsets[2]}" in str(err.value)
        assert "checksum" in err.value.reason


def test_corrupt_length_in_the_middle_is_caught_by_the_header_checksum(tmp_path):
    data = T.encode_header(HEADER) + b"".join(T.encode_frame(f) for f in make_frames(5))
    offsets = _record_offsets(data)
    bad = bytearray(data)
    struct.pack_into("<I", bad, offsets[3] + 4, 0x7FFFFFF0)    # an absurd length
    with pytest.raises(T.TakeFormatError) as err:
        T.read_take(_write(tmp_path, bytes(bad)))
    assert err.value.offset == offsets[3]
    assert "header checksum" in err.value.reason


def test_impossible_length_with_valid_checksum_is_reported(tmp_path):
    head = struct.pack("<2sBBII", b"KM", T.REC_FRAME, 1, T.MAX_PAYLOAD + 4, 0)
    rec = head + struct.pack("<I", zlib.crc32(head))
    data = T.encode_header(HEADER) + rec + T.encode_frame(make_frames(1)[0])
    with pytest.raises(T.TakeFormatError) as err:
        T.read_take(_write(tmp_path, data))
    assert "impossible record length" in err.value.reason
    assert err.value.offset == len(T.encode_header(HEADER))


def test_damaged_tail_is_ignored_unless_strict(tmp_path):
    frames = make_frames(4)
    data = T.encode_header(HEADER) + b"".join(T.encode_frame(f) for f in frames)
    offsets = _record_offsets(data)
    bad = bytearray(data)
    bad[-5] ^= 0xFF                                            # the last frame's payload
    path = _write(tmp_path, bytes(bad))
    take = T.read_take(path)
    assert take.truncated_at == offsets[-1]
    assert_frames_equal(take.frames, frames[:3])
    with pytest.raises(T.TakeFormatError) as err:
        T.read_take(path, strict=True)
    assert err.value.offset == offsets[-1]
    # Zeros after a crash (a file system extending the file without the data) are a tail too.
    path = _write(tmp_path, data + b"\0" * 100, "zeros.kmt")
    assert T.read_take(path).truncated_at == len(data)
    with pytest.raises(T.TakeFormatError):
        T.read_take(path, strict=True)


def test_unknown_versions_and_foreign_files_are_rejected(tmp_path):
    frame = T.encode_frame(make_frames(1)[0])
    payload = frame[T.RECORD_HEADER_SIZE:]
    future = T.encode_record(T.REC_FRAME, 2, payload)
    data = T.encode_header(HEADER) + future + frame
    with pytest.raises(T.TakeFormatError) as err:
        T.read_take(_write(tmp_path, data, "v.kmt"))
    assert "version 2" in err.value.reason and err.value.offset == len(T.encode_header(HEADER))

    newer = T.TakeHeader(T.FORMAT_VERSION + 1, "x", False, 30.0, "now", {})
    with pytest.raises(T.TakeFormatError, match="newer than this reader"):
        T.read_take(_write(tmp_path, T.encode_header(newer) + frame, "new.kmt"))

    csv = _write(tmp_path, b"frame,time_s,user,joint,x_mm,y_mm,z_mm,confidence\n", "x.kmt")
    with pytest.raises(T.TakeFormatError, match="not a kinect_mocap take") as err:
        T.read_take(csv)
    assert err.value.offset == 0

    empty = T.read_take(_write(tmp_path, b"", "empty.kmt"))
    assert empty.frames == [] and empty.truncated_at == 0


def test_writer_flushes_each_frame_and_refuses_to_clobber(tmp_path):
    path = tmp_path / "w.kmt"
    frames = make_frames(4)
    with T.TakeWriter(path, HEADER, fsync_every=2) as w:
        for k, f in enumerate(frames):
            w.append(f)
            # Readable while being written: every appended frame is already in the file.
            assert len(T.read_take(path).frames) == k + 1
    assert T.read_take(path).complete
    with pytest.raises(FileExistsError, match="append_to"):
        T.TakeWriter(path, HEADER)


CRASH_SCRIPT = r"""
import os, sys
sys.path.insert(0, {addon!r})
sys.path.insert(0, {tests!r})
from test_take import make_frames, HEADER
from kinect_mocap.core import take as T
frames = make_frames(5)
w = T.TakeWriter({path!r}, HEADER, fsync_every=1000)
for f in frames:
    w.append(f)
half = T.encode_frame(frames[0])
os.write(w._fd, half[: len(half) // 2])   # the process dies in the middle of writing a record
os._exit(3)
"""


def test_append_after_a_real_crash(tmp_path):
    path = tmp_path / "crash.kmt"
    script = CRASH_SCRIPT.format(addon=str(REPO / "addon"), tests=str(REPO / "tests"), path=str(path))
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 3, proc.stderr
    crashed = T.read_take(path)
    assert len(crashed.frames) == 5 and crashed.truncated_at is not None and not crashed.complete
    size = path.stat().st_size

    more = make_frames(3, seed=1)
    with T.TakeWriter.append_to(path) as w:
        assert w.recovered_bytes == size - crashed.truncated_at
        assert w.frames_written == 5
        for f in more:
            w.append(f)
    back = T.read_take(path, strict=True)
    assert back.complete and back.truncated_at is None
    assert_frames_equal(back.frames, make_frames(5) + more)

    # Continuing a cleanly closed take drops its end record: still one clean sequence.
    with T.TakeWriter.append_to(path) as w:
        w.append(more[0])
    again = T.read_take(path, strict=True)
    assert len(again.frames) == 9 and again.complete


def test_append_refuses_a_take_corrupt_in_the_middle(tmp_path):
    data = bytearray(T.encode_header(HEADER) + b"".join(T.encode_frame(f) for f in make_frames(4)))
    data[_record_offsets(bytes(data))[2] + 30] ^= 1
    path = _write(tmp_path, bytes(data))
    with pytest.raises(T.TakeFormatError):
        T.TakeWriter.append_to(path)
    assert path.read_bytes() == bytes(data)                    # untouched


def test_append_restarts_a_take_whose_header_was_torn(tmp_path):
    path = _write(tmp_path, T.encode_header(HEADER)[:9])
    with pytest.raises(T.TakeFormatError, match="header"):
        T.TakeWriter.append_to(path)
    with T.TakeWriter.append_to(path, HEADER) as w:
        w.append(make_frames(1)[0])
    assert len(T.read_take(path, strict=True).frames) == 1


def test_to_track_picks_the_most_tracked_user_and_marks_gaps(tmp_path):
    frames = make_frames(6)
    take = T.Take(HEADER, frames)
    track = take.to_track()
    assert track.user_id == 1 and len(track) == 6
    np.testing.assert_allclose(track.time_s, (np.arange(6) * 33_367) * 1e-6)
    np.testing.assert_array_equal(track.frame_index, 10_000 + 2 * np.arange(6))
    c = frames[0].users[0].confidence
    assert np.isnan(track.positions_mm[0][c == 0]).all() and (track.confidence[0][c == 0] == 0).all()
    assert np.isnan(track.positions_mm[:, 3]).all() and (track.confidence[:, 3] == 0).all()
    assert track.mirrored and track.source == "unit-test"
    assert np.isfinite(track.floor_point_mm[1]).all() and np.isnan(track.floor_point_mm[0]).all()
    np.testing.assert_allclose(track.floor_normal[4], [0, 0.99, 0.14], rtol=1e-6)

    seven = take.to_track(7)             # calibrating in frame 0, absent in odd frames
    assert seven.orientations is not None
    assert (seven.confidence[[0, 1, 3, 5]] == 0).all() and np.isnan(seven.positions_mm[[0, 1, 3, 5]]).all()
    assert (seven.confidence[[2, 4]] == 1).all()
    oc = frames[2].users[1].orientation_confidence
    assert np.isfinite(seven.orientations[2]).all() or oc.min() <= 0

    # User 7 tracked in every frame, user 1 lost in one: 7 becomes the performer.
    for k, f in enumerate(frames):
        f.users = [T.UserSkeleton(7, 2, np.zeros((15, 3), np.float32), np.ones(15, np.float32))] + f.users[:1]
        if k == 3:
            f.users[1].state = T.SKELETON_NONE
    assert T.Take(HEADER, frames).to_track().user_id == 7
    with pytest.raises(ValueError, match="user 99"):
        take.to_track(99)


def test_track_round_trip(tmp_path):
    track = T.Take(HEADER, make_frames(6)).to_track()
    again = T.read_take(T.write_take(tmp_path / "t.kmt", T.take_from_track(track))).to_track()
    np.testing.assert_allclose(again.time_s, track.time_s, atol=1e-6)
    np.testing.assert_array_equal(again.frame_index, track.frame_index)
    np.testing.assert_allclose(again.positions_mm, track.positions_mm, rtol=1e-6)   # NaNs in the same places
    np.testing.assert_array_equal(again.confidence, track.confidence.astype(np.float32))
    np.testing.assert_allclose(again.floor_point_mm, track.floor_point_mm)
    assert again.mirrored == track.mirrored and again.source == track.source


def test_stream_decoder_any_split_and_sticky_errors():
    data, frames, _ = small_take_bytes()
    rng = np.random.default_rng(3)
    for trial in range(4):
        dec = T.StreamDecoder("tcp://test")
        out = []
        if trial == 0:
            for b in range(len(data)):
                out += dec.feed(data[b:b + 1])
        else:
            cuts = np.sort(rng.choice(np.arange(1, len(data)), 12, replace=False))
            for a, b in zip([0, *cuts], [*cuts, len(data)]):
                out += dec.feed(data[a:b])
        assert isinstance(out[0], T.TakeHeader) and out[0] == HEADER
        assert_frames_equal([r for r in out if isinstance(r, T.SkeletonFrame)], frames)
        assert [type(r).__name__ for r in out if not isinstance(r, T.SkeletonFrame)] == \
            ["TakeHeader", "ImageRecord", "EndRecord"]
        assert dec.records_skipped == 1 and dec.ended and dec.pending_bytes == 0 and dec.offset == len(data)

    offsets = _record_offsets(data)
    bad = bytearray(data)
    bad[offsets[3] + 20] ^= 0x10
    dec = T.StreamDecoder("tcp://test")
    with pytest.raises(T.TakeFormatError) as err:
        dec.feed(bytes(bad))
    assert err.value.offset == offsets[3] and "tcp://test" in str(err.value)
    assert len(err.value.partial_records) == 3           # header, frame, image before the damage
    with pytest.raises(T.TakeFormatError):
        dec.feed(b"")                                    # stays failed

    dec = T.StreamDecoder()
    with pytest.raises(T.TakeFormatError, match="magic") as err:
        dec.feed(b"HTTP/1.1 400")                        # not our protocol: reported at once
    assert err.value.offset == 0
    with pytest.raises(T.TakeFormatError, match="header record"):
        T.StreamDecoder().feed(T.encode_frame(frames[0]))


def test_bad_frames_are_refused_when_encoding():
    with pytest.raises(ValueError, match="positions_mm"):
        T.encode_frame(T.SkeletonFrame(0, 0, [T.UserSkeleton(1, 2, np.zeros((14, 3)), np.ones(15))]))
    with pytest.raises(ValueError, match="kind"):
        T.encode_image("ir", 2, 2, 0, np.zeros((2, 2)))
    with pytest.raises(TypeError, match="JSON"):
        T.encode_header(T.TakeHeader(extra={"a": object()}))
    with pytest.raises(ValueError, match="user_id"):
        T.encode_frame(T.SkeletonFrame(0, 0, [T.UserSkeleton(40000, 2, np.zeros((15, 3)), np.ones(15))]))
    with pytest.raises(ValueError, match="timestamp_us"):
        T.encode_frame(T.SkeletonFrame(-1, 0, []))


def test_write_take_keeps_frame_order_and_places_images_by_time(tmp_path):
    frames = make_frames(3)
    frames[0].timestamp_us, frames[1].timestamp_us, frames[2].timestamp_us = 300, 100, 200   # as given
    image = T.ImageRecord("depth", 1, 1, 150, np.array([[7]], np.uint16))
    path = T.write_take(tmp_path / "o.kmt", T.Take(HEADER, frames, images=[image]))
    back = T.read_take(path, load_images=True)
    assert [f.timestamp_us for f in back.frames] == [300, 100, 200]
    kinds = [path.read_bytes()[o + 2] for o in _record_offsets(path.read_bytes())]
    assert kinds == [T.REC_HEADER, T.REC_IMAGE, T.REC_FRAME, T.REC_FRAME, T.REC_FRAME, T.REC_END]


def test_ten_thousand_frames_read_fast(tmp_path):
    """Not a timing assertion (bench/ has those): the take stays small enough per frame."""
    frames = make_frames(1) * 10_000
    path = T.write_take(tmp_path / "big.kmt", frames, HEADER)
    assert path.stat().st_size < 10_000 * (T.RECORD_HEADER_SIZE + 48 + T.USER_SIZE + T.USER_SIZE_ORIENTED) + 4096
    take = T.read_take(path)
    assert len(take.frames) == 10_000 and take.complete


def expected_native_frames():
    """The frames native/tests/write_stream.cpp writes, from the same formulas."""
    frames = []
    j = np.arange(JOINT_COUNT, dtype=np.float32)[:, None]
    a = np.arange(3, dtype=np.float32)[None, :]
    ji, ai = np.arange(JOINT_COUNT)[:, None], np.arange(3)[None, :]   # integers first, as the C++ does (+0.0)
    for k in range(3):
        users = [T.UserSkeleton(1, T.SKELETON_TRACKED, (100 * j + 10 * a + k + 0.25).astype(np.float32),
                                (0.5 * (np.arange(JOINT_COUNT) % 3)).astype(np.float32))]
        if k == 1:
            q = np.where((np.arange(JOINT_COUNT) % 2 == 0)[:, None], [0.5, -0.5, 0.5, 0.5], [0, 0, 0, 1])
            users.append(T.UserSkeleton(-2, T.SKELETON_CALIBRATING, (-(ji + ai)).astype(np.float32),
                                        np.ones(JOINT_COUNT, np.float32), q.astype(np.float32),
                                        (np.arange(JOINT_COUNT) % 2).astype(np.float32)))
        ts = 1_000_000_000_000 + 33_333 * k
        if k != 1:
            frames.append(T.SkeletonFrame(ts, 7 + 2 * k, users, np.array([0, -1000.5, 2500], np.float32),
                                          np.array([0, 1, 0], np.float32), 0.75))
        else:
            frames.append(T.SkeletonFrame(ts, 7 + 2 * k, users))
    return frames


def test_native_header_writes_what_python_reads(tmp_path):
    """Cross-language test vector: a C++ program using native/include/kinect_mocap_protocol.h."""
    import shutil
    gxx = shutil.which("g++")
    if gxx is None:
        pytest.skip("g++ not installed: cannot build the native test vector")
    exe = tmp_path / "write_stream"
    warnings = ["-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wsign-conversion", "-Wshadow", "-Werror"]
    build = subprocess.run([gxx, "-std=c++17", *warnings, "-I", str(REPO / "native/include"),
                            str(REPO / "native/tests/write_stream.cpp"), "-o", str(exe)],
                           capture_output=True, text=True, timeout=120)
    assert build.returncode == 0, build.stderr
    out = tmp_path / "native.kmt"
    run = subprocess.run([str(exe), str(out)], capture_output=True, text=True, timeout=30)
    assert run.returncode == 0, run.stderr

    take = T.read_take(out, strict=True, load_images=True)
    assert take.complete and take.truncated_at is None
    assert take.header == T.TakeHeader(1, 'native-test-vector "quoted"\n', True, 29.97, "2026-12-13T00:00:00Z",
                                       {"helper": "write_stream", "n": 3})
    expected = expected_native_frames()
    assert_frames_equal(take.frames, expected)
    depth, colour = take.images
    np.testing.assert_array_equal(depth.pixels, (1000 + np.arange(12)).reshape(3, 4))
    assert depth.timestamp_us == expected[0].timestamp_us + 1
    np.testing.assert_array_equal(colour.pixels.reshape(-1), [10 * (i // 3) + i % 3 for i in range(12)])

    # Byte for byte: every frame record as Python encodes it, and the end record.
    data = out.read_bytes()
    records = [data[o:o + T.RECORD_HEADER_SIZE + struct.unpack_from("<I", data, o + 4)[0]]
               for o in _record_offsets(data)]
    kinds = [r[2] for r in records]
    assert kinds == [T.REC_HEADER, T.REC_FRAME, T.REC_IMAGE, T.REC_IMAGE, T.REC_FRAME, 99, T.REC_FRAME, T.REC_END]
    assert [r for r in records if r[2] == T.REC_FRAME] == [T.encode_frame(f) for f in expected]
    assert records[-1] == T.encode_end(3)
    assert records[2] == T.encode_image("depth", 4, 3, depth.timestamp_us, depth.pixels)

    # And as a stream, fed in pieces.
    dec = T.StreamDecoder("native")
    got = []
    for k in range(0, len(data), 37):
        got += dec.feed(data[k:k + 37])
    assert_frames_equal([r for r in got if isinstance(r, T.SkeletonFrame)], expected)
    assert dec.records_skipped == 1 and dec.ended


def test_any_single_damaged_byte_is_reported_or_cut_never_misread(tmp_path):
    """Flip one byte anywhere: the reader either raises TakeFormatError or returns a prefix of the
    true frames; the stream decoder raises or yields a prefix. Never wrong data, never another error."""
    data, frames, _ = small_take_bytes()
    path = tmp_path / "flip.kmt"
    rng = np.random.default_rng(17)
    outcomes = {"error": 0, "prefix": 0}
    for pos in rng.choice(len(data), 250, replace=False):
        bad = bytearray(data)
        bad[pos] ^= 1 << int(rng.integers(8))
        path.write_bytes(bytes(bad))
        try:
            take = T.read_take(path)
        except T.TakeFormatError as exc:
            assert exc.offset <= pos
            outcomes["error"] += 1
        else:
            assert take.truncated_at is not None and take.truncated_at <= pos
            assert_frames_equal(take.frames, frames[:len(take.frames)])
            outcomes["prefix"] += 1
        dec = T.StreamDecoder()
        got = []
        try:
            for k in range(0, len(bad), 97):
                got += dec.feed(bytes(bad[k:k + 97]))
        except T.TakeFormatError as exc:
            got += exc.partial_records
            assert exc.offset <= pos
        streamed = [r for r in got if isinstance(r, T.SkeletonFrame)]
        assert_frames_equal(streamed, frames[:len(streamed)])
    assert outcomes["error"] > 0 and outcomes["prefix"] > 0    # flips in the last records are a torn tail


# -- issue 11: a take says what it lacks

def test_a_truncated_take_says_how_much_is_missing(tmp_path):
    frames = make_frames(40)
    path = T.write_take(tmp_path / "whole.kmt", frames, HEADER)
    data = path.read_bytes()
    cut = tmp_path / "cut.kmt"
    cut.write_bytes(data[: len(data) // 2 + 7])          # half the file, inside a record
    take = T.read_take(cut)
    note = take.missing()
    assert 0 < len(take.frames) < 40 and not take.complete
    assert f"{len(take.frames)} complete frames" in note and "no end record" in note and "truncated at byte" in note
    damaged = bytearray(data)
    damaged[len(data) // 2:] = b"\xff" * (len(data) - len(data) // 2)    # the second half unreadable
    (tmp_path / "damaged.kmt").write_bytes(bytes(damaged))
    note = T.read_take(tmp_path / "damaged.kmt").missing()
    assert "about" in note and "frames" in note, note
    assert T.read_take(path).missing() is None
    cut_take = T.read_take(cut)
    assert cut_take.to_track(user_id=1).meta["missing"] == cut_take.missing()   # carried to the pipeline


def test_a_cut_off_stream_is_recorded_as_such_with_the_reason(tmp_path):
    import socket
    import threading
    from kinect_mocap.capture.client import StreamClient

    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    port = listener.getsockname()[1]
    frames = make_frames(6)

    def serve():
        conn, _ = listener.accept()
        conn.sendall(T.encode_header(HEADER) + b"".join(T.encode_frame(f) for f in frames))
        conn.close()                                       # no end record: the source went away

    server = threading.Thread(target=serve, daemon=True)
    server.start()
    record = tmp_path / "live.kmt"
    client = StreamClient("127.0.0.1", port, recorder=record)
    try:
        deadline = __import__("time").monotonic() + 10
        while client.state not in ("disconnected", "error") and __import__("time").monotonic() < deadline:
            __import__("time").sleep(0.02)
    finally:
        client.close()
        listener.close()
    take = T.read_take(record)
    assert len(take.frames) == 6 and not take.complete
    assert take.interrupted and "no end-of-stream record" in take.interrupted
    assert "cut off" in take.missing()
    # A reader that predates the record skips it (unknown type) and sees no end record either.
    raw = record.read_bytes()
    assert raw.count(T.encode_end(6)) == 0
    # Appending after a cut-off continues the take (the interrupted record is removed like an end record).
    with T.TakeWriter.append_to(record) as w:
        w.append(frames[0].__class__(frames[-1].timestamp_us + 33_367, 99, []))
    again = T.read_take(record)
    assert again.complete and again.interrupted is None and len(again.frames) == 7

"""The stream client's recording of the bytes as received: only whole records whose checksums the
decoder verified reach the take, the stream's own header and end record are replaced by the take's,
images only when asked, over real loopback sockets."""
from __future__ import annotations

import numpy as np

from kinect_mocap.capture.client import StreamClient
from kinect_mocap.core import take as T
from test_capture_stream import RawServer, make_take

WAIT = 20.0


def test_a_corrupt_stream_records_only_the_sound_records_before_the_damage(tmp_path):
    take = make_take(8, images=True)
    parts = [T.encode_header(take.header)]
    for im in take.images[:2]:
        parts.append(T.encode_image(im.kind, im.width, im.height, im.timestamp_us, im.pixels))
    parts += [T.encode_frame(f) for f in take.frames]
    bad = bytearray(parts[7])          # the 5th frame
    bad[60] ^= 0x01
    server = RawServer(b"".join(parts[:7]) + bytes(bad) + b"".join(parts[8:]))
    path = tmp_path / "cut.kmt"
    client = StreamClient("127.0.0.1", server.port, recorder=path, record_images=True)
    assert client.join(WAIT)
    assert client.state == "error" and client.frames_recorded == 4
    got = T.read_take(path, strict=True, load_images=True)
    # The take ends with the client's word that the stream was cut off (not a clean end record).
    assert not got.complete and got.interrupted
    assert [f.frame_index for f in got.frames] == [f.frame_index for f in take.frames[:4]]
    for a, b in zip(got.frames, take.frames):
        np.testing.assert_array_equal(a.users[0].positions_mm, b.users[0].positions_mm)
    assert [im.kind for im in got.images] == ["depth", "color"]
    assert got.header.extra["recorded_from"] == client.name


def test_the_take_keeps_the_stream_records_byte_for_byte(tmp_path):
    take = make_take(50, images=True)
    stream = [T.encode_header(take.header)] + [T.encode_frame(f) for f in take.frames] + [T.encode_end(50)]
    server = RawServer(b"".join(stream))
    path = tmp_path / "whole.kmt"
    client = StreamClient("127.0.0.1", server.port, recorder=path)
    assert client.join(WAIT) and client.state == "ended"
    data = path.read_bytes()
    body = b"".join(stream[1:-1])
    assert body in data                                   # every frame record exactly as it came
    assert data.endswith(T.encode_end(50)) and data.count(T.encode_end(50)) == 1   # the take's own end record
    assert len(T.read_take(path, strict=True).frames) == 50

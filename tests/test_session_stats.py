"""capture/session.py and capture/take_index.py without Blender: the figures the Session panel shows,
from frames with known timing, and the take list from real take files."""
from __future__ import annotations

import numpy as np
import pytest

from kinect_mocap.capture.session import SessionStats
from kinect_mocap.capture.take_index import list_takes
from kinect_mocap.core import take as T


def frame(i, users=((1, T.SKELETON_TRACKED),), period_us=33_333):
    pos = np.zeros((15, 3), np.float32)
    return T.SkeletonFrame(5_000_000 + i * period_us, 100 + i,
                           [T.UserSkeleton(uid, state, pos, np.ones(15, np.float32)) for uid, state in users])


def test_rates_drops_and_latency_over_the_window():
    clock = [0.0]
    stats = SessionStats(window_s=2.0, clock=lambda: clock[0])
    # 30 fps source, delivered 2 frames at a time every 1/15 s (a bursty transport), frames 40..44 lost.
    arrivals = []
    for i in range(120):
        if 40 <= i < 45:
            continue
        arrive = 1.0 + (i // 2) * (2 / 30) + 0.004
        stats.on_frame(frame(i), arrival=arrive, recorded=True)
        arrivals.append((i, arrive))
    clock[0] = arrivals[-1][1]
    # The UI applies some frames 20 ms after they arrived; one 80 ms late.
    for i, arrive in arrivals[-40::4]:
        stats.on_applied(frame(i).timestamp_us, now=arrive + 0.020)
    stats.on_applied(frame(arrivals[-1][0]).timestamp_us, now=arrivals[-1][1] + 0.080)
    st = stats.snapshot(now=arrivals[-1][1] + 0.08)
    assert st.frames_received == st.frames_recorded == 115 and st.frames_dropped == 5
    assert st.source_fps == pytest.approx(30.0, rel=0.03) and st.stream_fps == pytest.approx(30.0, rel=0.05)
    # Latency counts from the earliest possible delivery: the second frame of a pair arrived with no
    # wait, the first waited 1/30 s for it. The last frame (119) is a second one: 80 ms exactly.
    assert st.latency_worst_ms == pytest.approx(80, abs=0.1)   # (the 33,333 us period drifts 0.04 ms)
    applied = [i for i, _ in arrivals[-40::4]]
    want = sorted([20 + (1000 / 30 if i % 2 == 0 else 0) for i in applied] + [80])
    assert st.latency_samples == len(want)
    assert st.latency_median_ms == pytest.approx(float(np.median(want)), abs=0.1)
    assert st.take_frames == 115 and st.take_duration_s == pytest.approx(119 / 30 * 1.0, rel=0.01)
    # Outside the window, nothing is left of the rates and latencies; the counts stay.
    later = stats.snapshot(now=arrivals[-1][1] + 10)
    assert later.stream_fps == 0 and later.latency_median_ms is None and later.frames_received == 115


def test_users_states_calibration_and_the_hook():
    stats = SessionStats()
    stats.on_frame(frame(0, ((1, T.SKELETON_CALIBRATING),)), arrival=0.0)
    stats.on_frame(frame(1, ((1, T.SKELETON_TRACKED), (2, T.SKELETON_NONE))), arrival=0.03)
    for i in range(2, 40):
        stats.on_frame(frame(i, ((2, T.SKELETON_TRACKED),)), arrival=0.03 * i)
    stats.set_calibration(2, "40% of 30 frames")
    st = stats.snapshot(now=1.2)
    users = {u.user_id: u for u in st.users}
    assert users[1].state == "lost" and users[1].frames_tracked == 1 and not users[1].present
    assert users[2].state == "tracked" and users[2].frames_tracked == 38
    assert users[2].first_seen_s == pytest.approx(0.033333, abs=1e-6)
    assert st.calibration == "user 2: 40% of 30 frames"
    stats.calibration_hook = lambda: "waiting for: both feet on the floor"
    assert stats.snapshot().calibration == "waiting for: both feet on the floor"
    stats.calibration_hook = lambda: 1 / 0
    assert "unavailable" in stats.snapshot().calibration
    stats.calibration_hook = None
    stats.set_calibration(2, None)
    assert stats.snapshot().calibration == ""
    lines = stats.snapshot().lines()
    assert any(line == "User 2: tracked, 38 frames tracked" for line in lines)


def test_the_take_list_reads_each_take_once(tmp_path):
    header = T.TakeHeader(source="t")
    T.write_take(tmp_path / "a.kmt", [frame(i, ((1, 2), (3, 2))) for i in range(31)], header)
    with T.TakeWriter(tmp_path / "b.kmt", header) as w:
        for i in range(10):
            w.append(frame(i, ((2, 2),)))
    cut = T.TakeWriter(tmp_path / "c.kmt", header)
    for i in range(5):
        cut.append(frame(i, ((4, 1),)))      # calibrating only: nobody tracked
    del cut                                  # never closed: no end record
    (tmp_path / "d.kmt").write_bytes(b"KM\x01garbage" * 10)
    (tmp_path / "notes.txt").write_text("not a take")
    takes = {t.path.name: t for t in list_takes(tmp_path)}
    assert set(takes) == {"a.kmt", "b.kmt", "c.kmt", "d.kmt"}
    a, b, c, d = (takes[n] for n in ("a.kmt", "b.kmt", "c.kmt", "d.kmt"))
    assert (a.frames, a.users, a.complete) == (31, (1, 3), True)
    assert a.duration_s == pytest.approx(30 * 0.033333) and "users 1, 3" in a.label
    assert (b.frames, b.users, b.users_text) == (10, (2,), "user 2")
    assert (c.frames, c.users, c.complete) == (5, (), False) and "cut off" in c.label and "nobody tracked" in c.label
    assert d.error and "unreadable" in d.label
    assert list_takes(tmp_path / "absent") == []

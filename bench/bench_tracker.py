"""The open tracker's speed on rendered people (640x480 colour + registered depth, Kinect v1 intrinsics):
per-frame time against MediaPipe's own ``process()`` on the same frames (same settings: the overhead of
lifting, mapping and locking), frames per second with the process pinned to one core, and the latency from a
frame's arrival to its record on the wire (a stream client on loopback, frames arriving at 30 Hz)."""
from __future__ import annotations

import os
import socket
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

CLIP = ("bvh", "bandai_namco", "dataset-1_call_normal_001.bvh")   # not the clip the tests and tuning use
FRAMES = 24


def _frames(shared: Path):
    from kinect_mocap.blender import render_people
    from kinect_mocap.tracker.sources import TumSource
    out = Path(tempfile.mkdtemp(prefix="bench_tracker_"))
    render_people.render_tum(out, clip=shared.joinpath(*CLIP), frames=FRAMES, every=4)
    src = TumSource(str(out))
    return src, list(src.frames())


def _median_ms(fn, items) -> float:
    times = []
    for i, it in enumerate(items):
        t0 = time.perf_counter()
        fn(i, it)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1000)


class _Paced:
    """A live-like source: the rendered frames arriving at 30 Hz, each stamped at its arrival."""
    kind, description, has_depth, mirrored, nominal_fps, live, dropped = "bench", "bench", True, False, 30.0, True, 0

    def __init__(self, frames, intrinsics):
        self._frames, self.intrinsics = frames, intrinsics

    def extra(self):
        return {}

    def frames(self):
        from kinect_mocap.tracker.sources import Frame
        start = time.perf_counter()
        for i, f in enumerate(self._frames):
            due = start + i / 30.0
            while time.perf_counter() < due:
                time.sleep(0.0005)
            yield Frame(i, i / 30.0, f.rgb, f.depth_mm, time.perf_counter())


def run(report) -> None:
    try:
        import bpy  # noqa: F401
        import mediapipe  # noqa: F401
    except ImportError as exc:
        report.skip("tracker per frame", f"{exc}")
        return
    from kinect_mocap.blender.render_people import default_shared_data
    shared = default_shared_data()
    if not shared.joinpath(*CLIP).exists():
        report.skip("tracker per frame", f"shared data missing: {shared.joinpath(*CLIP)}")
        return
    src, frames = _frames(shared)
    old = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(old)})         # one core, before MediaPipe makes its threads
    try:
        from mediapipe.python.solutions import pose as mp_pose
        from kinect_mocap.tracker.pose import PoseTracker
        from kinect_mocap.tracker.session import StreamServer, TrackSession
        warm = frames[:4]
        # Interleaved, frame by frame: the baseline and the tracker see the same load (the cores are shared).
        with mp_pose.Pose(static_image_mode=False, model_complexity=1, enable_segmentation=True) as mp, \
                mp_pose.Pose(static_image_mode=False, model_complexity=1, enable_segmentation=False) as plain, \
                PoseTracker(src.intrinsics) as tr, PoseTracker(None) as mono:
            for f in warm:
                mp.process(f.rgb), plain.process(f.rgb), tr.process(f.rgb, f.depth_mm, 0.0), mono.process(f.rgb)
            t = {"mp": [], "plain": [], "depth": [], "mono": []}
            for rep in range(2):
                for i, f in enumerate(frames):
                    ts = (rep * len(frames) + i) / 30.0
                    for key, call in (("mp", lambda: mp.process(f.rgb)), ("plain", lambda: plain.process(f.rgb)),
                                      ("depth", lambda: tr.process(f.rgb, f.depth_mm, ts)),
                                      ("mono", lambda: mono.process(f.rgb, None, ts))):
                        t0 = time.perf_counter()
                        call()
                        t[key].append(time.perf_counter() - t0)
        a = {k: np.array(v) * 1000 for k, v in t.items()}
        base_ms, plain_ms, track_ms, mono_ms = (float(np.median(a[k])) for k in ("mp", "plain", "depth", "mono"))
        paired = float(np.median(a["depth"] / a["mp"]))
        report({"name": "tracker per frame, depth (640x480, 1 core)", "value": track_ms, "unit": "ms",
                "baseline": "MediaPipe process(), same settings (segmentation on)", "baseline_value": base_ms,
                "ratio": paired, "better": "lower",
                "note": "bar: ratio <= 1.3; ratio = median of per-frame ratios, interleaved"})
        report.add("tracker per frame, monocular (1 core)", mono_ms, "ms",
                   "MediaPipe process(), same settings", base_ms, better="lower")
        report.add("MediaPipe process() with its person mask", base_ms, "ms",
                   "MediaPipe process() without the mask", plain_ms, better="lower",
                   note="what the depth lifting's body mask costs inside MediaPipe")
        report.add("tracked frames per second, depth (1 core)", 1000.0 / track_ms, "fps", "30 fps (Kinect)", 30.0,
                   note="bar: >= 30; the cores are shared with other work, see MediaPipe's own time")
        # Latency: arrival -> record sent to a connected client.
        with PoseTracker(src.intrinsics) as tr:
            for f in warm:
                tr.process(f.rgb, f.depth_mm, 0.0)
            server = StreamServer("127.0.0.1", 0)
            stop = threading.Event()
            got = []

            def client():
                with socket.create_connection((server.host, server.port)) as c:
                    while True:
                        b = c.recv(1 << 20)
                        if not b:
                            return
                        got.append(len(b))
            th = threading.Thread(target=client, daemon=True)
            th.start()
            server.wait_client(stop)
            session = TrackSession(_Paced(frames, src.intrinsics), tr, server=server, preview_every=3)
            summary = session.run()
            server.close()
            th.join(5)
        lat = np.array(summary.latencies_ms)
        report.add("latency arrival -> record on the wire, median", float(np.median(lat)), "ms",
                   "the 50 ms bar", 50.0, better="lower", note=f"p95 {np.percentile(lat, 95):.1f} ms, 30 Hz arrivals")
    finally:
        os.sched_setaffinity(0, old)

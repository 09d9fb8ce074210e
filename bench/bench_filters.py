"""Filter speed: our ADWIN2 against river.drift.ADWIN (updates per second, same stream, same delta),
and every joint filter's cost per frame (live) or per take (offline)."""
from __future__ import annotations

import math
import time

import numpy as np

STREAM_LENGTH = 100_000
FRAMES = 400


def _stream() -> np.ndarray:
    """Mean shifts every 10,000 values over Gaussian noise: detections happen, windows grow."""
    rng = np.random.default_rng(7)
    means = np.repeat(rng.normal(0.0, 3.0, STREAM_LENGTH // 10_000 + 1), 10_000)[:STREAM_LENGTH]
    return (means + rng.normal(0.0, 1.0, STREAM_LENGTH)).tolist()


def _updates_per_second(make, values, repeats: int = 2) -> tuple[float, list[int]]:
    best, found = math.inf, []
    for _ in range(repeats):
        detector = make()
        found = []
        t0 = time.perf_counter()
        for i, x in enumerate(values):
            if detector(x):
                found.append(i)
        best = min(best, time.perf_counter() - t0)
    return len(values) / best, found


def _adwin_rows(report) -> None:
    from kinect_mocap.core.filters.adwin import Adwin
    try:
        from river.drift import ADWIN
    except ImportError as exc:
        report.skip("adwin vs river", f"river missing ({exc})")
        return
    stream = _stream()
    for clock in (32, 1):
        values = stream if clock > 1 else stream[:30_000]   # clock 1 scans every update: shorter
        def river_detector(clock=clock):
            r = ADWIN(delta=0.002, clock=clock)

            def update(x):
                r.update(x)
                return r.drift_detected
            return update

        def our_detector(clock=clock):
            return Adwin(delta=0.002, clock=clock, reset_on_drift=True).update

        theirs, found_theirs = _updates_per_second(river_detector, values)
        ours, found_ours = _updates_per_second(our_detector, values)
        same = "same change points" if found_ours == found_theirs else "CHANGE POINTS DIFFER"
        report.add(f"ADWIN2 updates/s (delta 0.002, clock {clock}, {len(values):,} values)", ours,
                   "updates/s", f"river.drift.ADWIN {clock=}", theirs, better="higher",
                   note=f"{same} ({len(found_ours)} detections); pure Python vs river's Cython")


def _track():
    """A real optical-mocap clip seen through the Kinect noise model (synthetic sway if absent)."""
    from pathlib import Path

    from kinect_mocap.core.joints import JOINT_COUNT
    clip = Path(__file__).resolve().parents[2] / "shared/data/bvh/bandai_namco/dataset-1_slash_normal_001.bvh"
    try:
        from kinect_mocap.validation.bvh import mocap_to_nite_track
        from kinect_mocap.validation.noise import KinectNoise, apply_noise
        noisy = apply_noise(mocap_to_nite_track(clip), KinectNoise(), seed=1)
        return noisy.time_s, noisy.positions_mm, noisy.confidence, clip.name + " + KinectNoise()"
    except (ImportError, OSError, ValueError):
        rng = np.random.default_rng(3)
        t = np.arange(FRAMES) / 30.0
        base = rng.uniform(-300, 300, (JOINT_COUNT, 3)) + (0, 1000, 2500)
        pos = base[None] + 80.0 * np.sin(2 * np.pi * 0.5 * t)[:, None, None] \
            + rng.normal(0, 15, (FRAMES, JOINT_COUNT, 3))
        return t, pos, np.ones((FRAMES, JOINT_COUNT)), "synthetic sway (shared data absent)"


def _filter_rows(report) -> None:
    from kinect_mocap.core.filters import FILTERS, make_filter
    t, pos, conf, what = _track()
    frames = len(t)
    per_frame = {}
    for name, spec in FILTERS.items():
        flt = make_filter(name)
        best = math.inf
        for _ in range(2):
            t0 = time.perf_counter()
            if spec.causal:
                flt.reset()
                for i in range(frames):
                    flt.update(t[i], pos[i], conf[i])
            else:
                flt.filter_arrays(t, pos, conf)
            best = min(best, time.perf_counter() - t0)
        per_frame[name] = best / frames * 1e6
    for name, spec in FILTERS.items():
        if spec.causal:
            report.add(f"filter {name!r} live update, 15 joints", per_frame[name], "µs/frame",
                       "one_euro update", per_frame["one_euro"], better="lower",
                       note=f"{what}; 30 Hz budget 33,333 µs")
        else:
            report.add(f"filter {name!r} offline, {frames}-frame take", per_frame[name], "µs/frame",
                       "butterworth (filtfilt)", per_frame["butterworth"], better="lower", note=what)


def run(report) -> None:
    _adwin_rows(report)
    _filter_rows(report)

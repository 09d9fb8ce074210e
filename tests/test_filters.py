"""The joint filters behind one interface: registry, causality, the missing-data rule, each filter's
own behaviour, and the default live filter's glitch rejection on synthetic and real (BVH) motion."""
from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import shared_path
from kinect_mocap.core.filters import (DEFAULT_BAKE_FILTER, DEFAULT_LIVE_FILTER, FILTERS, filter_track,
                                       make_filter)
from kinect_mocap.core.filters.one_euro import smoothing_factor
from kinect_mocap.core.filters.skeletal import LENGTH_PAIRS
from kinect_mocap.core.joints import JOINT_COUNT, JOINT_INDEX
from kinect_mocap.core.track import JointTrack

FPS = 30.0
CAUSAL = [n for n, s in FILTERS.items() if s.causal]
OFFLINE = [n for n, s in FILTERS.items() if not s.causal]

# A standing performer 2.5 m from the camera (sensor mm, Y up): plausible NiTE proportions.
STANDING = np.array([
    (0, 1650, 2500), (0, 1450, 2500),                      # head, neck
    (180, 1420, 2500), (-180, 1420, 2500),                 # shoulders
    (200, 1140, 2480), (-200, 1140, 2480),                 # elbows
    (210, 900, 2440), (-210, 900, 2440),                   # hands
    (0, 1180, 2500),                                       # torso
    (100, 930, 2500), (-100, 930, 2500),                   # hips
    (110, 520, 2510), (-110, 520, 2510),                   # knees
    (110, 90, 2540), (-110, 90, 2540),                     # feet
], dtype=float)


def moving_skeleton(frames: int = 150, seed: int = 0, noise_mm: float = 8.0) -> JointTrack:
    """The standing pose swaying and waving its right forearm, plus white noise, at 30 fps."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / FPS
    pos = np.repeat(STANDING[None], frames, axis=0)
    pos[:, :, 0] += 60.0 * np.sin(2 * math.pi * 0.4 * t)[:, None]           # whole body sway
    elbow = STANDING[JOINT_INDEX["RIGHT_ELBOW"]]
    angle = 0.6 * np.sin(2 * math.pi * 0.7 * t)                               # forearm wave
    forearm = STANDING[JOINT_INDEX["RIGHT_HAND"]] - elbow
    hand = np.stack([forearm[0] * np.cos(angle) - forearm[1] * np.sin(angle),
                     forearm[0] * np.sin(angle) + forearm[1] * np.cos(angle),
                     np.full(frames, forearm[2])], axis=1)
    pos[:, JOINT_INDEX["RIGHT_HAND"]] = pos[:, JOINT_INDEX["RIGHT_ELBOW"]] + hand
    truth = pos.copy()
    noisy = pos + rng.normal(0.0, noise_mm, pos.shape)
    track = JointTrack(time_s=t, frame_index=np.arange(frames), positions_mm=noisy,
                       confidence=np.ones((frames, JOINT_COUNT)))
    track.meta["truth"] = truth
    return track


def run_live(name: str, track: JointTrack, **params):
    flt = make_filter(name, **params)
    out = np.empty_like(track.positions_mm)
    held = np.zeros(track.confidence.shape, bool)
    for i in range(len(track)):
        out[i] = flt.update(track.time_s[i], track.positions_mm[i], track.confidence[i])
        held[i] = getattr(flt, "held_back", np.zeros(JOINT_COUNT, bool))
    return out, held


# -- registry ------------------------------------------------------------------------------------

def test_registry_builds_every_filter_and_names_the_defaults():
    assert {"none", "adwin", "one_euro", "holt", "butterworth", "skeletal", "skeletal_zero_phase"} <= set(FILTERS)
    for name, spec in FILTERS.items():
        flt = make_filter(name)
        assert spec.name == name == flt.name
        assert spec.causal == type(flt).causal
        assert spec.description
    assert FILTERS[DEFAULT_LIVE_FILTER].causal and DEFAULT_LIVE_FILTER == "skeletal"
    assert not FILTERS[DEFAULT_BAKE_FILTER].causal


def test_registry_refuses_unknown_names_and_parameters():
    with pytest.raises(ValueError, match="unknown filter 'kalman'.*one_euro"):
        make_filter("kalman")
    with pytest.raises(ValueError, match="no parameter cutoff.*mincutoff"):
        make_filter("one_euro", cutoff=3)
    with pytest.raises(TypeError, match="offline"):
        make_filter("butterworth").update(0.0, STANDING, np.ones(JOINT_COUNT))
    with pytest.raises(ValueError, match=r"shape \(15, 3\)"):
        make_filter("one_euro").update(0.0, STANDING[:14], np.ones(JOINT_COUNT))


def test_filter_track_returns_a_track_with_the_same_confidences():
    track = moving_skeleton(40)
    track.confidence[5, 3] = 0.0
    out = filter_track(track, "one_euro", beta=0.02)
    assert isinstance(out, JointTrack) and out.positions_mm.shape == track.positions_mm.shape
    np.testing.assert_array_equal(out.confidence, track.confidence)
    assert out.meta["filter"] == "one_euro" and out.meta["filter_params"] == {"beta": 0.02}


# -- properties every filter has -----------------------------------------------------------------

@pytest.mark.parametrize("name", CAUSAL)
def test_causal_filters_do_not_look_ahead(name):
    track = moving_skeleton(90, seed=1)
    cut = 50
    later = track.positions_mm.copy()
    later[cut + 1:] += np.random.default_rng(2).normal(0, 200.0, later[cut + 1:].shape)
    a = make_filter(name).filter_arrays(track.time_s, track.positions_mm, track.confidence)
    b = make_filter(name).filter_arrays(track.time_s, later, track.confidence)
    np.testing.assert_array_equal(a[:cut + 1], b[:cut + 1])
    assert not np.array_equal(a[cut + 1:], b[cut + 1:])


@pytest.mark.parametrize("name", list(FILTERS))
def test_unmeasured_joints_never_enter_any_state(name):
    """Frames where a joint has confidence 0 or a NaN coordinate: whatever garbage their position
    holds, every output (of every joint, at every frame) is the same."""
    track = moving_skeleton(120, seed=3)
    conf = track.confidence.copy()
    conf[20:26, JOINT_INDEX["RIGHT_HAND"]] = 0.0
    conf[40, :] = 0.0
    conf[70:73, JOINT_INDEX["LEFT_KNEE"]] = 0.0
    nan_pos = np.where((conf > 0)[..., None], track.positions_mm, np.nan)
    junk_pos = np.where((conf > 0)[..., None], track.positions_mm, 1e7)
    half_nan = track.positions_mm.copy()          # a NaN coordinate with confidence 1
    half_nan[90, JOINT_INDEX["HEAD"], 1] = np.nan
    junk_half = half_nan.copy()
    junk_half[90, JOINT_INDEX["HEAD"]] = (np.nan, 1e7, -1e7)
    a = make_filter(name).filter_arrays(track.time_s, nan_pos, conf)
    b = make_filter(name).filter_arrays(track.time_s, junk_pos, conf)
    np.testing.assert_array_equal(a, b)
    c = make_filter(name).filter_arrays(track.time_s, half_nan, np.ones_like(conf))
    d = make_filter(name).filter_arrays(track.time_s, junk_half, np.ones_like(conf))
    np.testing.assert_array_equal(c, d)


@pytest.mark.parametrize("name", CAUSAL)
def test_live_filters_hold_the_last_estimate_and_start_as_nan(name):
    track = moving_skeleton(60, seed=4)
    conf = track.confidence.copy()
    hand = JOINT_INDEX["RIGHT_HAND"]
    conf[:5, hand] = 0.0          # not seen yet
    conf[30:36, hand] = 0.0       # lost for a while
    pos = np.where((conf > 0)[..., None], track.positions_mm, np.nan)
    out = make_filter(name).filter_arrays(track.time_s, pos, conf)
    assert np.isnan(out[:5, hand]).all()
    assert np.isfinite(np.delete(out, hand, axis=1)).all()
    for i in range(30, 36):
        np.testing.assert_array_equal(out[i, hand], out[29, hand])
    assert np.isfinite(out[5:]).all()


@pytest.mark.parametrize("name", OFFLINE)
def test_offline_filters_restore_missing_frames_as_missing(name):
    track = moving_skeleton(100, seed=5)
    conf = track.confidence.copy()
    conf[40:45, JOINT_INDEX["LEFT_HAND"]] = 0.0
    out = make_filter(name).filter_arrays(track.time_s, track.positions_mm, conf)
    assert np.isnan(out[40:45, JOINT_INDEX["LEFT_HAND"]]).all()
    ok = np.ones(out.shape[:2], bool)
    ok[40:45, JOINT_INDEX["LEFT_HAND"]] = False
    assert np.isfinite(out[ok]).all()
    # the bridge was smooth: the frames around the gap are not pulled off by it
    truth = track.meta["truth"]
    assert np.abs(out[ok] - truth[ok]).max() < 40.0


# -- One Euro ------------------------------------------------------------------------------------

def _fit_sine(t, y, omega):
    """Amplitude and delay (s) of the best a sin(w t) + b cos(w t) + c fit."""
    basis = np.column_stack([np.sin(omega * t), np.cos(omega * t), np.ones_like(t)])
    (a, b, _), *_ = np.linalg.lstsq(basis, y, rcond=None)
    return math.hypot(a, b), -math.atan2(b, a) / omega


def _ema_response(alpha, omega, dt):
    """Gain and delay (s) of y[n] = a x[n] + (1 - a) y[n-1] at angular frequency omega."""
    h = alpha / (1 - (1 - alpha) * np.exp(-1j * omega * dt))
    return abs(h), -np.angle(h) / omega


def _sine_track(freq_hz=1.0, amp_mm=100.0, seconds=8.0):
    t = np.arange(int(seconds * FPS)) / FPS
    pos = np.repeat(STANDING[None], len(t), axis=0)
    pos[:, :, 0] += amp_mm * np.sin(2 * math.pi * freq_hz * t)[:, None]
    return t, pos


def test_one_euro_without_speed_term_is_the_analytic_first_order_lowpass():
    t, pos = _sine_track()
    omega, dt = 2 * math.pi * 1.0, 1.0 / FPS
    out = make_filter("one_euro", beta=0.0).filter_arrays(t, pos, np.ones((len(t), JOINT_COUNT)))
    steady = t > 2.0
    gain, delay = _fit_sine(t[steady], out[steady, 0, 0], omega)
    want_gain, want_delay = _ema_response(smoothing_factor(3.0, dt), omega, dt)
    assert gain / 100.0 == pytest.approx(want_gain, rel=2e-3)
    assert delay == pytest.approx(want_delay, abs=2e-4)


def test_one_euro_lag_and_attenuation_lie_between_its_cutoff_extremes():
    t, pos = _sine_track()
    omega, dt, amp = 2 * math.pi * 1.0, 1.0 / FPS, 100.0
    out = make_filter("one_euro").filter_arrays(t, pos, np.ones((len(t), JOINT_COUNT)))
    steady = t > 2.0
    gain, delay = _fit_sine(t[steady], out[steady, 0, 0], omega)
    slowest = _ema_response(smoothing_factor(3.0, dt), omega, dt)
    fastest = _ema_response(smoothing_factor(3.0 + 0.01 * omega * amp, dt), omega, dt)
    # Each step is a convex blend of the last output and the input: never an overshoot. The speed
    # estimate itself lags (1 Hz), so the cutoff is highest nearer the peaks: the amplitude may beat
    # the fastest fixed-cutoff filter's, but never falls below the slowest one's.
    assert slowest[0] < gain / amp <= 1.0
    assert np.abs(out[:, 0, 0] - STANDING[0, 0]).max() <= amp + 1e-9
    assert fastest[1] < delay < slowest[1]
    assert delay < 1.0 / FPS        # under a frame on a brisk 1 Hz, 10 cm wave


# -- Holt (Kinect SDK v1) ------------------------------------------------------------------------

def test_holt_output_never_strays_beyond_the_max_deviation_radius():
    track = moving_skeleton(120, seed=6, noise_mm=30.0)
    conf = track.confidence.copy()
    conf[:, JOINT_INDEX["LEFT_FOOT"]] = 0.5        # inferred: radii doubled, as in the SDK
    out = make_filter("holt").filter_arrays(track.time_s, track.positions_mm, conf)
    dev = np.linalg.norm(out - track.positions_mm, axis=-1)
    limit = np.where(conf < 1.0, 80.0, 40.0)
    assert (dev <= limit + 1e-9).all()
    assert dev.max() > 10.0          # and it does smooth


# -- Butterworth ---------------------------------------------------------------------------------

def test_butterworth_is_zero_phase():
    t, pos = _sine_track(freq_hz=1.5)
    out = make_filter("butterworth").filter_arrays(t, pos, np.ones((len(t), JOINT_COUNT)))
    mid = (t > 1.0) & (t < t[-1] - 1.0)
    gain, delay = _fit_sine(t[mid], out[mid, 0, 0], 2 * math.pi * 1.5)
    assert abs(delay) < 1e-3
    assert 0.9 < gain / 100.0 <= 1.0


def test_butterworth_filters_dropped_frames_in_time_not_in_samples():
    """A 30 Hz stream logged with dropped frames (UTKinect-like steps of 1, 2 or 4 frames): the
    filter runs on the 30 Hz grid, so the wave comes out unshifted and barely attenuated."""
    rng = np.random.default_rng(12)
    t = np.concatenate([[0.0], np.cumsum(rng.choice([1, 2, 4], size=160) / FPS)])
    pos = np.repeat(STANDING[None], len(t), axis=0)
    pos[:, :, 0] += 100.0 * np.sin(2 * math.pi * 1.0 * t)[:, None]
    out = make_filter("butterworth").filter_arrays(t, pos, np.ones((len(t), JOINT_COUNT)))
    mid = (t > 1.0) & (t < t[-1] - 1.0)
    gain, delay = _fit_sine(t[mid], out[mid, 0, 0] - STANDING[0, 0], 2 * math.pi * 1.0)
    assert abs(delay) < 2e-3
    assert 0.95 < gain / 100.0 <= 1.0


def test_zero_phase_ends_are_smoothed_not_pinned_to_their_raw_samples():
    """filtfilt's odd extension keeps a take's first and last samples as measured; the line-fitted
    ends of the bake smoother average the noise there too, and still follow a steady ramp."""
    from kinect_mocap.core.filters.butterworth import zero_phase_lowpass

    rng = np.random.default_rng(4)
    t = np.arange(90) / FPS
    ramp = 400.0 * t                                        # 400 mm/s steady travel
    pinned, fitted, ramp_err = [], [], []
    for _ in range(200):
        v = np.zeros((len(t), 1, 3))
        v[:, 0, 0] = ramp + rng.normal(0.0, 20.0, len(t))
        seen = np.ones((len(t), 1), bool)
        odd = zero_phase_lowpass(t, v, seen, 3.0, 2)
        line = zero_phase_lowpass(t, v, seen, 3.0, 2, edge_periods=0.7)
        pinned += [odd[0, 0, 0] - ramp[0], odd[-1, 0, 0] - ramp[-1]]
        fitted += [line[0, 0, 0] - ramp[0], line[-1, 0, 0] - ramp[-1]]
    assert np.std(fitted) < 0.85 * np.std(pinned)
    clean = np.zeros((len(t), 1, 3))
    clean[:, 0, 0] = ramp
    line = zero_phase_lowpass(t, clean, np.ones((len(t), 1), bool), 3.0, 2, edge_periods=0.7)
    assert np.abs(line[:, 0, 0] - ramp).max() < 1.0      # a line is kept exactly, ends included


def _segment_spread(out: np.ndarray) -> float:
    a, b = LENGTH_PAIRS[:, 0], LENGTH_PAIRS[:, 1]
    return float(np.nanmean(np.nanstd(np.linalg.norm(out[:, a] - out[:, b], axis=-1), axis=0)))


def test_live_and_bake_filters_move_joints_onto_constant_segment_lengths():
    """Noise along a segment changes its length, which a body's does not: with the length sweeps
    the filters' segments vary less and the joints are nearer the truth; without, as before."""
    track = moving_skeleton(150, seed=21, noise_mm=25.0)
    truth = track.meta["truth"]
    for name in (DEFAULT_LIVE_FILTER, DEFAULT_BAKE_FILTER):
        on = filter_track(track, name).positions_mm
        off = filter_track(track, name, length_passes=0).positions_mm
        assert _segment_spread(on[30:]) < 0.7 * _segment_spread(off[30:])
        err_on = np.linalg.norm(on - truth, axis=-1)[30:].mean()
        err_off = np.linalg.norm(off - truth, axis=-1)[30:].mean()
        assert err_on < err_off


def test_bake_holds_every_segment_at_its_take_length_at_far_noise():
    """The bake's length sweeps converge: at a 4 m performer's noise (white plus AR(1)) every
    segment of every frame is within 10 mm of its length over the take. Three sweeps, each a
    joint's moves averaged over its segments, left them up to 22 mm off (a shoulder has four)."""
    from kinect_mocap.core.filters.skeletal_zero_phase import take_lengths
    out = filter_track(_depth_noise_track(21.0), DEFAULT_BAKE_FILTER).positions_mm
    _both, length, med, _sd = take_lengths(out, np.isfinite(out).all(axis=-1))
    assert np.nanmax(np.abs(length - med)) < 10.0


def test_bake_length_projection_leaves_missing_frames_missing():
    track = moving_skeleton(60, seed=22, noise_mm=10.0)
    hand = JOINT_INDEX["RIGHT_HAND"]
    track.positions_mm[20:25, hand] = np.nan
    track.confidence[20:25, hand] = 0.0
    out = filter_track(track, DEFAULT_BAKE_FILTER).positions_mm
    assert np.isnan(out[20:25, hand]).all()
    assert np.isfinite(np.delete(out, hand, axis=1)).all()


# -- the default live filter ---------------------------------------------------------------------

def test_default_filter_rejects_a_two_frame_glitch():
    track = moving_skeleton(120, seed=7)
    hand = JOINT_INDEX["RIGHT_HAND"]
    track.positions_mm[70:72, hand] += (300.0, 0.0, 0.0)
    out, held = run_live(DEFAULT_LIVE_FILTER, track)
    err = np.linalg.norm(out - track.meta["truth"], axis=-1)
    assert held[70:72, hand].all()
    assert err[70:75, hand].max() < 60.0          # raw is 300 mm off
    raw_out, _ = run_live("one_euro", track)
    assert np.linalg.norm(raw_out - track.meta["truth"], axis=-1)[70:72, hand].max() > 150.0


def test_default_filter_follows_a_real_step_that_persists():
    """The whole performer moves 300 mm at once (bones intact): at most one frame is held back."""
    track = moving_skeleton(120, seed=8)
    track.positions_mm[60:] += (300.0, 0.0, 0.0)
    track.meta["truth"][60:] += (300.0, 0.0, 0.0)
    out, held = run_live(DEFAULT_LIVE_FILTER, track)
    assert held[60:].sum(axis=0).max() <= 1
    err = np.linalg.norm(out - track.meta["truth"], axis=-1)
    assert err[63:].max() < 50.0


def test_default_filter_takes_a_fast_rigid_limb_move_within_a_frame():
    """The right forearm swings 80 degrees about the elbow in one frame and stays there."""
    track = moving_skeleton(120, seed=9)
    elbow, hand = JOINT_INDEX["RIGHT_ELBOW"], JOINT_INDEX["RIGHT_HAND"]
    a = math.radians(80.0)
    rot = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    for arr in (track.positions_mm, track.meta["truth"]):
        arr[60:, hand] = arr[60:, elbow] + (arr[60:, hand] - arr[60:, elbow]) @ rot.T
    out, held = run_live(DEFAULT_LIVE_FILTER, track)
    assert held[60:, hand].sum() <= 1
    err = np.linalg.norm(out - track.meta["truth"], axis=-1)
    assert err[63:, hand].max() < 50.0


def test_default_filter_keeps_bone_lengths_and_gives_no_nan_once_started():
    track = moving_skeleton(150, seed=10)
    rng = np.random.default_rng(0)
    conf = track.confidence.copy()
    conf[rng.random(conf.shape) < 0.05] = 0.0
    conf[rng.random(conf.shape) < 0.05] = 0.5
    conf[100:110] = 0.0                      # tracking lost for a third of a second
    pos = np.where((conf > 0)[..., None], track.positions_mm, np.nan)
    flt = make_filter(DEFAULT_LIVE_FILTER)
    outs = [flt.update(track.time_s[i], pos[i], conf[i]) for i in range(len(track))]
    started = next(i for i in range(len(track)) if (conf[: i + 1] > 0).any(axis=0).all())
    assert np.isfinite(np.array(outs[started:])).all()
    lengths = flt.bone_lengths
    truth = track.meta["truth"][0]
    forearm = np.linalg.norm(truth[JOINT_INDEX["RIGHT_HAND"]] - truth[JOINT_INDEX["RIGHT_ELBOW"]])
    shin = np.linalg.norm(truth[JOINT_INDEX["LEFT_FOOT"]] - truth[JOINT_INDEX["LEFT_KNEE"]])
    assert np.isfinite(lengths).all()
    fitted = dict(zip([tuple(p) for p in LENGTH_PAIRS], lengths))
    assert fitted[(JOINT_INDEX["RIGHT_ELBOW"], JOINT_INDEX["RIGHT_HAND"])] == pytest.approx(forearm, abs=15)
    assert fitted[(JOINT_INDEX["LEFT_KNEE"], JOINT_INDEX["LEFT_FOOT"])] == pytest.approx(shin, abs=15)


# -- on real motion: the targets the default filters were chosen for -----------------------------

def _real_clip_runs(name: str, clips=("dataset-1_punch_normal_001.bvh", "dataset-1_walk_normal_001.bvh")):
    from kinect_mocap.validation.bvh import mocap_to_nite_track
    from kinect_mocap.validation.metrics import summary
    from kinect_mocap.validation.noise import KinectNoise, apply_noise
    rows = []
    for k, clip in enumerate(clips):
        truth = mocap_to_nite_track(shared_path("bvh", "bandai_namco", clip))
        for seed in (1, 2):
            noisy = apply_noise(truth, KinectNoise(), seed=100 * k + seed)
            raw = summary(noisy.positions_mm, truth.positions_mm)
            got = summary(filter_track(noisy, name).positions_mm, truth.positions_mm)
            rows.append((raw, got))
    return rows


def _pooled(rows, key):
    return np.mean([r[key] for r, _ in rows]), np.mean([g[key] for _, g in rows])


def test_default_live_filter_meets_its_targets_on_real_motion():
    rows = _real_clip_runs(DEFAULT_LIVE_FILTER)
    raw_dir, got_dir = _pooled(rows, "direction_deg")
    raw_p999, got_p999 = _pooled(rows, "p999_mm")
    assert got_dir <= 0.8 * raw_dir
    assert got_p999 <= 0.5 * raw_p999
    assert abs(np.mean([g["lag_frames"] for _, g in rows])) <= 1.0


def test_bake_filter_beats_the_live_filter_on_real_motion():
    live = _real_clip_runs(DEFAULT_LIVE_FILTER)
    bake = _real_clip_runs(DEFAULT_BAKE_FILTER)
    for key in ("position_mm", "direction_deg", "p999_mm"):
        assert _pooled(bake, key)[1] < _pooled(live, key)[1]


@pytest.mark.parametrize("parts", [("kinect", "utkinect", "joints_s01_e01.txt"),
                                   ("kinect", "msrc12", "P2_2_11_p05.csv")])
def test_default_filter_on_real_kinect_recordings_smooths_without_running_away(parts):
    """Real sensors (UTKinect's irregular 7-30 Hz steps, MSRC-12): no truth, but the output must stay
    with the measurements (no runaway coasting while samples are doubted) and be smoother."""
    from kinect_mocap.core.importers import load_any
    from kinect_mocap.validation.metrics import jitter
    track = load_any(shared_path(*parts)).to_track()
    out = filter_track(track, DEFAULT_LIVE_FILTER).positions_mm
    dev = np.linalg.norm(out - track.positions_mm, axis=-1)
    assert np.nanpercentile(dev, 99) < 80.0
    assert jitter(out) < 0.9 * jitter(track.positions_mm)


def test_default_filter_picks_up_a_performer_already_running_when_tracking_starts():
    """Tracking starts mid-sprint (4.5 m/s toward the camera): no held-back run may freeze it."""
    track = moving_skeleton(40, seed=13)
    run = -4500.0 * track.time_s[:, None]
    for arr in (track.positions_mm, track.meta["truth"]):
        arr[:, :, 2] += run
    out, held = run_live(DEFAULT_LIVE_FILTER, track)
    err = np.linalg.norm(out - track.meta["truth"], axis=-1)
    assert held.sum(axis=0).max() <= 1
    assert err[5:].max() < 60.0


def test_bake_filter_removes_a_five_frame_glitch_without_delay():
    """Offline, both ends of a glitch are known: a 5-frame, 300 mm glitch leaves no trace, where
    the live filter (which must take a persisting jump within frames) cannot do as well."""
    track = moving_skeleton(150, seed=14)
    hand = JOINT_INDEX["LEFT_HAND"]
    track.positions_mm[70:75, hand] += (0.0, 300.0, 0.0)
    out = make_filter(DEFAULT_BAKE_FILTER).filter_arrays(track.time_s, track.positions_mm, track.confidence)
    err = np.linalg.norm(out - track.meta["truth"], axis=-1)
    assert err[68:77, hand].max() < 40.0
    live, _ = run_live(DEFAULT_LIVE_FILTER, track)
    assert np.linalg.norm(live - track.meta["truth"], axis=-1)[68:77, hand].max() > err[68:77, hand].max()


# -- glitch rejection at the noise of near and far performers -------------------------------------

def _depth_noise_track(noise_mm: float, frames: int = 240, seed: int = 20) -> JointTrack:
    """moving_skeleton with Kinect-like noise per axis (depth axis 1.5x): white plus AR(1) 0.8."""
    track = moving_skeleton(frames, seed=seed, noise_mm=0.0)
    rng = np.random.default_rng(seed)
    ar = np.zeros(track.positions_mm.shape)
    for i in range(1, frames):
        ar[i] = 0.8 * ar[i - 1] + 0.6 * rng.normal(0.0, 1.0, ar[i].shape)
    gain = np.array([1.0, 1.0, 1.5])
    track.positions_mm = track.meta["truth"] + noise_mm * gain * (rng.normal(0.0, 1.0, ar.shape) + 0.8 * ar)
    return track


@pytest.mark.parametrize("noise_mm", [12.0, 21.0], ids=["2.5m", "4m"])
def test_default_filter_rejects_150_to_400_mm_glitches_near_and_far(noise_mm):
    """Single-frame jumps of 150-400 mm on limbs and trunk, at the noise of a performer 2.5 m away
    and the 1.75x larger noise at 4 m: the gate is scaled by the noise actually seen, robustly, so
    the larger noise far away does not let glitches through (a gate in RMS innovations there let
    jumps of up to 350 mm pass)."""
    track = _depth_noise_track(noise_mm)
    rng = np.random.default_rng(21)
    joints = [JOINT_INDEX[n] for n in ("RIGHT_HAND", "LEFT_ELBOW", "LEFT_KNEE", "NECK", "RIGHT_FOOT")]
    glitches = []
    for k, frame in enumerate(range(40, 230, 10)):
        j = joints[k % len(joints)]
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        size = 150.0 + 250.0 * (k % 6) / 5.0
        track.positions_mm[frame, j] += size * direction
        glitches.append((frame, j, size))
    out, held = run_live(DEFAULT_LIVE_FILTER, track)
    err = np.linalg.norm(out - track.meta["truth"], axis=-1)
    # Far away a 150 mm jump is only ~4 noise sigmas: it may pass, and then costs what it is. So
    # may it near, on the waving hand, whose scale is its motion's too (~26 mm, the gate ~150 mm):
    # the same 150 mm jump on it passes at frames 80 and 220 (and, with the scale learned faster
    # from its first samples, at frame 40).
    hand = JOINT_INDEX["RIGHT_HAND"]
    smallest_sure = 150.0 if noise_mm < 15.0 else 200.0
    glitches = [(f, j, size) for f, j, size in glitches if j != hand or size >= 200.0]
    assert all(held[f, j] for f, j, size in glitches if size >= smallest_sure)
    assert max(err[f, j] for f, j, _ in glitches) < 130.0


def test_default_filter_follows_a_real_fast_arm_swing_at_far_noise():
    """The right forearm swings 120 degrees in 0.3 s (smooth start and stop, the hand at ~3 m/s)
    with the noise of a performer 4 m away: followed, not held back as a glitch."""
    track = _depth_noise_track(21.0, frames=150, seed=22)
    elbow, hand = JOINT_INDEX["RIGHT_ELBOW"], JOINT_INDEX["RIGHT_HAND"]
    s = np.clip((track.time_s - 2.0) / 0.3, 0.0, 1.0)
    angle = np.radians(120.0) * (3 * s ** 2 - 2 * s ** 3)
    truth = track.meta["truth"]
    forearm = truth[:, hand] - truth[:, elbow]
    swung = np.stack([forearm[:, 0] * np.cos(angle) - forearm[:, 1] * np.sin(angle),
                      forearm[:, 0] * np.sin(angle) + forearm[:, 1] * np.cos(angle), forearm[:, 2]], axis=1)
    noise = track.positions_mm[:, hand] - truth[:, hand]
    truth[:, hand] = truth[:, elbow] + swung
    track.positions_mm[:, hand] = truth[:, hand] + noise
    out, held = run_live(DEFAULT_LIVE_FILTER, track)
    swing = (track.time_s >= 2.0) & (track.time_s <= 2.5)
    assert held[swing, hand].sum() <= 1
    err = np.linalg.norm(out - truth, axis=-1)[:, hand]
    assert err[swing].max() < 120.0
    assert err[track.time_s > 2.5].max() < 80.0


def test_default_filter_leaves_a_track_that_began_on_a_glitch_at_once():
    """Tracking starts with the left hand 250 mm off for 5 frames: no history says which is right,
    but the left forearm then differs from the right one; the true samples mend it and are taken on
    their first frame, not held back as a jump."""
    track = moving_skeleton(60, seed=15)
    hand = JOINT_INDEX["LEFT_HAND"]
    track.positions_mm[:5, hand] += (0.0, 250.0, 0.0)
    out, held = run_live(DEFAULT_LIVE_FILTER, track)
    assert not held[5:, hand].any()
    err = np.linalg.norm(out - track.meta["truth"], axis=-1)
    assert err[8:, hand].max() < 40.0


# -- the bake's whole-take span test (issue 8, item 6, session 5) ----------------------------------

def _length_keeping_glitch(track: JointTrack, joint: str, parent: str, frames: slice, angle: float) -> None:
    """In place: ``joint`` turned about ``parent`` (in the image plane) by ``angle`` over ``frames``: a glitch that keeps
    the segment's length, so no bone test can see it."""
    j, q = JOINT_INDEX[joint], JOINT_INDEX[parent]
    bone = track.positions_mm[frames, j] - track.positions_mm[frames, q]
    c, s = math.cos(angle), math.sin(angle)
    turned = np.stack([bone[:, 0] * c - bone[:, 1] * s, bone[:, 0] * s + bone[:, 1] * c, bone[:, 2]], axis=1)
    track.positions_mm[frames, j] = track.positions_mm[frames, q] + turned


def test_span_test_finds_a_glitch_that_keeps_its_bone_and_the_bake_removes_it():
    """A 5-frame glitch turning the left foot 45 degrees about its knee (~300 mm off, the shin's
    length kept) at twice the documented noise: the span test names exactly it, and the bake's
    error there is a fraction of what it is with the span test off."""
    from kinect_mocap.core.filters.base import measured_mask
    from kinect_mocap.core.filters.skeletal_zero_phase import span_glitches

    track = _depth_noise_track(24.0, frames=150, seed=32)
    foot = JOINT_INDEX["LEFT_FOOT"]
    _length_keeping_glitch(track, "LEFT_FOOT", "LEFT_KNEE", slice(70, 75), math.radians(45))
    p, c = track.positions_mm, track.confidence
    found = span_glitches(p, measured_mask(p, c), np.ones(c.shape, bool))
    assert found[70:75, foot].all()
    assert found.sum() <= 5 + 2
    truth = track.meta["truth"]
    on = make_filter(DEFAULT_BAKE_FILTER).filter_arrays(track.time_s, p, c)
    off = make_filter(DEFAULT_BAKE_FILTER, span_sigmas=0).filter_arrays(track.time_s, p, c)
    err_on = np.linalg.norm(on - truth, axis=-1)[68:77, foot].max()
    err_off = np.linalg.norm(off - truth, axis=-1)[68:77, foot].max()
    assert err_on < 0.5 * err_off


def test_span_test_leaves_a_fast_real_limb_alone():
    """A forearm swinging at 2 Hz through 1.2 rad (the hand ~130 mm a frame) with the same noise:
    a quadratic misses it by much of its travel, which is no glitch; nothing is flagged on it."""
    from kinect_mocap.core.filters.base import measured_mask
    from kinect_mocap.core.filters.skeletal_zero_phase import span_glitches

    frames, rng = 150, np.random.default_rng(32)
    t = np.arange(frames) / FPS
    pos = np.repeat(STANDING[None], frames, axis=0)
    elbow, hand = JOINT_INDEX["RIGHT_ELBOW"], JOINT_INDEX["RIGHT_HAND"]
    forearm = STANDING[hand] - STANDING[elbow]
    angle = 1.2 * np.sin(2 * math.pi * 2.0 * t)
    pos[:, hand] = pos[:, elbow] + np.stack([forearm[0] * np.cos(angle) - forearm[1] * np.sin(angle),
                                             forearm[0] * np.sin(angle) + forearm[1] * np.cos(angle),
                                             np.full(frames, forearm[2])], axis=1)
    assert np.linalg.norm(np.diff(pos[:, hand], axis=0), axis=-1).max() > 100.0
    noisy = pos + rng.normal(0.0, 24.0, pos.shape) * np.array([1.0, 1.0, 1.5])
    conf = np.ones((frames, JOINT_COUNT))
    found = span_glitches(noisy, measured_mask(noisy, conf), np.ones(conf.shape, bool))
    assert not found[:, [elbow, hand]].any()
    # a travel bar of 0 lets the quadratic's misses on the swing through: the bar is what keeps it
    loose = span_glitches(noisy, measured_mask(noisy, conf), np.ones(conf.shape, bool), travel_ratio=0.0,
                          sigmas=4.0)
    assert loose[:, hand].any()


def test_span_test_parameters_are_checked():
    with pytest.raises(ValueError):
        make_filter("skeletal_zero_phase", span_sigmas=-1.0)
    with pytest.raises(ValueError):
        make_filter("skeletal_zero_phase", span_travel=-0.5)


def test_span_test_leaves_a_fast_limb_next_to_a_held_back_stretch_alone():
    """A foot turning fast (a 300 mm circle at 2 Hz, ~125 mm a frame) whose samples 86-90 the gate
    held back: the quadratic across the wide gap misses the turn, but the foot's speed on either
    side says it travels more than the miss; nothing next to the hole is flagged."""
    from kinect_mocap.core.filters.base import measured_mask
    from kinect_mocap.core.filters.skeletal_zero_phase import span_glitches

    frames, rng = 150, np.random.default_rng(33)
    t = np.arange(frames) / FPS
    pos = np.repeat(STANDING[None], frames, axis=0)
    foot = JOINT_INDEX["RIGHT_FOOT"]
    phase = 2 * math.pi * 2.0 * t
    pos[:, foot, 0] += 300.0 * np.cos(phase)
    pos[:, foot, 2] += 300.0 * np.sin(phase)
    noisy = pos + rng.normal(0.0, 12.0, pos.shape)
    conf = np.ones((frames, JOINT_COUNT))
    usable = np.ones(conf.shape, bool)
    usable[86:91, foot] = False
    found = span_glitches(noisy, measured_mask(noisy, conf), usable, bone_sigmas=np.inf)
    assert not found[:, foot].any()

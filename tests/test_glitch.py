"""Issue 8's glitch tests: the live filter's gate learns the noise level of the whole body (a far,
noisy performer is not held back as a stream of glitches), takes a limb already moving when
tracking starts, and the offline filters give every measured sample an output, even a take that
starts or ends on a glitch; the whole-take glitch test of ``robust_zero_phase``."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from conftest import shared_path
from kinect_mocap.core.filters import FILTERS, make_filter
from kinect_mocap.core.filters.robust_zero_phase import bone_culprits, hold_span_ends, hampel_scores
from kinect_mocap.core.joints import JOINT_INDEX
from test_filters import _depth_noise_track, moving_skeleton, run_live


def _err(out, track):
    return np.linalg.norm(out - track.meta["truth"], axis=-1)


def test_live_filter_learns_the_noise_of_a_far_noisy_performer():
    """Twice the documented noise at 4 m (~50 mm a frame per axis, depth 1.5x), no glitches at all:
    the gate must grow to the body's noise. A gate fed only with the innovations it accepted stayed
    at its start value and held back about half the samples, coasting them hundreds of mm off."""
    track = _depth_noise_track(45.0, frames=240, seed=31)
    out, held = run_live("skeletal", track)
    raw = _err(track.positions_mm, track)
    err = _err(out, track)
    assert held[30:].mean() < 0.02
    assert np.percentile(err[30:], 99.9) < np.percentile(raw[30:], 99.9)
    assert err[30:].mean() < raw[30:].mean()


def test_live_filter_keeps_glitches_out_while_learning_a_large_noise():
    """The body scale is a median over joints: one joint's glitches do not widen every gate. At the
    noise of a near performer, 300 mm jumps on one hand every 10 frames are still held back."""
    track = _depth_noise_track(12.0, frames=240, seed=32)
    hand = JOINT_INDEX["RIGHT_HAND"]
    frames = list(range(40, 230, 10))
    for f in frames:
        track.positions_mm[f, hand] += (0.0, 0.0, 300.0)
    out, held = run_live("skeletal", track)
    assert all(held[f, hand] for f in frames)
    assert _err(out, track)[frames, hand].max() < 120.0


def test_live_filter_takes_a_body_already_moving_fast_on_the_first_frames():
    """Tracking starts on a performer moving 360 mm a frame (the sensor sees them mid-dash, or
    reacquires them after a swing): the velocity is unknown on the first frames, so their big
    innovations are motion, not glitches. Held back, every joint fell 380 mm behind on frame 1."""
    track = moving_skeleton(40, seed=33, noise_mm=10.0)
    moved = np.arange(40)[:, None] * np.array([216.0, 0.0, 288.0])
    track.meta["truth"] = track.meta["truth"] + moved[:, None]
    track.positions_mm = track.positions_mm + moved[:, None]
    out, held = run_live("skeletal", track)
    assert not held[:8].any()
    assert _err(out, track)[:8].max() < 150.0


@pytest.mark.parametrize("name", ["skeletal_zero_phase", "robust_zero_phase"])
def test_offline_filters_give_a_take_that_starts_and_ends_on_a_glitch_an_output(name):
    """Outliers are bridged by interpolation, which cannot reach past the take's first or last
    usable sample: those measured samples take the nearest smoothed value, never NaN (the solver
    read a NaN there as an unseen joint and solved the whole limb from nothing: 900 mm off)."""
    track = moving_skeleton(90, seed=34)
    hand, foot = JOINT_INDEX["LEFT_HAND"], JOINT_INDEX["RIGHT_FOOT"]
    track.positions_mm[:3, hand] += (0.0, 300.0, 0.0)
    track.positions_mm[-2:, foot] += (250.0, 0.0, 0.0)
    flt = make_filter(name)
    out = flt.filter_arrays(track.time_s, track.positions_mm, track.confidence)
    assert np.isfinite(out).all()
    err = _err(out, track)
    assert err[:3, hand].max() < 60.0 and err[-2:, foot].max() < 60.0


def test_hold_span_ends_fills_only_measured_samples_outside_the_span():
    out = np.full((6, 15, 3), np.nan)
    out[2:4, 0] = [[1.0, 1.0, 1.0], [2.0, 2.0, 2.0]]
    measured = np.ones((6, 15), bool)
    measured[5, 0] = False
    hold_span_ends(out, measured)
    assert np.allclose(out[:2, 0], 1.0) and np.allclose(out[4, 0], 2.0)
    assert np.isnan(out[5, 0]).all()          # not measured: stays missing
    assert np.isnan(out[:, 1]).all()          # a joint with no smoothed value at all: left alone


def test_robust_zero_phase_flags_a_glitch_the_bones_and_the_median_see():
    """A 5-frame, 250 mm glitch on the left elbow: flagged on every frame, and nowhere else on the
    elbow; the bone test names the elbow, not its neighbours, as the culprit."""
    track = moving_skeleton(120, seed=35)
    elbow = JOINT_INDEX["LEFT_ELBOW"]
    track.positions_mm[60:65, elbow] += (0.0, 0.0, -250.0)
    flt = make_filter("robust_zero_phase")
    flagged = flt.outliers(track.time_s, track.positions_mm, track.confidence)
    assert flagged[60:65, elbow].all()
    assert not np.delete(flagged[:, elbow], range(58, 67)).any()
    seen = np.ones(track.confidence.shape, bool)
    from kinect_mocap.core.filters.robust_zero_phase import running_median
    ref = running_median(track.positions_mm, seen, 11)
    _, score = hampel_scores(track.positions_mm, ref, seen, 1.5)
    culprit = bone_culprits(track.positions_mm, seen, score, 3.0, 25.0)
    assert culprit[60:65, elbow].all()
    assert not culprit[60:65, JOINT_INDEX["LEFT_SHOULDER"]].any()
    assert not culprit[60:65, JOINT_INDEX["LEFT_HAND"]].any()
    out = flt.filter_arrays(track.time_s, track.positions_mm, track.confidence)
    assert _err(out, track)[55:70, elbow].max() < 40.0


def test_robust_zero_phase_is_registered_offline_and_checks_its_parameters():
    assert not FILTERS["robust_zero_phase"].causal
    with pytest.raises(ValueError, match="window"):
        make_filter("robust_zero_phase", window=10)
    with pytest.raises(ValueError, match="reference"):
        make_filter("robust_zero_phase", reference="mean")
    with pytest.raises(TypeError, match="offline"):
        make_filter("robust_zero_phase").update(0.0, np.zeros((15, 3)), np.ones(15))


def test_limits_tables_run_alone_on_one_clip():
    """`python -m kinect_mocap.validation.limits_tables` prints the sweep table for the clips asked."""
    clip = shared_path("bvh", "bandai_namco", "dataset-1_walk_normal_002.bvh")
    r = subprocess.run([sys.executable, "-m", "kinect_mocap.validation.limits_tables", "--clips", clip.name,
                        "--tables", "sweep", "--no-kinect", "--live-param", "gate_sigma=4.5"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "## Noise sweep" in r.stdout and "| 2× | 1 |" in r.stdout
    assert "Cross-dataset" not in r.stdout
    bad = subprocess.run([sys.executable, "-m", "kinect_mocap.validation.limits_tables", "--clips", clip.name,
                          "--tables", "sweep", "--live-param", "gate_sigma"], capture_output=True, text=True)
    assert bad.returncode != 0 and "NAME=VALUE" in bad.stderr


def test_bake_filter_smooths_the_trunk_more_than_the_limbs():
    """The same 2.5 Hz wobble on the torso and on a hand: the trunk's lower cutoff takes more of it
    off the torso; with trunk_cutoff_ratio=1 both come out the same."""
    track = moving_skeleton(150, seed=36, noise_mm=0.0)
    torso, hand = JOINT_INDEX["TORSO"], JOINT_INDEX["LEFT_HAND"]
    wobble = 40.0 * np.sin(2 * np.pi * 2.5 * track.time_s)
    for j in (torso, hand):
        track.positions_mm[:, j, 0] += wobble

    def left(**kw):
        # The smoother alone: the length projection after it would share the wobble among neighbours.
        out = make_filter("skeletal_zero_phase", length_passes=0, **kw).filter_arrays(
            track.time_s, track.positions_mm, track.confidence)
        base = track.meta["truth"]
        return [np.std((out - base)[30:-30, j, 0]) for j in (torso, hand)]
    t_default, h_default = left()
    t_same, h_same = left(trunk_cutoff_ratio=1.0)
    assert t_default < 0.5 * h_default
    assert abs(t_same - h_same) < 0.1 * h_same


def test_take_ends_on_outliers_continue_the_motion_instead_of_stopping():
    """A hand moving 25 mm a frame, thrown 300 mm off on the take's first frames: the filled-in
    start keeps (half) the motion of the smoothed span it joins, nearer the truth than holding the
    span's first value."""
    from kinect_mocap.core.filters.base import measured_mask
    from kinect_mocap.core.filters.butterworth import zero_phase_lowpass
    track = moving_skeleton(90, seed=37)
    hand = JOINT_INDEX["LEFT_HAND"]
    ramp = np.arange(90)[:, None] * np.array([0.0, 0.0, -25.0])
    track.meta["truth"][:, hand] += ramp
    track.positions_mm[:, hand] += ramp
    track.positions_mm[:3, hand] += (0.0, 300.0, 0.0)
    flt = make_filter("skeletal_zero_phase", trunk_cutoff_ratio=1.0, length_passes=0)
    t, p, c = track.time_s, track.positions_mm, track.confidence
    measured = measured_mask(p, c)
    usable = measured & ~flt.outliers(t, p, c)
    assert not usable[:3, hand].any()
    from kinect_mocap.core.filters.skeletal_zero_phase import EDGE_PERIODS
    smoothed = zero_phase_lowpass(t, p, usable, 3.0, 2, keep_bridged=True, edge_periods=EDGE_PERIODS)
    held, continued = smoothed.copy(), smoothed.copy()
    hold_span_ends(held, measured)
    hold_span_ends(continued, measured, t)
    e_held, e_cont = _err(held, track)[:3, hand], _err(continued, track)[:3, hand]
    assert (e_cont < e_held).all() and e_cont[0] < 0.7 * e_held[0]
    out = flt.filter_arrays(t, p, c)
    assert np.allclose(out[:3, hand], continued[:3, hand])


def test_limits_table_names_the_worst_single_clip():
    """The limits-vs-off table judges the mean over clips and, beside it, the worst single clip,
    named: a clip 5 % worse fails the per-clip verdict even when the mean holds."""
    from kinect_mocap.validation.limits_tables import NOISE_LEVELS, SWEEP_METRICS, render, sweep_summary

    def fig(scale=1.0):
        return {"position_mm": 10.0 * scale, "direction_deg": 2.0 * scale, "p999_mm": 50.0 * scale,
                "jitter": 3.0 * scale, "lag_frames": 0.5}

    rows = []
    for level in NOISE_LEVELS:
        for k, clip in enumerate(("a.bvh", "b.bvh", "c.bvh", "d.bvh")):
            bad = 1.05 if (clip == "c.bvh" and level == 1.5) else 1.0
            rows.append({"clip": clip, "part": "bandai", "level": level, "raw": fig(2.0), "live_filter": fig(),
                         "solve:none:anatomical": fig(bad), "solve:none:off": fig(),
                         "solve:bake:anatomical": fig(0.99), "solve:bake:off": fig()})
    s = sweep_summary(rows)
    lim = s[1.5]["limits"]["none"]
    assert all(lim[k]["worst_clip"] == "c.bvh" and abs(lim[k]["worst_clip_change"] - 0.05) < 1e-9
               for k in SWEEP_METRICS)
    assert lim["jitter"]["change"] < 0.02            # the mean over four clips holds
    text = "\n".join(render({"limits": {"sweep": rows}}))
    assert "(means over clips): ✓" in text
    assert "Per clip: ✗ (worst single clip +5.0 %: c.bvh" in text
    ok = [dict(r, **{"solve:none:anatomical": fig()}) for r in rows]
    assert "Per clip: ✓" in "\n".join(render({"limits": {"sweep": ok}}))


def test_bake_filter_removes_a_glitch_longer_than_the_causal_test_holds_back():
    """A still foot thrown 130 mm sideways for 10 frames, the shin only a little longer: each causal
    pass takes it as a move after a few frames, but the forward pass's jump in and the backward
    pass's jump out pair up around a span whose shin is off its length throughout: the whole span
    is an outlier, bridged."""
    from kinect_mocap.core.filters.skeletal_zero_phase import held_back_mask
    track = moving_skeleton(120, seed=41, noise_mm=8.0)
    foot = JOINT_INDEX["LEFT_FOOT"]
    track.positions_mm[50:60, foot] += (130.0, 0.0, 0.0)
    flt = make_filter("skeletal_zero_phase")
    t, p, c = track.time_s, track.positions_mm, track.confidence
    passes = held_back_mask(t, p, c) | held_back_mask(t, p, c, reverse=True)
    assert not passes[50:60, foot].all()           # the causal passes alone let some of it in
    assert flt.outliers(t, p, c)[50:60, foot].all()
    out = flt.filter_arrays(t, p, c)
    assert _err(out, track)[48:62, foot].max() < 40.0


def _neck_frame(kind: str):
    """Twice the documented noise at ~3 m (42 mm innovation scale): the filter run to frame 80,
    then frame 80 with the neck 180 mm off its prediction, away from its four segments' other
    ends: alone (a glitch), or with every joint (the whole body jolted: a real, fast move)."""
    from kinect_mocap.core.filters.skeletal import LENGTH_PAIRS, SkeletalFilter
    track = _depth_noise_track(24.0, frames=120, seed=41)
    f, neck = 80, JOINT_INDEX["NECK"]
    flt = SkeletalFilter()
    for i in range(f):
        flt.update(track.time_s[i], track.positions_mm[i], track.confidence[i])
    truth = track.meta["truth"][f]
    ends = [b if a == neck else a for a, b in LENGTH_PAIRS if neck in (a, b)]
    away = sum((truth[neck] - truth[k]) / np.linalg.norm(truth[neck] - truth[k]) for k in ends)
    away[2] = 0.0
    away *= 180.0 / np.linalg.norm(away)
    prediction = flt._x + flt._v * (track.time_s[f] - flt._t)[:, None]
    z = track.positions_mm[f].copy()
    if kind == "move":
        z += prediction[neck] + away - z[neck]      # every joint: the bones as measured
    else:
        z[neck] = prediction[neck] + away
    scale = max(flt._scale[neck], flt._body_scale)
    inside = np.sum((away / scale) ** 2 / np.array([1.0, 1.0, 2.25])) < flt.gate_sigma ** 2
    return flt, track.time_s[f], z, track.confidence[f], neck, inside


def test_live_filter_holds_back_a_glitch_inside_the_gate_whose_bones_all_disagree():
    """A 180 mm glitch at twice the noise is inside the 4.5-scale gate and each of the neck's four
    segments stays inside its own 3-sigma tolerance, so neither test alone doubts it; every
    segment 2-2.5 sigmas long at once does not happen by noise. Taken, the track followed it."""
    flt, t, z, c, neck, inside = _neck_frame("glitch")
    assert inside and not flt._breaks_bones(z, np.ones(len(z), bool))[neck]
    flt.update(t, z, c)
    assert flt.held_back[neck]


def test_live_filter_takes_a_fast_trunk_move_of_the_same_size():
    flt, t, z, c, neck, inside = _neck_frame("move")
    flt.update(t, z, c)
    assert inside and not flt.held_back[neck]


def test_live_filter_does_not_blame_a_joint_for_its_neighbours_glitch():
    """The left elbow 250 mm off breaks the upper arm, whose other end is the shoulder: the broken
    segment is evidence against the more surprising end only, so the shoulder's own (small)
    innovation is not doubted with it."""
    from kinect_mocap.core.filters.skeletal import SkeletalFilter
    track = _depth_noise_track(12.0, frames=61, seed=42)
    flt = SkeletalFilter()
    for i in range(60):
        flt.update(track.time_s[i], track.positions_mm[i], track.confidence[i])
    z = track.meta["truth"][60].copy()
    elbow, shoulder = JOINT_INDEX["LEFT_ELBOW"], JOINT_INDEX["LEFT_SHOULDER"]
    z[elbow] += (250.0, 0.0, 0.0)
    seen = np.ones(len(z), bool)
    surprise = np.zeros(len(z))
    surprise[elbow] = 50.0
    assert flt._bone_strain(z, seen)[shoulder] > 1.0          # counted for both ends
    blamed = flt._bone_strain(z, seen, blamed=flt._blamed_ends(surprise))
    assert blamed[elbow] > 1.0 and blamed[shoulder] < 1.0
    assert flt._breaks_bones(z, seen)[shoulder] and not flt._breaks_bones(z, seen, blamed=flt._blamed_ends(surprise))[shoulder]


def test_live_filter_gates_a_far_performers_first_settled_frame_by_its_noise():
    """Twice the noise at 4-5 m (~45 mm per axis): on the first frame with a known velocity the gate
    used the prior noise (15 mm) and held back most joints, which then coasted up to 400 mm off
    (a DEV walk, frame 3). The frame's own innovations set the body's noise before they are judged."""
    track = _depth_noise_track(45.0, frames=40, seed=43)
    out, held = run_live("skeletal", track)
    raw = _err(track.positions_mm, track)
    err = _err(out, track)
    assert held[:6].sum() <= 1
    assert err[:10].max() < raw[:10].max()


def test_live_filter_takes_a_return_from_a_glitch_the_track_began_on_at_once():
    """Twice the noise at 2.5 m: the left elbow is 250 mm off for the first 5 frames, so its track
    begins on the glitch, and no bone length is known yet. The mirror tolerance (the four ends'
    noise, ~300 mm) breaks nothing, so the return was held back a frame, 250-320 mm off. The
    returning sample fits the right arm's segments better than the track: taken at once."""
    elbow = JOINT_INDEX["LEFT_ELBOW"]
    for seed in (50, 51, 52, 53):
        track = _depth_noise_track(24.0, frames=30, seed=seed)
        track.positions_mm[:5, elbow] += (0.0, -250.0, 0.0)
        out, held = run_live("skeletal", track)
        assert not held[5, elbow]
        assert _err(out, track)[5, elbow] < 150.0


def test_live_filter_holds_a_glitch_on_a_joint_whose_bones_are_not_known_yet():
    """The left knee 250 mm off on frames 4-7, before its bones are known (8 samples): the jump fits
    the thigh's and shin's mirror images worse than the track it leaves, so it is held as a jump
    that breaks a bone would be, not taken on its second frame (it was, and the track followed the
    glitch 210-260 mm off)."""
    knee = JOINT_INDEX["LEFT_KNEE"]
    for seed, offset in ((50, (0.0, 0.0, -250.0)), (51, (0.0, 0.0, -250.0)), (52, (200.0, 0.0, 0.0))):
        track = _depth_noise_track(12.0, frames=30, seed=seed)
        track.positions_mm[4:8, knee] += offset
        out, held = run_live("skeletal", track)
        assert held[4:8, knee].all() and not held[8:12, knee].any()
        assert _err(out, track)[4:10, knee].max() < 80.0


def test_live_filter_learns_a_far_performers_noise_in_its_first_frames():
    """Twice the noise at 4-5 m: a joint's scale starts at the 15 mm prior. Learned at a weight of
    0.05 a frame it was a third of its value after 7 frames and half after 11, and the One Euro
    stage, whose speed term is in units of it, followed the noise meanwhile. Its first settled
    innovations are now averaged plainly."""
    from kinect_mocap.core.filters.skeletal import SkeletalFilter
    track = _depth_noise_track(45.0, frames=130, seed=60)
    flt = SkeletalFilter()
    scales = {}
    for i in range(130):
        flt.update(track.time_s[i], track.positions_mm[i], track.confidence[i])
        scales[i] = float(np.median(flt._scale))
    assert scales[10] > 0.8 * scales[120]
    assert scales[6] > 0.6 * scales[120]


def _hand_off_along_forearm_first_frames():
    """The left hand 200 mm off along its forearm on frames 0-2 of a 6x-noise track."""
    hand, elbow = JOINT_INDEX["LEFT_HAND"], JOINT_INDEX["LEFT_ELBOW"]
    track = _depth_noise_track(6.0, frames=30, seed=70)
    truth = track.meta["truth"]
    along = (truth[0, hand] - truth[0, elbow]) / np.linalg.norm(truth[0, hand] - truth[0, elbow])
    track.positions_mm[:3, hand] += 200.0 * along
    return hand, track


def test_live_filter_halves_a_first_frames_length_error_against_the_mirror():
    """The left hand 200 mm off along its forearm on frames 0-2, before any length is known: the
    forearm and its mirror image are moved to the mean of their lengths, so half of the error goes
    (the right hand takes a quarter of it: which side is wrong is not known). The worst joint of
    those frames was 200 mm off."""
    hand, track = _hand_off_along_forearm_first_frames()
    out, _ = run_live("skeletal", track)
    assert _err(out, track)[:3].max() < 150.0


def test_young_joint_rules_switch_off_in_the_live_filter_and_the_bakes_glitch_test():
    """``mirror_start=False`` turns the mirror-segment rules of a joint whose bones are not known yet
    off: the knee glitch of frames 4-7 is taken on its second frame again (the track follows it),
    the first frames' forearm error is no longer halved, and the bake passes the switch on to its
    glitch test (its forward pass then holds the knee back as the live filter does), where it is
    off by default."""
    from kinect_mocap.core.filters.skeletal_zero_phase import SkeletalZeroPhaseFilter, held_back_mask
    knee = JOINT_INDEX["LEFT_KNEE"]
    track = _depth_noise_track(12.0, frames=30, seed=50)
    track.positions_mm[4:8, knee] += (0.0, 0.0, -250.0)
    _, held_on = run_live("skeletal", track)
    _, held_off = run_live("skeletal", track, mirror_start=False)
    assert held_on[4:8, knee].all() and not held_off[5:8, knee].all()
    for mirror in (True, False):
        bake = SkeletalZeroPhaseFilter(mirror_start=mirror)
        assert bake.glitch_params["mirror_start"] is mirror
        forward = held_back_mask(track.time_s, track.positions_mm, track.confidence, **bake.glitch_params)
        _, live = run_live("skeletal", track, mirror_start=mirror, scale_start=False)
        assert np.array_equal(forward, live)
    assert make_filter("skeletal_zero_phase", mirror_start=True).glitch_params["mirror_start"] is True
    assert SkeletalZeroPhaseFilter().glitch_params["mirror_start"] is False     # off in the bake

    hand, track = _hand_off_along_forearm_first_frames()
    on, _ = run_live("skeletal", track)
    off, _ = run_live("skeletal", track, mirror_start=False)
    assert _err(on, track)[:3, hand].max() < 150.0 < _err(off, track)[:3, hand].max()


def test_bake_excursion_is_not_paired_with_a_jump_out_of_a_glitch_the_take_began_on():
    """The open tracker's kick (depth): the right elbow's track began on a 250-330 mm glitch (frames
    0-5). The backward pass held those samples; the forward pass, whose track began on them, held
    the return once and took it (frame 5). Paired with the backward pass's jump before a later
    glitch (frame 12), the good frames between were taken as one excursion, and the bake bridged
    them 530 mm off after the solver. A forward jump whose earlier samples the backward pass held
    all the way back to the take's start is a return, not a jump into an excursion (and the same
    at the take's end); the same pattern inside the take is still an excursion."""
    from kinect_mocap.core.filters.skeletal_zero_phase import excursions
    elbow = JOINT_INDEX["RIGHT_ELBOW"]
    track = _depth_noise_track(6.0, frames=40, seed=90)
    p = track.positions_mm.copy()
    measured = np.ones(track.confidence.shape, bool)

    def masks(start):
        fh, fj, bh, bj = (np.zeros(measured.shape, bool) for _ in range(4))
        bh[start:start + 4, elbow] = True        # the backward pass held the glitch before it
        fh[start + 4, elbow] = fj[start + 5, elbow] = True
        bj[start + 12, elbow] = bh[start + 13, elbow] = True
        return fh, fj, bh, bj

    p[4:14, elbow] += (0.0, -150.0, 0.0)         # bones off over the span: an excursion's evidence
    at_start = excursions(p, measured, *masks(0), take_ends=False)[:, elbow]
    assert at_start[4:14].all()                  # without the rule: the span taken as one glitch
    assert not excursions(p, measured, *masks(0))[:, elbow].any()
    q = track.positions_mm.copy()
    q[14:24, elbow] += (0.0, -150.0, 0.0)
    fh, fj, bh, bj = masks(10)
    inside = excursions(q, measured, fh, fj, bh, bj)[:, elbow]
    assert inside[14:24].all()

    # backward in time: a take that ends on a glitch the forward pass held
    rev = p[::-1].copy()
    fh, fj, bh, bj = (m[::-1] for m in masks(0))
    assert not excursions(rev, measured, bh, bj, fh, fj)[:, elbow].any()
    assert excursions(rev, measured, bh, bj, fh, fj, take_ends=False)[:, elbow].any()


def test_live_filter_starts_a_far_joints_noise_scale_from_its_depth():
    """A performer at 5 m, 50 mm of noise per axis: a joint's first scale is the noise its depth
    predicts (twice the reference distance's, the noise model's growth with distance, clamped at
    the sensor's 4.5 m), not the 15 mm prior, so the first settled frames are gated and smoothed
    at that noise (every seed closer on frames 2-7 than from the flat prior)."""
    from kinect_mocap.core.filters.skeletal import SkeletalFilter
    track = _depth_noise_track(1.0, frames=3, seed=100)
    flt = SkeletalFilter()
    flt.update(0.0, track.meta["truth"][0] + (0.0, 0.0, 2500.0), track.confidence[0])
    assert np.allclose(flt._scale, 2.0 * flt.noise_mm)
    for seed in range(100, 106):
        track = _depth_noise_track(1.0, frames=40, seed=seed)
        truth = track.meta["truth"]
        noisy = truth + 50.0 * (track.positions_mm - truth)
        truth[..., 2] += 2500.0
        track.positions_mm = noisy + (0.0, 0.0, 2500.0)
        errs = [_err(run_live("skeletal", track, depth_prior=on)[0], track)[2:8].mean() for on in (True, False)]
        assert errs[0] < errs[1]


def test_live_filter_follows_a_held_joints_samples_while_it_moves():
    """The waving right hand 300 mm off along its forearm for six frames: held back (the forearm is
    broken), and carried by its elbow, which barely moves, it fell 90-130 mm behind the wave. A
    glitch is an offset that moves with the body: the held estimate keeps its offset from the held
    samples, so it follows the wave."""
    hand, elbow = JOINT_INDEX["RIGHT_HAND"], JOINT_INDEX["RIGHT_ELBOW"]
    for seed in (80, 81, 82):
        track = _depth_noise_track(6.0, frames=80, seed=seed)
        truth = track.meta["truth"]
        along = (truth[40, hand] - truth[40, elbow]) / np.linalg.norm(truth[40, hand] - truth[40, elbow])
        track.positions_mm[40:46, hand] += 300.0 * along
        out, held = run_live("skeletal", track)
        assert held[40:46, hand].all()
        assert _err(out, track)[40:47, hand].max() < 65.0
        out, _ = run_live("skeletal", track, follow_held=False)
        assert _err(out, track)[40:47, hand].max() > 85.0


def test_live_filter_returns_to_the_track_before_two_glitches_in_a_row():
    """Two glitch events in a row on the left hand (its forearm turned 1 rad one way for three
    frames, then the other way for three: lengths kept, so each is taken as a real move on its
    second frame). The second jump taken used to replace the track left by the first (the first
    glitch's), so the true sample's return was held back a frame, 215-250 mm off; the track before
    both is kept and the return is taken at once."""
    hand, elbow = JOINT_INDEX["LEFT_HAND"], JOINT_INDEX["LEFT_ELBOW"]

    def turned(v, angle):
        c, s = np.cos(angle), np.sin(angle)
        return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])

    for seed in (90, 91, 92):
        track = _depth_noise_track(6.0, frames=80, seed=seed)
        truth, z = track.meta["truth"], track.positions_mm
        for first, last, angle in ((40, 43, 1.0), (43, 46, -1.0)):
            for i in range(first, last):
                z[i, hand] = z[i, elbow] + turned(truth[i, hand] - truth[i, elbow], angle) + (z[i, hand] - truth[i, hand])
        out, held = run_live("skeletal", track)
        assert not held[46, hand] and _err(out, track)[46, hand] < 150.0
        _, held = run_live("skeletal", track, keep_left_track=False)
        assert held[46, hand]

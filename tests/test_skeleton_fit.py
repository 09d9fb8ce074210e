"""Fitting the armature to a take: robust lengths, symmetry, the T-pose rest, and the foot height."""
from __future__ import annotations

import numpy as np
import pytest

from kinect_mocap.core import joints as J
from kinect_mocap.core.skeleton_fit import (ANKLE_HEIGHT_PER_LEG, LEAF_LENGTH_FRACTION, MEASURED,
                                            build_rest_skeleton, fit_skeleton)

from tests.test_solve import BI, LENGTHS, make_fit, posed


def _take(n=300, noise=0.01, seed=0):
    rng = np.random.default_rng(seed)
    truth = make_fit()
    _, _, pos = posed(truth, rng, n)
    return truth, pos + rng.normal(scale=noise, size=pos.shape), rng


def test_lengths_recovered_from_a_noisy_take():
    truth, pos, _ = _take()
    fit = fit_skeleton(pos, np.ones(pos.shape[:2], bool))
    for name in MEASURED:
        assert abs(fit.lengths[BI[name]] - LENGTHS[name]) < 0.004, name
    assert abs(fit.hip_half_width - truth.hip_half_width) < 0.004
    # Symmetrised: each left bone has exactly its mirror's length.
    for b in J.BONES:
        if b.name.startswith("LEFT_"):
            assert fit.lengths[BI[b.name]] == fit.lengths[BI["RIGHT_" + b.name[5:]]]
    assert fit.stats["LEFT_SHOULDER"]["samples"] > 500   # both arms pooled


def test_outliers_and_missing_frames_do_not_move_the_lengths():
    truth, pos, rng = _take(noise=0.005, seed=1)
    valid = rng.random(pos.shape[:2]) > 0.2
    bad = rng.random(len(pos)) < 0.15
    pos[bad, J.L_ELBOW] += rng.normal(scale=0.4, size=(bad.sum(), 3))   # tracking glitches
    pos[rng.random(len(pos)) < 0.05, J.R_KNEE] = np.nan                  # NaN but "valid"
    fit = fit_skeleton(pos, valid)
    assert abs(fit.lengths[BI["LEFT_SHOULDER"]] - LENGTHS["LEFT_SHOULDER"]) < 0.01
    assert abs(fit.lengths[BI["LEFT_ELBOW"]] - LENGTHS["LEFT_ELBOW"]) < 0.01
    assert abs(fit.lengths[BI["RIGHT_HIP"]] - LENGTHS["RIGHT_HIP"]) < 0.005


def test_one_side_unseen_uses_the_mirror_and_none_seen_is_a_clear_error():
    _, pos, _ = _take(n=50)
    valid = np.ones(pos.shape[:2], bool)
    valid[:, J.L_HAND] = False
    fit = fit_skeleton(pos, valid)
    assert abs(fit.lengths[BI["LEFT_ELBOW"]] - LENGTHS["LEFT_ELBOW"]) < 0.01
    valid[:, J.R_HAND] = False
    with pytest.raises(ValueError, match="LEFT_ELBOW.*RIGHT_ELBOW.*LEFT_ELBOW and LEFT_HAND"):
        fit_skeleton(pos, valid)
    valid[:] = True
    valid[:, J.HEAD] = False
    with pytest.raises(ValueError, match="bone NECK is never measured"):
        fit_skeleton(pos, valid)
    with pytest.raises(ValueError, match=r"positions must be \(F, 15, 3\)"):
        fit_skeleton(pos[:, :14], valid[:, :14])


def test_rest_pose_is_a_t_pose_on_the_floor():
    fit = build_rest_skeleton(LENGTHS, 0.1, 0.07)
    rest = fit.joint_rest_positions()
    leg = LENGTHS["LEFT_HIP"] + LENGTHS["LEFT_KNEE"]
    assert np.isclose(fit.pelvis_height, leg + 0.07)
    np.testing.assert_allclose(fit.rest_heads[BI["PELVIS"]], [0, 0, leg + 0.07])
    np.testing.assert_allclose(rest[[J.L_FOOT, J.R_FOOT], 2], 0.07)
    np.testing.assert_allclose(rest[J.L_HIP] - rest[J.R_HIP], [0.2, 0, 0])
    arm = rest[J.L_HAND] - rest[J.NECK]
    np.testing.assert_allclose(arm, [LENGTHS["LEFT_CLAVICLE"] + LENGTHS["LEFT_SHOULDER"]
                                     + LENGTHS["LEFT_ELBOW"], 0, 0], atol=1e-12)
    np.testing.assert_allclose(rest[J.HEAD, :2], 0)
    # Every bone lies along its rest direction, its frame's Y; left hands point +X, feet forward (-Y).
    for i, b in enumerate(J.BONES):
        d = fit.rest_tails[i] - fit.rest_heads[i]
        np.testing.assert_allclose(d / np.linalg.norm(d), fit.rest_frames[i][:, 1], atol=1e-12)
        assert np.isclose(np.linalg.norm(d), fit.lengths[i])
    np.testing.assert_allclose(fit.rest_frames[BI["LEFT_FOOT"]][:, 1], [0, -1, 0])
    # Leaf bones in proportion to their parents.
    assert np.isclose(fit.lengths[BI["LEFT_HAND"]], LEAF_LENGTH_FRACTION["HAND"][1] * LENGTHS["LEFT_ELBOW"])
    assert fit.stature_estimate() > fit.rest_heads[BI["HEAD"], 2]


def test_foot_height_from_the_floor_or_in_proportion():
    _, pos, _ = _take(n=100, noise=0.0)
    valid = np.ones(pos.shape[:2], bool)
    stance = np.minimum(pos[:, J.L_FOOT, 2], pos[:, J.R_FOOT, 2])
    pos = pos + [0, 0, 0.17 - np.percentile(stance, 10)]   # stance foot joints 12 cm above z = 0.05
    low = np.percentile(np.minimum(pos[:, J.L_FOOT, 2], pos[:, J.R_FOOT, 2]), 10)
    assert np.isclose(low, 0.17)
    fit = fit_skeleton(pos, valid, floor_height=0.05)
    assert np.isclose(fit.foot_joint_height, low - 0.05)
    fit2 = fit_skeleton(pos, valid)
    leg = fit2.lengths[BI["LEFT_HIP"]] + fit2.lengths[BI["LEFT_KNEE"]]
    assert np.isclose(fit2.foot_joint_height, ANKLE_HEIGHT_PER_LEG * leg)
    assert 0.05 < fit2.foot_joint_height < 0.09   # about 7 cm for an 85 cm leg


def test_an_asymmetric_skeleton_keeps_its_own_sides_and_a_symmetric_one_is_pooled():
    from kinect_mocap.core.skeleton_fit import fit_frames
    lengths = dict(LENGTHS)
    lengths["LEFT_SHOULDER"] = LENGTHS["LEFT_SHOULDER"] + 0.012    # a 12 mm longer left upper arm
    truth = build_rest_skeleton(lengths, 0.1, 0.08)
    rng = np.random.default_rng(3)
    _, _, pos = posed(truth, rng, 400)
    valid = np.ones(pos.shape[:2], bool)
    fit = fit_skeleton(pos, valid)
    assert abs(fit.lengths[BI["LEFT_SHOULDER"]] - lengths["LEFT_SHOULDER"]) < 1e-6
    assert abs(fit.lengths[BI["RIGHT_SHOULDER"]] - lengths["RIGHT_SHOULDER"]) < 1e-6
    noisy = fit_skeleton((pos + rng.normal(scale=0.02, size=pos.shape))[:40], valid[:40])   # 40 noisy frames
    assert noisy.lengths[BI["LEFT_HIP"]] == noisy.lengths[BI["RIGHT_HIP"]]               # not told apart: pooled
    assert fit_frames(pos, valid).all()


def test_the_fit_uses_complete_plausible_frames_from_the_whole_take():
    """A take that starts crouched and half out of view, with a swapped knee later: the lengths come
    from the complete, plausible frames wherever they are, not from the first frames."""
    from kinect_mocap.core.skeleton_fit import fit_frames
    truth, pos, rng = _take(n=200, noise=0.002, seed=4)
    valid = np.ones(pos.shape[:2], bool)
    valid[:60, [J.L_FOOT, J.R_FOOT]] = False             # feet out of view at first
    pos[100:110, J.L_KNEE] = pos[100:110, J.R_KNEE]       # the tracker swaps a knee for ten frames
    use = fit_frames(pos, valid)
    assert not use[:60].any() and not use[100:110].any() and use[60:100].all()
    fit = fit_skeleton(pos, valid)
    for name in MEASURED:
        assert abs(fit.lengths[BI[name]] - truth.lengths[BI[name]]) < 0.003, name


def _live_frames(moving: bool, n=150, seed=0):
    """A performer 2.5 m away: standing (a few mm of tracker wander) or walking at 1.2 m/s."""
    from kinect_mocap.core import joints
    rng = np.random.default_rng(seed)
    truth = make_fit()
    _, _, pos = posed(truth, rng, n)
    pos = np.repeat(pos[:1], n, axis=0) if not moving else pos * 0.2 + pos[:1] * 0.8
    t = np.arange(n) / 30.0
    if moving:
        pos = pos + np.array([1.2, 0, 0]) * t[:, None, None]
    pos = pos + rng.normal(scale=0.003, size=pos.shape) + np.array([0, 2.5, 0])
    mm = joints.blender_to_nite(pos)
    return t, mm, np.ones(mm.shape[:2])


@pytest.mark.parametrize("moving", [False, True])
def test_live_calibration_by_stillness_and_completeness_within_3_s(moving):
    from kinect_mocap.core.pipeline import CALIBRATION_TIMEOUT_S, LivePipeline
    t, mm, conf = _live_frames(moving)
    conf[:20, J.L_FOOT] = 0.0                             # the feet come into view after 20 frames
    live = LivePipeline(filter_name="none")
    statuses, first = [], None
    for f in range(len(t)):
        pose = live.push(t[f], mm[f], conf[f])
        statuses.append(live.calibration_status)
        if pose is not None:
            first = f
            break
    assert first is not None and t[first] <= 3.0
    assert any("whole body" in s and "LEFT_FOOT" in s for s in statuses[:20])
    if moving:
        assert any("hold still" in s for s in statuses[20:first])
        assert t[first] >= 1.0            # waited for stillness a while, then calibrated anyway
    else:
        assert first <= 20 + live.calibration_frames + 2 and t[first] < CALIBRATION_TIMEOUT_S
    assert statuses[-1] == "calibrated" and live.calibrated


def test_live_frames_out_of_the_sensors_range_are_unseen():
    from kinect_mocap.core.pipeline import LivePipeline
    t, mm, conf = _live_frames(False, n=60)
    mm[40:, J.HEAD, 2] = -10.0            # behind the sensor from frame 40 on
    mm[5, J.L_HAND] = np.nan
    mm[50, J.TORSO, 2] = 8500.0           # beyond 8 m
    live = LivePipeline(filter_name="none", min_joints=13)
    poses = [live.push(t[f], mm[f], conf[f]) for f in range(len(t))]
    assert live.unseen_joints == 22
    late = [p for p in poses[40:] if p is not None]
    assert len(late) == 20 and all(not p.valid[J.HEAD] for p in late) and not late[10].valid[J.TORSO]
    assert all(np.isfinite(p.local_quats).all() and np.isfinite(p.root_location).all() for p in late)


def test_live_calibration_says_which_joints_it_waits_for():
    from kinect_mocap.core.pipeline import LivePipeline
    t, mm, conf = _live_frames(False, n=40)
    conf[:, [J.HEAD, J.L_FOOT, J.R_FOOT]] = 0.0
    live = LivePipeline(filter_name="none")
    assert all(live.push(t[f], mm[f], conf[f]) is None for f in range(len(t)))
    status = live.calibration_status
    assert status.startswith("waiting for: the performer in view") and "LEFT_FOOT" in status

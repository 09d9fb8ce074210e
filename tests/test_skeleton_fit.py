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

"""The thesis's DOF limits: the table as printed, its joint frames and mirror, and the solver's output
staying inside it."""
from __future__ import annotations

import numpy as np
import pytest

from kinect_mocap.core import joints as J
from kinect_mocap.core.limits import FREE, LOCKED, THESIS_TABLE, thesis_limits
from kinect_mocap.core.rotations import axis_angle_to_matrix, euler_to_matrix, matrix_to_euler, quat_to_matrix
from kinect_mocap.core.solve import PoseSolver, forward_kinematics

from tests.test_solve import BI, make_fit, posed, to_basis

LIM = thesis_limits()
MIRROR = np.diag([-1.0, 1.0, 1.0])


def test_table_is_the_thesis_degree_column():
    assert THESIS_TABLE["femur"] == ((-160, -70, -70), (20, 70, 60))   # the radian column's slips not copied
    assert THESIS_TABLE["tibia"] == ((-10, None, None), (110, None, None))
    tibia = LIM.joints[BI["LEFT_KNEE"]]
    assert tibia.ranges[1:] == (LOCKED, LOCKED)
    np.testing.assert_allclose(np.degrees(tibia.ranges[0]), (-10, 110))
    femur_r = LIM.joints[BI["RIGHT_HIP"]]
    np.testing.assert_allclose(np.degrees(femur_r.ranges[0]), (-160, 20))
    np.testing.assert_allclose(np.degrees(femur_r.ranges[1]), (-70, 70))
    np.testing.assert_allclose(np.degrees(femur_r.ranges[2]), (-60, 70))   # mirrored: (-b, -a)
    hip = LIM.joints[BI["PELVIS"]]
    assert hip.ranges[0] == LOCKED and hip.ranges[2] == LOCKED and hip.order == "YXZ"
    assert LIM.joints[BI["LEFT_CLAVICLE"]].ranges[1] == FREE   # (-20, -10) excludes the rest pose
    assert all(j.ranges[1] in (FREE, LOCKED) for j in thesis_limits(use_ry=False).joints.values())
    assert J.BONE_INDEX["TORSO"] not in LIM.joints and J.BONE_INDEX["LEFT_HAND"] not in LIM.joints


@pytest.mark.parametrize("name", ["CLAVICLE", "SHOULDER", "ELBOW", "HIP", "KNEE", "FOOT"])
def test_right_side_is_the_mirror_with_ry_rz_negated(name):
    rng = np.random.default_rng(0)
    left, right = LIM.joints[BI["LEFT_" + name]], LIM.joints[BI["RIGHT_" + name]]
    q = axis_angle_to_matrix(rng.normal(size=(200, 3)), rng.uniform(0, 1.2, 200))
    a_l = matrix_to_euler(left.frame.T @ q @ left.frame, "XYZ")
    a_r = matrix_to_euler(right.frame.T @ (MIRROR @ q @ MIRROR) @ right.frame, "XYZ")
    np.testing.assert_allclose(a_r, a_l * [1, -1, -1], atol=1e-9)
    assert np.isclose(np.linalg.det(right.frame), 1.0)


def _angles(bone, q):
    return np.degrees(LIM.angles(BI[bone], q[None]))[0]


def test_anatomical_meaning_of_the_angles():
    # Knee flexion carries the foot backward (+Y in Blender): +rx on both sides, as the table's 0..110.
    for side in ("LEFT", "RIGHT"):
        back = axis_angle_to_matrix([1.0, 0, 0], np.radians(50))    # shin (down) swings toward +Y
        assert np.allclose(back @ [0, 0, -1.0], [0, np.sin(np.radians(50)), -np.cos(np.radians(50))])
        np.testing.assert_allclose(_angles(f"{side}_KNEE", back), (50, 0, 0), atol=1e-9)
        # Hip flexion (the thigh forward, toward -Y) is -rx, up to 160.
        np.testing.assert_allclose(_angles(f"{side}_HIP", back.T), (-50, 0, 0), atol=1e-9)
    # Elbow flexion carries the hand forward (-Y): +rx on both sides (0..170).
    fwd_l = axis_angle_to_matrix([0, 0, -1.0], np.radians(70))      # +X arm toward -Y
    assert np.allclose(fwd_l @ [1.0, 0, 0], [np.cos(np.radians(70)), -np.sin(np.radians(70)), 0])
    np.testing.assert_allclose(_angles("LEFT_ELBOW", fwd_l), (70, 0, 0), atol=1e-9)
    np.testing.assert_allclose(_angles("RIGHT_ELBOW", MIRROR @ fwd_l @ MIRROR), (70, 0, 0), atol=1e-9)
    # Upper arm: reaching forward is -rx (90 allowed), hanging at the side rz = -90, raised +rz.
    np.testing.assert_allclose(_angles("LEFT_SHOULDER", fwd_l), (-70, 0, 0), atol=1e-9)
    down_l = axis_angle_to_matrix([0, 1.0, 0], np.radians(90))      # +X arm to -Z
    assert np.allclose(down_l @ [1.0, 0, 0], [0, 0, -1])
    np.testing.assert_allclose(_angles("LEFT_SHOULDER", down_l), (0, 0, -90), atol=1e-9)
    np.testing.assert_allclose(_angles("RIGHT_SHOULDER", MIRROR @ down_l @ MIRROR), (0, 0, 90), atol=1e-9)
    # Clavicle: elevation (shrug) is +rz on the left, inside the table's 0..20.
    shrug = axis_angle_to_matrix([0, -1.0, 0], np.radians(15))      # about forward: +X toward +Z
    np.testing.assert_allclose(_angles("LEFT_CLAVICLE", shrug), (0, 0, 15), atol=1e-9)
    # The root: yaw is ry and survives past the XYZ middle-angle range.
    yaw = axis_angle_to_matrix([0, 0, 1.0], np.radians(120))
    assert np.isclose(_angles("PELVIS", yaw)[1], 120)


def test_clamp_recomposes_inside_the_box_and_is_idempotent():
    rng = np.random.default_rng(1)
    lim = thesis_limits()
    for b, jl in lim.joints.items():
        q = axis_angle_to_matrix(rng.normal(size=(300, 3)), rng.uniform(0, np.pi, 300))
        c = lim.clamp(b, q)
        lo, hi = jl.bounds()
        ang = lim.angles(b, c)
        assert (ang >= lo - 1e-9).all() and (ang <= hi + 1e-9).all(), jl.bone
        np.testing.assert_allclose(lim.clamp(b, c), c, atol=1e-9)
        np.testing.assert_allclose(np.swapaxes(c, -1, -2) @ c, np.broadcast_to(np.eye(3), c.shape), atol=1e-9)
    assert lim.violations.sum() > 0


def test_rotations_inside_the_limits_pass_untouched():
    rng = np.random.default_rng(2)
    lim = thesis_limits()
    for b, jl in lim.joints.items():
        lo, hi = jl.bounds()
        lo_f = np.where(np.isfinite(lo), lo, -0.5)
        hi_f = np.where(np.isfinite(hi), hi, 0.5)
        ang = rng.uniform(lo_f, hi_f, (100, 3)) * 0.98
        q = jl.frame @ euler_to_matrix(ang, jl.order) @ jl.frame.T
        np.testing.assert_allclose(lim.clamp(b, q), q, atol=1e-12)
    assert lim.violations.sum() == 0


@pytest.mark.parametrize("preset", ["thesis", "anatomical"])
def test_solver_output_respects_the_limits_and_counts_violations(preset):
    rng = np.random.default_rng(3)
    fit = make_fit()
    # Far outside the table: arbitrary rotations everywhere (arms behind the back, knees backward...).
    n = 300
    q = axis_angle_to_matrix(rng.normal(size=(n, J.BONE_COUNT, 3)), rng.uniform(0, np.pi, (n, J.BONE_COUNT)))
    for b in ("HEAD", "LEFT_HAND", "RIGHT_HAND", "LEFT_FOOT", "RIGHT_FOOT"):
        q[:, BI[b]] = np.eye(3)
    pos = forward_kinematics(fit, to_basis(fit, q), np.zeros((n, 3)))
    solver = PoseSolver(fit, limits=preset)
    motion = solver.solve_track(pos, np.ones((n, 15), bool))
    rel = quat_to_matrix(motion.local_quats)
    rel = fit.rest_frames[None] @ rel @ np.swapaxes(fit.rest_frames, -1, -2)[None]   # basis -> Q
    for b, jl in solver.limits.joints.items():
        lo, hi = jl.outer_bounds()   # a soft limit (the clavicles) approaches its bound + soft
        ang = solver.limits.angles(b, rel[:, b])
        assert (ang >= lo - 1e-6).all() and (ang <= hi + 1e-6).all(), \
            (jl.bone, np.degrees(ang.min(0)), np.degrees(ang.max(0)))
    rep = motion.limit_violations
    assert rep["LEFT_KNEE"]["rx"] > 0
    if preset == "thesis":
        assert rep["PELVIS"]["rx"] > 0 and "TORSO" not in rep and rep["RIGHT_SHOULDER"]
    else:   # the root, spine and ball joints are free; hinges (flexion and side) and clavicles clamped
        assert not {"PELVIS", "TORSO", "LEFT_SHOULDER", "LEFT_HIP"} & set(rep)
        assert rep["LEFT_ELBOW"]["rx"] > 0 and rep["RIGHT_CLAVICLE"]


def test_a_twist_outside_the_box_is_turned_back_before_the_direction_is_moved():
    """The upper arm's twist comes from the elbow's plane, the noisiest thing measured; in XYZ it
    leaks into all three angles, so a bad twist alone can put a well-measured direction outside
    the box. The clamp then turns the twist back and leaves the direction where it was."""
    lim = thesis_limits()
    b = BI["LEFT_SHOULDER"]
    jl = lim.joints[b]
    rest_dir = np.asarray(J.BONES[b].rest_direction, float)
    rng = np.random.default_rng(8)
    n = 200
    inside = jl.frame @ euler_to_matrix(np.radians(rng.uniform([-80, -60, -80], [50, 60, 80], (n, 3)))) @ jl.frame.T
    twist = axis_angle_to_matrix(np.tile(rest_dir, (n, 1)),
                                 np.radians(rng.uniform(100, 130, n) * rng.choice([-1, 1], n)))
    q = inside @ twist                     # same direction as ``inside``, twisted far past the range
    out = lim.clamp(b, q)
    lo, hi = jl.bounds()
    ang = lim.angles(b, out)
    assert (ang >= lo - 1e-9).all() and (ang <= hi + 1e-9).all()
    moved = np.linalg.norm(np.einsum("nij,j->ni", out, rest_dir) - np.einsum("nij,j->ni", q, rest_dir), axis=-1)
    moved = np.degrees(2 * np.arcsin(np.minimum(moved / 2, 1)))
    # The twist is searched on a 1.5-degree grid, so a few tenths of a degree may be left to the
    # clamp; where turning the twist all the way costs more than moving the direction a little
    # (one degree of direction weighs four of twist), the direction moves, but only a little.
    assert (moved < 0.5).mean() > 0.95, (moved < 0.5).mean()
    assert moved.max() < 15
    assert lim.violations[b].sum() > 0     # still counted: the measurement was outside the table
    # A direction no twist can bring inside (the arm far behind the back) is still clamped.
    behind = jl.frame @ euler_to_matrix(np.radians([[150.0, 0.0, 0.0]])) @ jl.frame.T
    got = lim.angles(b, lim.clamp(b, behind))
    assert (got >= lo - 1e-9).all() and (got <= hi + 1e-9).all()


def test_knee_clamp_keeps_the_hinge():
    fit = make_fit()
    bends = np.array([30.0, 109.0, 125.0, 160.0])
    n = len(bends)
    q = np.tile(np.eye(3), (n, J.BONE_COUNT, 1, 1))
    jl = LIM.joints[BI["LEFT_KNEE"]]
    q[:, BI["LEFT_KNEE"]] = jl.frame @ euler_to_matrix(np.c_[np.radians(bends), np.zeros(n), np.zeros(n)]) @ jl.frame.T
    pos = forward_kinematics(fit, to_basis(fit, q), np.zeros((n, 3)))
    motion = PoseSolver(fit, limits="thesis").solve_track(pos, np.ones((n, 15), bool))
    rel = fit.rest_frames @ quat_to_matrix(motion.local_quats) @ np.swapaxes(fit.rest_frames, -1, -2)
    got = np.degrees(LIM.angles(BI["LEFT_KNEE"], rel[:, BI["LEFT_KNEE"]]))
    np.testing.assert_allclose(got[:, 0], np.minimum(bends, 110), atol=1e-6)
    np.testing.assert_allclose(got[:, 1:], 0, atol=1e-9)
    assert motion.limit_violations["LEFT_KNEE"]["rx"] == 2
    # The thigh was not disturbed by the knee's clamp.
    thigh = quat_to_matrix(motion.local_quats[:, BI["LEFT_HIP"]])
    np.testing.assert_allclose(thigh, np.broadcast_to(np.eye(3), thigh.shape), atol=1e-6)


def test_pelvis_tilt_is_locked_and_the_torso_takes_it():
    fit = make_fit()
    rng = np.random.default_rng(4)
    quats, root, pos = posed(fit, rng, 50, within_limits=False)
    motion = PoseSolver(fit, limits="thesis", calibrate=False).solve_track(pos, np.ones((50, 15), bool))
    _, world, _ = forward_kinematics(fit, motion.local_quats, motion.root_location, return_world=True)
    up = world[:, BI["PELVIS"]] @ [0, 0, 1.0]
    np.testing.assert_allclose(up, np.tile([0, 0, 1.0], (50, 1)), atol=1e-9)
    # The unlimited TORSO absorbs the pelvis's tilt: the chest is aimed from where the locked pelvis
    # put the TORSO joint to the measured NECK, so the NECK (and all above it) is where it was seen
    # in spite of the lock (aimed along the measured TORSO -> NECK instead, it was off by the tilt).
    # (The pelvis's length channel moves the TORSO joint along the locked pelvis, never off it.)
    solved = forward_kinematics(fit, motion.local_quats, motion.root_location, stretch=motion.stretch)
    chest = pos[:, J.NECK] - solved[:, J.TORSO]
    chest /= np.linalg.norm(chest, axis=-1, keepdims=True)
    np.testing.assert_allclose(world[:, BI["TORSO"]] @ [0, 0, 1.0], chest, atol=1e-6)
    assert np.linalg.norm(solved[:, J.TORSO] - pos[:, J.TORSO], axis=-1).max() > 0.05   # the lock bit


def test_the_root_tilt_can_be_unlocked():
    """``lock_root_tilt=False``: the hip row keeps only its yaw range, so a bowing, tilted pelvis is
    recovered exactly; the table as printed holds the TORSO joint above the hips."""
    fit = make_fit()
    rng = np.random.default_rng(9)
    n = 60
    q = np.tile(np.eye(3), (n, J.BONE_COUNT, 1, 1))
    jl = LIM.joints[BI["PELVIS"]]
    tilt = np.c_[rng.uniform(-40, 40, n), rng.uniform(-80, 80, n), rng.uniform(-20, 20, n)]
    q[:, 0] = jl.frame @ euler_to_matrix(np.radians(tilt), "YXZ") @ jl.frame.T
    pos = forward_kinematics(fit, to_basis(fit, q), np.zeros((n, 3)))
    valid = np.ones((n, 15), bool)
    free = PoseSolver(fit, limits=thesis_limits(lock_root_tilt=False), calibrate=False).solve_track(pos, valid)
    err = np.linalg.norm(forward_kinematics(fit, free.local_quats, free.root_location) - pos, axis=-1)
    assert err.max() < 1e-6 and "PELVIS" not in free.limit_violations
    lim = thesis_limits(lock_root_tilt=False).joints[BI["PELVIS"]]
    assert lim.ranges[0] == FREE and lim.ranges[2] == FREE and lim.ranges[1] == LIM.joints[BI["PELVIS"]].ranges[1]
    locked = PoseSolver(fit, limits="thesis", calibrate=False).solve_track(pos, valid)
    err = np.linalg.norm(forward_kinematics(fit, locked.local_quats, locked.root_location) - pos, axis=-1)
    assert err[:, J.TORSO].mean() > 0.03


def test_calibration_measures_the_table_from_the_subjects_neutral():
    """A tracker whose NECK sits above the shoulders (clavicles drooping 30 degrees on every frame)
    and whose pelvis bone leans 8 degrees: clamping from the T-pose's zero drags the shoulders up;
    measured from the subject's neutral, the same table leaves them where they were seen."""
    fit = make_fit()
    rng = np.random.default_rng(5)
    n = 120
    q = np.tile(np.eye(3), (n, J.BONE_COUNT, 1, 1))
    shrug = np.where(rng.random(n) < 0.7, 0.0, rng.uniform(0, 15, n))   # mostly relaxed, some shrugs
    clav = np.c_[np.zeros(n), rng.uniform(-3, 3, n), -30 + shrug]
    for side, sgn in (("LEFT", 1), ("RIGHT", -1)):
        jl = LIM.joints[BI[f"{side}_CLAVICLE"]]
        q[:, BI[f"{side}_CLAVICLE"]] = jl.frame @ euler_to_matrix(np.radians(clav * [1, sgn, sgn])) @ jl.frame.T
    jl = LIM.joints[BI["PELVIS"]]
    q[:, 0] = jl.frame @ euler_to_matrix(np.radians(np.c_[np.full(n, 8.0), rng.uniform(-60, 60, n), np.zeros(n)]),
                                         "YXZ") @ jl.frame.T
    pos = forward_kinematics(fit, to_basis(fit, q), np.zeros((n, 3)))
    valid = np.ones((n, 15), bool)
    raw = PoseSolver(fit, limits="thesis", calibrate=False).solve_track(pos, valid)
    cal = PoseSolver(fit, limits="thesis").solve_track(pos, valid)
    err_raw = np.linalg.norm(forward_kinematics(fit, raw.local_quats, raw.root_location) - pos, axis=-1)
    err_cal = np.linalg.norm(forward_kinematics(fit, cal.local_quats, cal.root_location) - pos, axis=-1)
    assert err_raw[:, J.L_SHOULDER].mean() > 0.05          # 5 cm and more, on every frame
    assert err_cal.max() < 1e-6
    assert raw.limit_violations["LEFT_CLAVICLE"]["rz"] == n and "LEFT_CLAVICLE" not in cal.limit_violations
    assert np.isclose(cal.limit_neutral["PELVIS"][0], 8.0, atol=0.01)
    assert np.isclose(cal.limit_neutral["LEFT_CLAVICLE"][2], -30.0, atol=0.01)
    # The box is shifted, not widened: a rare shrug past neutral + 20 degrees is still clamped.
    q[:2, BI["LEFT_CLAVICLE"]] = LIM.joints[BI["LEFT_CLAVICLE"]].frame @ euler_to_matrix(
        np.radians([0, 0, -5.0])) @ LIM.joints[BI["LEFT_CLAVICLE"]].frame.T
    pos = forward_kinematics(fit, to_basis(fit, q), np.zeros((n, 3)))
    assert PoseSolver(fit, limits="thesis").solve_track(pos, valid).limit_violations["LEFT_CLAVICLE"]["rz"] == 2


def test_anatomical_preset_is_the_published_ranges_with_the_margin():
    from kinect_mocap.core.limits import (ANATOMICAL_CLAMPED_ROWS, ANATOMICAL_MARGIN_DEG, ANATOMICAL_TABLE,
                                          HINGE_SIDE_DEG, anatomical_limits, make_limits)
    lim = anatomical_limits()
    rows = {jl.table_row for jl in lim.joints.values()}
    assert rows == set(ANATOMICAL_CLAMPED_ROWS)
    # The root, the spine and the ball joints are free: a performer bows, lies down, hangs.
    assert not {BI["PELVIS"], BI["TORSO"], BI["NECK"], BI["LEFT_SHOULDER"], BI["RIGHT_HIP"]} & set(lim.joints)
    knee = lim.joints[BI["LEFT_KNEE"]]
    lo, hi = np.degrees(knee.bounds()[0]), np.degrees(knee.bounds()[1])
    published = ANATOMICAL_TABLE["tibia"][0]
    assert np.isclose(lo[0], published[0] - ANATOMICAL_MARGIN_DEG) and np.isclose(hi[0], published[1] + ANATOMICAL_MARGIN_DEG)
    assert np.isclose(hi[2], HINGE_SIDE_DEG) and knee.ranges[1] == FREE and knee.order == "ZYX"
    # Right side mirrored: side angle negated, flexion kept.
    rk = lim.joints[BI["RIGHT_KNEE"]]
    assert np.allclose(rk.bounds()[0][[0, 2]], [knee.bounds()[0][0], -knee.bounds()[1][2]])
    assert make_limits("off") is None and make_limits(False) is None
    assert set(make_limits(True).joints) == set(lim.joints)
    assert BI["PELVIS"] in make_limits("thesis").joints
    with pytest.raises(ValueError, match="sideways"):
        make_limits("sideways")


def test_anatomical_clavicle_zero_is_the_fitted_skeletons_droop():
    """NiTE's NECK above the shoulder line: the clavicles droop in every pose. Their zero comes from
    the fitted skeleton (half shoulder width / clavicle length), whatever pose the take starts in."""
    from kinect_mocap.core.limits import anatomical_limits
    fit = make_fit()
    length = fit.lengths[BI["LEFT_CLAVICLE"]]
    fit.shoulder_half_width = length * np.cos(np.radians(30.0))
    lim = anatomical_limits(fit)
    assert np.isclose(np.degrees(lim.joints[BI["LEFT_CLAVICLE"]].neutral[2]), -30.0)
    assert np.isclose(np.degrees(lim.joints[BI["RIGHT_CLAVICLE"]].neutral[2]), 30.0)
    # Drooping clavicles pass untouched; a shrug far past the published elevation is clamped.
    n = 3
    q = np.tile(np.eye(3), (n, J.BONE_COUNT, 1, 1))
    jl = LIM.joints[BI["LEFT_CLAVICLE"]]
    for k, rz in enumerate((-30.0, 10.0, 60.0)):
        q[k, BI["LEFT_CLAVICLE"]] = jl.frame @ euler_to_matrix(np.radians([0, 0, rz])) @ jl.frame.T
    pos = forward_kinematics(fit, to_basis(fit, q), np.zeros((n, 3)))
    motion = PoseSolver(fit, limits="anatomical").solve_track(pos, np.ones((n, 15), bool))
    err = np.linalg.norm(forward_kinematics(fit, motion.local_quats, motion.root_location) - pos, axis=-1)
    assert err[:2].max() < 1e-9 and err[2, J.L_SHOULDER] > 0.01
    assert motion.limit_violations["LEFT_CLAVICLE"]["rz"] == 1


def test_clavicle_limit_is_soft_past_its_bound():
    """Past the clavicle's bound an angle bends smoothly toward bound + soft (no kink where a
    trajectory crosses it, so a clamped take gains no jitter there); inside it is untouched."""
    from kinect_mocap.core.limits import CLAVICLE_SOFT_DEG, anatomical_limits
    lim = anatomical_limits(make_fit())
    b = BI["LEFT_CLAVICLE"]
    jl = lim.joints[b]
    assert np.isclose(jl.soft, np.radians(CLAVICLE_SOFT_DEG))
    lo, hi = jl.bounds()
    rz = np.linspace(hi[2] - np.radians(10), hi[2] + np.radians(120), 400)
    q = np.stack([jl.frame @ euler_to_matrix(np.array([0.0, 0.0, a])) @ jl.frame.T for a in rz])
    out = lim.angles(b, lim.clamp(b, q))[:, 2]
    inside = rz <= hi[2]
    np.testing.assert_allclose(out[inside], rz[inside], atol=1e-9)
    assert (np.diff(out) > 0).all() and out.max() < hi[2] + jl.soft
    slope = np.diff(out) / np.diff(rz)
    assert np.abs(np.diff(slope)).max() < 0.05          # C1 through the bound: no kink
    assert out[-1] > hi[2] + 0.9 * jl.soft               # far past: caught at bound + soft
    _, outer_hi = jl.outer_bounds()
    assert np.isclose(outer_hi[2], hi[2] + jl.soft) and np.isclose(outer_hi[0], hi[0])   # rx stays locked
    # The thesis's table clamps hard, as before.
    assert all(j.soft == 0.0 for j in LIM.joints.values())


def test_clavicle_range_holds_the_takes_own_noise():
    """The clavicle's range is widened by CLAVICLE_NOISE_SIGMAS of the angle noise the fitted take
    shows (its length's spread over its length): a noisy but real shoulder is not moved; clean
    motion (no spread) keeps the published range; a garbage take keeps a capped limit."""
    from kinect_mocap.core.limits import (CLAVICLE_MAX_ALLOWANCE_DEG, CLAVICLE_NOISE_SIGMAS, anatomical_limits,
                                          clavicle_noise_allowance)
    fit = make_fit()
    fit.stats = {}
    clean = anatomical_limits(fit).joints[BI["LEFT_CLAVICLE"]]
    length = fit.lengths[BI["LEFT_CLAVICLE"]]
    fit.stats = {"LEFT_CLAVICLE": {"spread_m": 0.01}, "RIGHT_CLAVICLE": {"spread_m": 0.01}}
    noisy = anatomical_limits(fit).joints[BI["LEFT_CLAVICLE"]]
    want = CLAVICLE_NOISE_SIGMAS * np.arctan2(0.01, length)
    assert np.isclose(clavicle_noise_allowance(fit, "LEFT_CLAVICLE"), want)
    for a in (1, 2):
        assert np.isclose(noisy.bounds()[1][a] - clean.bounds()[1][a], want)
        assert np.isclose(clean.bounds()[0][a] - noisy.bounds()[0][a], want)
    fit.stats = {"LEFT_CLAVICLE": {"spread_m": 10.0}}
    assert np.isclose(clavicle_noise_allowance(fit, "LEFT_CLAVICLE"), np.radians(CLAVICLE_MAX_ALLOWANCE_DEG))
    assert clavicle_noise_allowance(fit, "RIGHT_CLAVICLE") == 0.0


def test_a_real_shrug_in_a_noisy_take_is_untouched_and_an_impossible_one_caught():
    """A shrug 50 degrees up from the droop (inside elevation 40 + margin 15) on a take whose
    clavicle length spreads by 1 cm comes out exactly; 95 degrees up (no shoulder does that) is
    pulled back and counted."""
    fit = make_fit()
    length = fit.lengths[BI["LEFT_CLAVICLE"]]
    fit.shoulder_half_width = length * np.cos(np.radians(30.0))
    fit.stats = {"LEFT_CLAVICLE": {"spread_m": 0.01}, "RIGHT_CLAVICLE": {"spread_m": 0.01}}
    n = 2
    q = np.tile(np.eye(3), (n, J.BONE_COUNT, 1, 1))
    jl = LIM.joints[BI["LEFT_CLAVICLE"]]
    for k, rz in enumerate((-30.0 + 50.0, -30.0 + 95.0)):
        q[k, BI["LEFT_CLAVICLE"]] = jl.frame @ euler_to_matrix(np.radians([0, 0, rz])) @ jl.frame.T
    pos = forward_kinematics(fit, to_basis(fit, q), np.zeros((n, 3)))
    motion = PoseSolver(fit, limits="anatomical").solve_track(pos, np.ones((n, 15), bool))
    err = np.linalg.norm(forward_kinematics(fit, motion.local_quats, motion.root_location) - pos, axis=-1)
    assert err[0].max() < 1e-9 and err[1, J.L_SHOULDER] > 0.02
    assert motion.limit_violations["LEFT_CLAVICLE"]["rz"] == 1


def test_limits_cost_no_jitter_after_the_bake_on_a_far_walk_at_twice_the_noise():
    """``walk-left`` at 2x the documented noise, baked: the limited solve's jitter within 2 % of the
    unlimited one's, and its position error no worse. With the bake's segments left short (3 length
    sweeps) the smoothed noise swung the left shoulder round the neck on frames 45-48, the clavicle's
    limit held it there and let go in one frame: +6.3 % jitter."""
    from conftest import shared_path
    from kinect_mocap.validation import __main__ as v
    from kinect_mocap.validation import metrics
    from kinect_mocap.validation.bvh import load_bvh
    from kinect_mocap.validation.limits_tables import scaled_noise
    from kinect_mocap.validation.noise import KinectNoise, apply_noise
    path = shared_path("bvh", "bandai_namco", "dataset-1_walk-left_normal_001.bvh")
    every = v.discover_clips(path.parents[2], None, False)
    truth = v.placed_truth(path, load_bvh(path), 30.0)
    noisy = apply_noise(truth, scaled_noise(KinectNoise(), 2.0), seed=every.index(path))
    stages = v.Stages([])
    baked = stages.filter_track(noisy, stages.default_bake)
    fig = {}
    for preset in ("anatomical", "off"):
        p = stages.solved_positions_mm(stages.process_track(baked, filter_name="none", limits=preset))
        fig[preset] = metrics.summary(metrics.align_to(p, truth.positions_mm), truth.positions_mm, align=False)
    assert fig["anatomical"]["jitter"] <= 1.02 * fig["off"]["jitter"]
    assert fig["anatomical"]["position_mm"] <= 1.02 * fig["off"]["position_mm"]

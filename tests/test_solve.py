"""The solver against forward kinematics: poses are made by FK from random local rotations inside the
thesis's limits, turned into joint positions, solved, and compared with what made them."""
from __future__ import annotations

import numpy as np
import pytest

from kinect_mocap.core import joints as J
from kinect_mocap.core.limits import thesis_limits
from kinect_mocap.core.rotations import (axis_angle_to_matrix, euler_to_matrix, matrix_angle,
                                         matrix_to_quat, quat_angle, quat_to_matrix)
from kinect_mocap.core.skeleton_fit import build_rest_skeleton
from kinect_mocap.core.solve import (BEND_FULL_DEG, STRETCH_BOUNDS, PoseSolver, stretch_limits, apply_transform, estimate_floor,
                                     floor_transform, forward_kinematics)

LENGTHS = dict(PELVIS=0.21, TORSO=0.29, NECK=0.22, LEFT_CLAVICLE=0.17, RIGHT_CLAVICLE=0.17,
               LEFT_SHOULDER=0.29, RIGHT_SHOULDER=0.29, LEFT_ELBOW=0.26, RIGHT_ELBOW=0.26,
               LEFT_HIP=0.43, RIGHT_HIP=0.43, LEFT_KNEE=0.42, RIGHT_KNEE=0.42)
LIMITS = thesis_limits()
B = J.BONE_COUNT
BI = J.BONE_INDEX


def make_fit():
    return build_rest_skeleton(LENGTHS, 0.1, 0.07)


def _swing(rng, n, rest_dir, max_deg):
    """Rotations about axes perpendicular to ``rest_dir``: zero twist, as the solver's minimal one."""
    a = rng.normal(size=(n, 3))
    a -= np.outer(a @ rest_dir, rest_dir)
    return axis_angle_to_matrix(a, np.radians(rng.uniform(0, max_deg, n)))


def _asf(bone, angles_deg):
    lim = LIMITS.joints[BI[bone]]
    return lim.frame @ euler_to_matrix(np.radians(angles_deg), lim.order) @ lim.frame.T


def _side_pair(rng, n, name, lo, hi):
    """Left angles uniform in [lo, hi] (the left table's sub-range); right: its own left-range sample
    mirrored (rx, -ry, -rz), so both sides are inside their limits."""
    out = {}
    for side in ("LEFT", "RIGHT"):
        a = rng.uniform(lo, hi, (n, 3))
        if side == "RIGHT":
            a[:, 1:] *= -1
        out[f"{side}_{name}"] = _asf(f"{side}_{name}", a)
    return out


def random_pose(rng, n, within_limits=True):
    """Parent-relative armature-space rotations Q (n, B, 3, 3) the solver can recover exactly:
    limbs bent enough to define their hinge plane, swing-only NECK, symmetric clavicles."""
    q = np.tile(np.eye(3), (n, B, 1, 1))
    if within_limits:
        q[:, BI["PELVIS"]] = _asf("PELVIS", np.c_[np.zeros(n), rng.uniform(-80, 80, n), np.zeros(n)])
    else:
        q[:, BI["PELVIS"]] = axis_angle_to_matrix(rng.normal(size=(n, 3)), rng.uniform(0, np.pi, n))
    q[:, BI["TORSO"]] = axis_angle_to_matrix(rng.normal(size=(n, 3)), np.radians(rng.uniform(0, 40, n)))
    q[:, BI["NECK"]] = _swing(rng, n, J.UP, 30)
    clav = np.c_[np.zeros(n), rng.uniform(-15, 10, n), rng.uniform(0, 18, n)]
    q[:, BI["LEFT_CLAVICLE"]] = _asf("LEFT_CLAVICLE", clav)
    q[:, BI["RIGHT_CLAVICLE"]] = _asf("RIGHT_CLAVICLE", clav * [1, -1, -1])
    for k, v in _side_pair(rng, n, "SHOULDER", [-80, -80, -80], [55, 80, 80]).items():
        q[:, BI[k]] = v
    for k, v in _side_pair(rng, n, "HIP", [-110, -45, -45], [15, 45, 50]).items():
        q[:, BI[k]] = v
    for side in ("LEFT", "RIGHT"):
        q[:, BI[f"{side}_ELBOW"]] = _asf(f"{side}_ELBOW", np.c_[rng.uniform(BEND_FULL_DEG + 5, 150, n),
                                                               np.zeros(n), np.zeros(n)])
        q[:, BI[f"{side}_KNEE"]] = _asf(f"{side}_KNEE", np.c_[rng.uniform(BEND_FULL_DEG + 5, 105, n),
                                                             np.zeros(n), np.zeros(n)])
    return q


def to_basis(fit, q):
    r = fit.rest_frames
    return matrix_to_quat(np.swapaxes(r, -1, -2)[None] @ q @ r[None])


def posed(fit, rng, n, within_limits=True):
    q = random_pose(rng, n, within_limits)
    quats = to_basis(fit, q)
    root = rng.uniform([-0.5, -0.3, -0.5], [0.5, 0.2, 0.5], (n, 3))
    return quats, root, forward_kinematics(fit, quats, root)


def test_fk_rest_pose_is_the_fit():
    fit = make_fit()
    q = np.zeros((1, B, 4))
    q[..., 0] = 1
    pos = forward_kinematics(fit, q, np.zeros((1, 3)))
    np.testing.assert_allclose(pos[0], fit.joint_rest_positions(), atol=1e-12)


def test_fk_root_location_is_in_the_pelvis_rest_axes():
    fit = make_fit()
    q = np.zeros((1, B, 4))
    q[..., 0] = 1
    # PELVIS rest axes: X = +X, Y = +Z (up), Z = -Y (forward): location (1, 2, 3) moves by (1, -3, 2).
    pos = forward_kinematics(fit, q, np.array([[1.0, 2.0, 3.0]]))
    np.testing.assert_allclose(pos[0] - fit.joint_rest_positions(), np.tile([1.0, -3.0, 2.0], (15, 1)),
                               atol=1e-12)


@pytest.mark.parametrize("limits", ["anatomical", "thesis", False])
def test_known_rotations_recovered(limits):
    rng = np.random.default_rng({"anatomical": 1, "thesis": 3}.get(limits, 2))
    fit = make_fit()
    quats, root, pos = posed(fit, rng, 400, within_limits=bool(limits))
    # calibrate=False: the table as printed, measured from the T-pose (the poses are inside it).
    motion = PoseSolver(fit, limits=limits, calibrate=False).solve_track(pos, np.ones(pos.shape[:2], bool))
    err = np.degrees(quat_angle(motion.local_quats, quats))
    assert err.max() < 0.5, [(J.BONES[b].name, round(err[:, b].max(), 2)) for b in range(B) if err[:, b].max() >= 0.5]
    np.testing.assert_allclose(motion.root_location, root, atol=1e-9)
    np.testing.assert_allclose(forward_kinematics(fit, motion.local_quats, motion.root_location), pos,
                               atol=1e-6)
    assert motion.solved[:, [BI[n] for n in ("PELVIS", "LEFT_ELBOW", "RIGHT_KNEE")]].all()
    if limits:
        assert motion.limit_violations == {}


def test_live_path_matches_the_track_path():
    rng = np.random.default_rng(3)
    fit = make_fit()
    _, _, pos = posed(fit, rng, 30)
    valid = rng.random(pos.shape[:2]) > 0.15
    track = PoseSolver(fit).solve_track(pos, valid)
    live = PoseSolver(fit)
    live.calibrate_from(pos, valid)        # the same neutral the track path measured
    for f in range(len(pos)):
        q, loc = live.solve_frame(pos[f], valid[f])
        np.testing.assert_allclose(q, track.local_quats[f], atol=1e-12)
        np.testing.assert_allclose(loc, track.root_location[f], atol=1e-12)


def _arm_sweep(fit, bends_deg, upper=(0.0, 30.0, -60.0)):
    """The left elbow straightening and bending again under a fixed, twisted upper arm:
    (joint positions, the upper arm's true armature-space rotation)."""
    n = len(bends_deg)
    q = np.tile(np.eye(3), (n, B, 1, 1))
    q[:, BI["LEFT_SHOULDER"]] = _asf("LEFT_SHOULDER", np.tile(upper, (n, 1)))
    q[:, BI["LEFT_ELBOW"]] = _asf("LEFT_ELBOW", np.c_[bends_deg, np.zeros(n), np.zeros(n)])
    pos, world, _ = forward_kinematics(fit, to_basis(fit, q), np.zeros((n, 3)), return_world=True)
    return pos, world[:, BI["LEFT_SHOULDER"]]


def test_twist_stable_through_a_straightening_arm():
    fit = make_fit()
    bends = np.concatenate([np.linspace(90, 0, 91), np.linspace(0, 90, 91)])
    rng = np.random.default_rng(4)
    pos, truth = _arm_sweep(fit, bends)
    pos += rng.normal(scale=0.002, size=pos.shape)   # 2 mm of sensor noise on every joint
    motion = PoseSolver(fit).solve_track(pos, np.ones(pos.shape[:2], bool))
    _, world, _ = forward_kinematics(fit, motion.local_quats, motion.root_location, return_world=True)
    upper = world[:, BI["LEFT_SHOULDER"]]
    step = np.degrees(matrix_angle(upper[1:], upper[:-1]))
    # A 1-degree step of the elbow never swings or spins the upper arm by more than noise does,
    # and never flips it; straight, the arm keeps the twist it had when last bent.
    assert step.max() < 8.0, step.max()
    err = np.degrees(matrix_angle(upper, truth))
    assert err.max() < 8.0, err.max()
    assert np.isfinite(motion.local_quats).all()


def test_straight_from_the_start_then_bending_has_no_jump():
    fit = make_fit()
    bends = np.concatenate([np.zeros(20), np.linspace(0, 90, 91)])
    pos, truth = _arm_sweep(fit, bends, upper=(-40.0, 70.0, 20.0))
    motion = PoseSolver(fit).solve_track(pos, np.ones(pos.shape[:2], bool))
    _, world, _ = forward_kinematics(fit, motion.local_quats, motion.root_location, return_world=True)
    upper = world[:, BI["LEFT_SHOULDER"]]
    step = np.degrees(matrix_angle(upper[1:], upper[:-1]))
    # Straight, the twist is the minimal one; it turns to the hinge plane over the blend band only.
    assert step.max() < 15.0, step.max()
    bent = bends > BEND_FULL_DEG
    assert np.degrees(matrix_angle(upper[bent], truth[bent])).max() < 1e-4


def test_bent_arm_twist_follows_the_hinge_plane():
    fit = make_fit()
    pos, _ = _arm_sweep(fit, np.full(5, 60.0))
    motion = PoseSolver(fit).solve_track(pos, np.ones(pos.shape[:2], bool))
    got = quat_to_matrix(motion.local_quats[:, BI["LEFT_SHOULDER"]])
    want = quat_to_matrix(to_basis(fit, np.tile(_asf("LEFT_SHOULDER", (0.0, 30.0, -60.0)), (5, B, 1, 1))))
    assert np.degrees(matrix_angle(got, want[:, BI["LEFT_SHOULDER"]])).max() < 1e-4


def _assert_finite(motion):
    assert np.isfinite(motion.local_quats).all()
    assert np.isfinite(motion.root_location).all()
    np.testing.assert_allclose(np.linalg.norm(motion.local_quats, axis=-1), 1.0, atol=1e-9)


def test_degenerate_inputs_hold_the_last_good_pose():
    rng = np.random.default_rng(5)
    fit = make_fit()
    _, _, pos = posed(fit, rng, 8)
    valid = np.ones(pos.shape[:2], bool)
    pos[2] = np.nan                                   # lost tracking: all NaN
    valid[3, J.L_ELBOW] = False                       # one missing joint
    pos[4, J.L_HAND] = pos[4, J.L_ELBOW]              # coincident joints
    pos[5, J.R_HAND] = 2 * pos[5, J.R_ELBOW] - pos[5, J.R_SHOULDER]  # exactly straight arm
    pos[6, J.L_HIP] = pos[6, J.R_HIP]                 # hips collapsed onto each other
    pos[7, J.TORSO] = np.inf
    motion = PoseSolver(fit).solve_track(pos, valid)
    _assert_finite(motion)
    q = motion.local_quats
    held = quat_angle(q[2], q[1])
    assert held.max() < 1e-9 and not motion.solved[2].any()
    np.testing.assert_allclose(motion.root_location[2], motion.root_location[1])
    for b in ("LEFT_SHOULDER", "LEFT_ELBOW"):
        assert not motion.solved[3, BI[b]]
        assert quat_angle(q[3, BI[b]], q[2, BI[b]]) < 1e-9
    assert motion.solved[3, BI["RIGHT_ELBOW"]]
    assert not motion.solved[4, BI["LEFT_ELBOW"]]
    assert motion.solved[5, BI["RIGHT_ELBOW"]] and motion.solved[5, BI["RIGHT_SHOULDER"]]
    assert not motion.solved[6, BI["PELVIS"]]
    assert not motion.solved[7, BI["PELVIS"]] and not motion.solved[7, BI["TORSO"]]


def test_an_elbow_or_knee_not_seen_yet_is_solved_through_by_ik():
    """A take that starts with an elbow and a knee missing: until they are first seen, two-bone IK
    from the solved shoulder / hip to the seen hand / foot stands in for them, so the hand and foot
    are where they were measured (holding the rest pose held a T-pose arm); once seen, a missing
    joint holds its bones again (see test_degenerate_inputs_hold_the_last_good_pose)."""
    rng = np.random.default_rng(12)
    fit = make_fit()
    _, _, pos = posed(fit, rng, 30)
    valid = np.ones(pos.shape[:2], bool)
    valid[:6, J.L_ELBOW] = False
    valid[:4, J.R_KNEE] = False
    valid[12, J.L_ELBOW] = False
    motion = PoseSolver(fit, limits=False, calibrate=False).solve_track(pos, valid)
    got = forward_kinematics(fit, motion.local_quats, motion.root_location)
    np.testing.assert_allclose(got[:6, J.L_HAND], pos[:6, J.L_HAND], atol=1e-6)
    np.testing.assert_allclose(got[:4, J.R_FOOT], pos[:4, J.R_FOOT], atol=1e-6)
    assert motion.solved[:6, BI["LEFT_SHOULDER"]].all() and motion.solved[:6, BI["LEFT_ELBOW"]].all()
    # The stand-in elbow bends downward from the shoulder-hand line, as hanging elbows do.
    chord = pos[:6, J.L_HAND] - pos[:6, J.L_SHOULDER]
    off = got[:6, J.L_ELBOW] - pos[:6, J.L_SHOULDER]
    off -= chord * (np.sum(off * chord, -1) / np.sum(chord * chord, -1))[:, None]
    _, world, _ = forward_kinematics(fit, motion.local_quats, motion.root_location, return_world=True)
    assert (np.einsum("fij,j,fi->f", world[:6, BI["TORSO"]], J.DOWN, off) > 0).all()
    assert not motion.solved[12, BI["LEFT_SHOULDER"]]      # seen before: held, not guessed
    np.testing.assert_allclose(got[6:12], forward_kinematics(
        fit, *(lambda m: (m.local_quats, m.root_location))(
            PoseSolver(fit, limits=False, calibrate=False).solve_track(pos, np.ones_like(valid))))[6:12],
        atol=1e-9)


def test_nothing_ever_seen_gives_the_rest_pose():
    fit = make_fit()
    pos = np.full((4, 15, 3), np.nan)
    motion = PoseSolver(fit).solve_track(pos, np.zeros((4, 15), bool))
    _assert_finite(motion)
    np.testing.assert_allclose(motion.local_quats[..., 0], 1.0)
    np.testing.assert_allclose(motion.root_location, 0.0)
    live = PoseSolver(fit)
    q, loc = live.solve_frame(pos[0], np.zeros(15, bool))
    assert np.isfinite(q).all() and np.isfinite(loc).all()


def test_random_garbage_never_produces_nan():
    rng = np.random.default_rng(6)
    fit = make_fit()
    pos = rng.normal(size=(300, 15, 3))
    pos[rng.random(pos.shape[:2]) < 0.1] = 0.0       # clusters of coincident joints at the origin
    valid = rng.random(pos.shape[:2]) > 0.2
    for limits in (True, False):
        _assert_finite(PoseSolver(fit, limits=limits).solve_track(pos, valid))


def test_noise_is_not_amplified_down_the_chains():
    """Each bone is aimed from its solved head, so a joint keeps its own sideways noise and not the
    sum of every segment's above it (aimed from the measured heads, the hands had 1.5x the noise)."""
    rng = np.random.default_rng(11)
    fit = make_fit()
    _, _, pos = posed(fit, rng, 400, within_limits=False)
    noisy = pos + rng.normal(scale=0.015, size=pos.shape)
    motion = PoseSolver(fit, limits=False, calibrate=False).solve_track(noisy, np.ones(pos.shape[:2], bool))
    err = np.linalg.norm(forward_kinematics(fit, motion.local_quats, motion.root_location) - pos, axis=-1)
    raw = np.linalg.norm(noisy - pos, axis=-1).mean()
    for chain_end in (J.L_HAND, J.R_HAND, J.L_FOOT, J.R_FOOT, J.HEAD):
        assert err[:, chain_end].mean() < 1.15 * raw, (J.JOINTS[chain_end], err[:, chain_end].mean(), raw)


@pytest.mark.parametrize("stretch", [False, True])
@pytest.mark.parametrize("limits", [True, False])
def test_a_glitched_neck_does_not_carry_the_arms_with_it(limits, stretch):
    """A 300 mm NECK glitch: far from the shoulders' mid-point, so the chest is aimed at that
    instead, and the arms are aimed from the solved shoulders at the measured elbows and hands:
    the arms barely move (before, every joint above the chest moved with the NECK, 130-340 mm; with
    the chest still swinging at the NECK, the hands moved 60-200 mm). With the length channels the
    glitched frames do not count as a TORSO length change; the clavicles' channels see the chest
    turned by the glitch, and their band gains spread that over the neighbouring frames by a few
    millimetres (a take this clean has no noise to hide it)."""
    rng = np.random.default_rng(7)
    fit = make_fit()
    _, _, pos = posed(fit, rng, 40)
    valid = np.ones(pos.shape[:2], bool)
    clean = PoseSolver(fit, limits=limits, calibrate=False, stretch=stretch).solve_track(pos, valid)
    base = forward_kinematics(fit, clean.local_quats, clean.root_location, stretch=clean.stretch)
    for glitch in ([0.3, 0, 0], [0, -0.3, 0], [0, 0, 0.3], [0.2, 0.2, 0.1]):
        bad = pos.copy()
        bad[20:23, J.NECK] += glitch
        m = PoseSolver(fit, limits=limits, calibrate=False, stretch=stretch).solve_track(bad, valid)
        moved = np.linalg.norm(forward_kinematics(fit, m.local_quats, m.root_location, stretch=m.stretch) - base,
                               axis=-1)
        arms = [J.L_SHOULDER, J.R_SHOULDER, J.L_ELBOW, J.R_ELBOW, J.L_HAND, J.R_HAND]
        assert moved[20:23, arms].max() < 0.1 * np.linalg.norm(glitch), glitch
        legs = [J.TORSO, J.L_HIP, J.R_HIP, J.L_KNEE, J.R_KNEE, J.L_FOOT, J.R_FOOT]
        assert moved[:, legs].max() < 1e-9                     # below the chest nothing moves
        # and the other frames are untouched
        assert moved[np.r_[0:20, 23:40]].max() < (5e-3 if stretch else 1e-6)


def test_quaternions_are_sign_continuous():
    fit = make_fit()
    n = 200
    q = np.tile(np.eye(3), (n, B, 1, 1))
    yaw = np.linspace(-85, 85, n)
    q[:, 0] = _asf("PELVIS", np.c_[np.zeros(n), yaw, np.zeros(n)])
    pos = forward_kinematics(fit, to_basis(fit, q), np.zeros((n, 3)))
    motion = PoseSolver(fit).solve_track(pos, np.ones((n, 15), bool))
    d = np.sum(motion.local_quats[1:] * motion.local_quats[:-1], axis=-1)
    assert (d > 0).all()


# -- the floor ---------------------------------------------------------------------------------

def _camera(pitch_deg, roll_deg, height):
    """World (floor frame) -> sensor Blender-space: a camera at ``height`` looking along +Y, tilted."""
    r = axis_angle_to_matrix([1.0, 0, 0], np.radians(-pitch_deg)) @ axis_angle_to_matrix(
        [0, 1.0, 0], np.radians(roll_deg))
    cam = np.array([0.3, -3.0, height])
    return lambda x: (np.asarray(x) - cam) @ r, r, cam   # rows: r^T (x - cam)


def _walk(fit, n=240):
    """The performer walking a loop over the floor, in the floor frame (truth)."""
    t = np.linspace(0, 2 * np.pi, n)
    rng = np.random.default_rng(7)
    q = random_pose(rng, n)
    q[:, BI["PELVIS"]] = _asf("PELVIS", np.c_[np.zeros(n), np.zeros(n), np.zeros(n)])
    for side, phase in (("LEFT", 0.0), ("RIGHT", np.pi)):
        swing = 25 * np.sin(3 * t + phase)
        q[:, BI[f"{side}_HIP"]] = _asf(f"{side}_HIP", np.c_[swing, np.zeros(n), np.zeros(n)])
        q[:, BI[f"{side}_KNEE"]] = _asf(f"{side}_KNEE", np.c_[np.maximum(0, 30 * np.sin(3 * t + phase)),
                                                             np.zeros(n), np.zeros(n)])
    root_world = np.c_[1.2 * np.cos(t), 1.0 * np.sin(t), np.zeros(n)]
    # Lift the pelvis so the lower foot joint sits at its rest height (feet on the floor).
    pos = forward_kinematics(fit, to_basis(fit, q), np.zeros((n, 3)))
    low = np.minimum(pos[:, J.L_FOOT, 2], pos[:, J.R_FOOT, 2])
    root_world[:, 2] = fit.foot_joint_height - low
    loc = root_world @ fit.rest_frames[0]     # armature -> PELVIS rest axes
    return forward_kinematics(fit, to_basis(fit, q), loc)


def test_floor_plane_gives_real_metres_under_a_tilted_camera():
    fit = make_fit()
    world = _walk(fit)
    to_sensor, r, cam = _camera(pitch_deg=14.0, roll_deg=4.0, height=1.1)
    sensor = to_sensor(world)
    n = len(world)
    normal = np.tile(np.array([0, 0, 1.0]) @ r, (n, 1))
    point = np.tile(to_sensor(np.array([0.5, 1.0, 0.0])), (n, 1))
    normal[::7] = np.nan                                 # frames without a plane
    normal[3] = [0.2, 0.1, 0.97]                        # one bad frame, ignored by the robust normal
    est = estimate_floor(sensor, np.ones((n, 15), bool), point, normal)
    assert est.method == "floor plane"
    assert abs(est.camera_height - 1.1) < 1e-9 and abs(est.tilt_deg - np.degrees(np.arccos(r[2, 2]))) < 1e-6
    motion = PoseSolver(fit, floor=est.matrix).solve_track(sensor, np.ones((n, 15), bool))
    truth_pelvis = J.pelvis_point(world)
    np.testing.assert_allclose(motion.armature_space_pelvis[:, 2], truth_pelvis[:, 2], atol=1e-9)
    # Horizontal distances are real metres too (a rigid map: no rescaling).
    d_true = np.linalg.norm(np.diff(truth_pelvis, axis=0), axis=-1)
    d_got = np.linalg.norm(np.diff(motion.armature_space_pelvis, axis=0), axis=-1)
    np.testing.assert_allclose(d_got, d_true, atol=1e-9)
    feet = apply_transform(est.matrix, sensor[:, [J.L_FOOT, J.R_FOOT]])
    assert abs(feet[..., 2].min() - fit.foot_joint_height) < 1e-6


def test_floor_from_the_feet_alone():
    fit = make_fit()
    world = _walk(fit)
    to_sensor, r, cam = _camera(pitch_deg=12.0, roll_deg=-3.0, height=0.9)
    sensor = to_sensor(world)
    rng = np.random.default_rng(8)
    sensor += rng.normal(scale=0.005, size=sensor.shape)   # 5 mm of noise
    valid = np.ones(sensor.shape[:2], bool)
    est = estimate_floor(sensor, valid, foot_joint_height=fit.foot_joint_height)
    assert est.method == "feet plane"
    assert abs(est.tilt_deg - np.degrees(np.arccos(r[2, 2]))) < 1.0
    levelled = apply_transform(est.matrix, sensor)
    pelvis_z = J.pelvis_point(levelled)[:, 2]
    assert np.abs(pelvis_z - J.pelvis_point(world)[:, 2]).mean() < 0.02
    # Without the foot joint's height given, it is taken in proportion to the leg.
    est2 = estimate_floor(sensor, valid)
    assert abs(est2.camera_height - 0.9) < 0.03
    # No usable feet: a level camera from the pelvis, still finite and sensible.
    valid[:, [J.L_FOOT, J.R_FOOT]] = False
    est3 = estimate_floor(sensor, valid)
    assert est3.method == "pelvis" and abs(est3.camera_height - 0.9) < 0.25
    assert np.isfinite(floor_transform(np.full((3, 15, 3), np.nan), np.zeros((3, 15), bool))).all()


@pytest.mark.blender
def test_forward_kinematics_is_what_blender_poses(blender):
    """Our conventions (rest frames, basis = R^T D_p^T D R, root location in the PELVIS's axes) checked
    against real Blender: an armature built from the fit, posed with the solver's output."""
    bpy = blender
    from mathutils import Quaternion, Vector
    fit = make_fit()
    rng = np.random.default_rng(9)
    quats, root, pos = posed(fit, rng, 3, within_limits=False)
    arm = bpy.data.armatures.new("capture")
    obj = bpy.data.objects.new("capture", arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    for i, name in enumerate(fit.bone_names):
        eb = arm.edit_bones.new(name)
        eb.head, eb.tail = Vector(fit.rest_heads[i]), Vector(fit.rest_tails[i])
        eb.align_roll(Vector(fit.rest_frames[i][:, 2]))
    for i, name in enumerate(fit.bone_names):
        if fit.parents[i] >= 0:
            arm.edit_bones[name].parent = arm.edit_bones[fit.bone_names[fit.parents[i]]]
    bpy.ops.object.mode_set(mode="OBJECT")
    for i, name in enumerate(fit.bone_names):
        np.testing.assert_allclose(np.array(arm.bones[name].matrix_local)[:3, :3], fit.rest_frames[i], atol=1e-6)
    motion = PoseSolver(fit, limits=False).solve_track(pos, np.ones(pos.shape[:2], bool))
    for f in range(len(pos)):
        for i, name in enumerate(fit.bone_names):
            pb = obj.pose.bones[name]
            pb.rotation_mode = "QUATERNION"
            pb.rotation_quaternion = Quaternion(motion.local_quats[f, i])
        obj.pose.bones["PELVIS"].location = Vector(motion.root_location[f])
        bpy.context.view_layer.update()
        heads = np.array([obj.pose.bones[J.BONES[b].name].head for b in range(B)])
        joint_heads = heads[[BI[n] for n in J.JOINTS]]
        np.testing.assert_allclose(joint_heads, pos[f], atol=1e-5)


@pytest.mark.parametrize("limits", ["anatomical", "off", "thesis"])
def test_a_nearly_straight_limb_reaches_its_far_joint(limits):
    """An arm bent 8 degrees sideways (out of the plane its carried twist gives the elbow hinge) and
    a leg bent 6 degrees: the side angle takes what the hinge cannot, so the hand and foot are where
    they were measured; the thesis's one-DOF hinge misses them."""
    fit = make_fit()
    n = 20
    q = np.tile(np.eye(3), (n, B, 1, 1))
    lim = LIMITS.joints[BI["LEFT_ELBOW"]]
    side = np.radians(np.linspace(-8, 8, n))
    for bone, axis in (("LEFT_ELBOW", 2), ("RIGHT_KNEE", 2)):
        ang = np.zeros((n, 3))
        ang[:, axis] = side if bone.endswith("ELBOW") else 0.75 * side
        jl = LIMITS.joints[BI[bone]]
        q[:, BI[bone]] = jl.frame @ euler_to_matrix(ang, "XYZ") @ jl.frame.T
    pos = forward_kinematics(fit, to_basis(fit, q), np.zeros((n, 3)))
    motion = PoseSolver(fit, limits=limits).solve_track(pos, np.ones(pos.shape[:2], bool))
    err = np.linalg.norm(forward_kinematics(fit, motion.local_quats, motion.root_location) - pos, axis=-1)
    ends = err[:, [J.L_HAND, J.R_FOOT]]
    if limits == "thesis":
        assert ends.max() > 0.02
    else:
        assert ends.max() < 1e-6, ends.max()
    assert lim.table_row == "radius"


class _MessageRecorder:
    """A pipeline progress sink that keeps its messages."""

    def __init__(self):
        self.messages = []

    def __call__(self, stage, fraction):
        pass

    def message(self, text):
        self.messages.append(text)


def test_joints_a_sensor_cannot_produce_are_unseen_and_counted():
    from kinect_mocap.core import pipeline
    from kinect_mocap.core.joints import blender_to_nite
    from kinect_mocap.core.track import JointTrack
    fit = make_fit()
    rng = np.random.default_rng(12)
    _, _, pos = posed(fit, rng, 60)
    mm = blender_to_nite(pos + np.array([0.0, 2.5, 0.0]))
    conf = np.ones(mm.shape[:2])
    bad = mm.copy()
    bad[5:8, J.L_HAND, 2] = 0.0          # at the sensor
    bad[9, J.HEAD, 2] = -300.0           # behind it
    bad[10, J.R_KNEE, 2] = 8001.0        # beyond 8 m
    bad[11, J.TORSO, 0] = np.inf
    t = np.arange(60) / 30.0
    progress = _MessageRecorder()
    messages = progress.messages
    track = JointTrack(t, np.arange(60), bad, conf, source="bad.csv")
    processed = pipeline.process_track(track, filter_name="none", progress=progress)
    assert processed.unseen_joints == 6 and messages == [
        "6 joint samples in 6 frames treated as unseen (at or behind the sensor, beyond 8 m, or NaN)"]
    assert np.isfinite(processed.motion.local_quats).all() and np.isfinite(processed.motion.root_location).all()
    hopeless = JointTrack(t, np.arange(60), np.where(np.isfinite(mm), -mm, mm) * (1, 1, 1), conf, source="behind.csv")
    with pytest.raises(pipeline.PipelineInputError, match=r"behind\.csv: no joint was ever tracked \(every joint"):
        pipeline.process_track(hopeless)


def test_nan_joints_reported_as_seen_in_a_take_are_counted_too():
    """Take.to_track makes a NaN (or beyond 100 m) joint with confidence > 0 unseen; the bake's count of
    impossible joints must still include it (before, only z <= 0 and 8-100 m were counted)."""
    from kinect_mocap.core import pipeline
    from kinect_mocap.core import take as T
    from kinect_mocap.core.joints import blender_to_nite
    from kinect_mocap.core.track import JointTrack
    fit = make_fit()
    _, _, pos = posed(fit, np.random.default_rng(13), 40)
    mm = blender_to_nite(pos + np.array([0.0, 2.5, 0.0]))
    take = T.take_from_track(JointTrack(np.arange(40) / 30.0, np.arange(40), mm, np.ones(mm.shape[:2]),
                                        source="nan.kmt"))
    take.frames[3].users[0].positions_mm[J.HEAD] = np.nan            # NaN, confidence still 1
    take.frames[4].users[0].positions_mm[J.L_HAND, 2] = 2e5          # 200 m
    take.frames[5].users[0].positions_mm[J.R_KNEE, 2] = -10.0        # behind the sensor
    progress = _MessageRecorder()
    messages = progress.messages
    processed = pipeline.process_track(take.to_track(), filter_name="none", progress=progress)
    assert processed.unseen_joints == 3 and messages == [
        "3 joint samples in 3 frames treated as unseen (at or behind the sensor, beyond 8 m, or NaN)"]
    for f in take.frames:
        f.users[0].positions_mm[:] = np.nan
    with pytest.raises(pipeline.PipelineInputError, match=r"no joint was ever tracked \(every joint"):
        pipeline.process_track(take.to_track())


# -- length channels (solve.STRETCH_BOUNDS) ------------------------------------------------------

def _stretched(fit, rng, n, amp):
    """A clean take whose TORSO, NECK, HEAD and shoulders move along their parents by smooth length
    changes of up to ``amp`` times their bound (a bending lower back, a shrug): (rotations, root,
    stretch (F, B), joint positions). The hips keep theirs at 0 (see the side-bend test)."""
    quats, root, _ = posed(fit, rng, n)
    t = np.arange(n) / n
    stretch = np.zeros((n, B))
    bound = stretch_limits(fit)
    for name in STRETCH_BOUNDS:
        if not name.endswith("_HIP"):
            b = BI[name]
            stretch[:, b] = amp * bound[b] * np.sin(2 * np.pi * rng.uniform(1, 3) * t + rng.uniform(0, 2 * np.pi))
    return quats, root, stretch, forward_kinematics(fit, quats, root, stretch=stretch)


@pytest.mark.parametrize("limits", ["anatomical", "off"])
def test_a_clean_take_whose_lengths_change_is_reproduced(limits):
    """The spine and collar lengths of a real body change; rigid bones cannot reach every joint
    (here 60 % of each channel's bound: centimetres off), the length channels reach all of them
    exactly."""
    rng = np.random.default_rng(21)
    fit = make_fit()
    quats, root, stretch, pos = _stretched(fit, rng, 300, 0.6)
    valid = np.ones(pos.shape[:2], bool)
    m = PoseSolver(fit, limits=limits, calibrate=False).solve_track(pos, valid)
    got = forward_kinematics(fit, m.local_quats, m.root_location, stretch=m.stretch)
    # Exact but for the micrometres of a band below the noise floor (solve.NOISE_FLOOR_M) at the ends.
    assert np.abs(got - pos).max() < 2e-5
    np.testing.assert_allclose(m.stretch, stretch, atol=2e-5)
    assert all(min(g) > 0.95 for n, g in m.stretch_gain.items() if not n.endswith("_HIP")), m.stretch_gain
    rigid = PoseSolver(fit, limits=limits, calibrate=False, stretch=False).solve_track(pos, valid)
    assert rigid.stretch is None
    off = np.linalg.norm(forward_kinematics(fit, rigid.local_quats, rigid.root_location) - pos, axis=-1)
    assert off.max() > 0.01


def test_length_channels_stay_within_their_bounds():
    """Length changes twice the anatomical bound (a glitched or mislabelled joint, not a body)
    are cut at the bound, on both sides; below it the hips-to-TORSO length (the first one, whose
    head is measured) is kept as it is."""
    rng = np.random.default_rng(22)
    fit = make_fit()
    _, _, stretch, pos = _stretched(fit, rng, 300, 2.0)
    m = PoseSolver(fit, limits="off", calibrate=False).solve_track(pos, np.ones(pos.shape[:2], bool))
    limits = stretch_limits(fit)
    for name, frac in STRETCH_BOUNDS.items():
        b = BI[name]
        bound = limits[b]
        assert bound == pytest.approx(frac * np.linalg.norm(fit.rest_heads[b] - fit.rest_heads[fit.parents[b]]))
        assert np.abs(m.stretch[:, b]).max() <= bound + 1e-12, name
        if name == "TORSO":
            over = np.abs(stretch[:, b]) > bound
            np.testing.assert_allclose(np.abs(m.stretch[over, b]), bound, atol=1e-9)
            within = np.abs(stretch[:, b]) < 0.9 * bound
            np.testing.assert_allclose(m.stretch[within, b], stretch[within, b], atol=2e-5)


def test_a_noisy_rigid_take_gets_no_length_change_back():
    """Noise along a bone is what rigid bones remove; a noisy take of a rigid body must not get it
    back through the length channels (its rigid limbs tell its noise), so the joints are no worse
    than the rigid solve's."""
    from kinect_mocap.core.skeleton_fit import fit_skeleton
    rng = np.random.default_rng(23)
    quats, root, pos = posed(make_fit(), rng, 400)
    noisy = pos + rng.normal(0, 0.012, pos.shape)
    valid = np.ones(pos.shape[:2], bool)
    fit = fit_skeleton(noisy, valid)     # lengths from the noisy take, as the pipeline fits them
    m = PoseSolver(fit, limits="off", calibrate=False).solve_track(noisy, valid)
    rigid = PoseSolver(fit, limits="off", calibrate=False, stretch=False).solve_track(noisy, valid)
    assert np.abs(m.stretch).max() < 0.002, np.abs(m.stretch).max(axis=0)
    err = np.linalg.norm(forward_kinematics(fit, m.local_quats, m.root_location, stretch=m.stretch) - pos, axis=-1)
    err_rigid = np.linalg.norm(forward_kinematics(fit, rigid.local_quats, rigid.root_location) - pos, axis=-1)
    assert err.mean() <= 1.01 * err_rigid.mean()


def test_the_live_path_keeps_rigid_bones():
    rng = np.random.default_rng(24)
    fit = make_fit()
    _, _, _, pos = _stretched(fit, rng, 20, 0.6)
    live = PoseSolver(fit, limits="off", calibrate=False)
    q, loc = live.solve_frame(pos[0], np.ones(15, bool))
    rigid = PoseSolver(fit, limits="off", calibrate=False, stretch=False).solve_track(pos[:1], np.ones((1, 15), bool))
    np.testing.assert_allclose(q, rigid.local_quats[0], atol=1e-12)


def test_length_channels_are_resampled_and_become_bone_locations():
    from kinect_mocap.core import timing
    rng = np.random.default_rng(25)
    fit = make_fit()
    _, _, stretch, pos = _stretched(fit, rng, 60, 0.6)
    m = PoseSolver(fit, limits="off", calibrate=False).solve_track(pos, np.ones(pos.shape[:2], bool))
    time_s = np.arange(60) / 30.0
    plan = timing.plan_frames(time_s, 60.0)
    up = timing.resample_motion(m, time_s, plan)
    assert up.stretch.shape == (plan.n_frames, B)
    np.testing.assert_allclose(up.stretch[::2][:60], m.stretch[:len(up.stretch[::2][:60])], atol=1e-12)
    loc = m.bone_locations(fit)
    # Every channel's bone points along or against its parent at rest: the location is along its
    # own Y (the hips hang down from the pelvis: against it).
    for name in STRETCH_BOUNDS:
        sign = -1.0 if name.endswith("_HIP") else 1.0
        np.testing.assert_allclose(loc[:, BI[name]], np.c_[np.zeros(60), sign * m.stretch[:, BI[name]], np.zeros(60)],
                                   atol=1e-12)
    assert not loc[:, [b for b in range(B) if J.BONES[b].name not in STRETCH_BOUNDS]].any()


def test_length_channels_follow_a_retarget_in_the_targets_proportions():
    from kinect_mocap.core.pipeline import retarget_motion
    rng = np.random.default_rng(26)
    fit = make_fit()
    _, _, stretch, pos = _stretched(fit, rng, 40, 0.6)
    m = PoseSolver(fit, limits="off", calibrate=False).solve_track(pos, np.ones(pos.shape[:2], bool))
    same = retarget_motion(fit, m, fit.rest_heads, fit.rest_frames)
    np.testing.assert_allclose(same.stretch, m.stretch, atol=1e-12)
    np.testing.assert_allclose(same.local_quats * np.sign(same.local_quats[..., :1] * m.local_quats[..., :1]),
                               m.local_quats, atol=1e-9)
    bigger = retarget_motion(fit, m, fit.rest_heads * 1.1, fit.rest_frames)
    np.testing.assert_allclose(bigger.stretch, 1.1 * m.stretch, atol=1e-12)
    rigid = PoseSolver(fit, limits="off", calibrate=False, stretch=False).solve_track(pos, np.ones(pos.shape[:2], bool))
    assert retarget_motion(fit, rigid, fit.rest_heads, fit.rest_frames).stretch is None


def test_a_side_bend_of_the_lower_back_leaves_the_hips_where_they_are():
    """The PELVIS is aimed at TORSO with the hips' line as its twist: when the lower back bends
    sideways the hips' line tilts against it. Rigid, the hips (and the legs on them) are off by the
    half width times the sine of the bend; with the hips' channels they are where they were seen."""
    rng = np.random.default_rng(27)
    fit = make_fit()
    quats, root, pos = posed(fit, rng, 300)
    _, world, _ = forward_kinematics(fit, quats, root, return_world=True)
    bend = np.radians(12.0) * np.sin(np.linspace(0, 4 * np.pi, 300))
    pel = 0.5 * (pos[:, J.L_HIP] + pos[:, J.R_HIP])
    x, y = world[:, BI["PELVIS"]] @ [1.0, 0, 0], world[:, BI["PELVIS"]] @ [0, 0, 1.0]
    half = fit.hip_half_width * (x * np.cos(bend)[:, None] + y * np.sin(bend)[:, None])
    # The legs hang from the tilted hips unchanged: every joint below a hip moves with it.
    bent = pos.copy()
    for side, sign in (("L", 1.0), ("R", -1.0)):
        hip, knee, foot = (getattr(J, f"{side}_{k}") for k in ("HIP", "KNEE", "FOOT"))
        move = pel + sign * half - pos[:, hip]
        bent[:, [hip, knee, foot]] += move[:, None]
    valid = np.ones(pos.shape[:2], bool)
    legs = [J.L_HIP, J.R_HIP, J.L_KNEE, J.R_KNEE, J.L_FOOT, J.R_FOOT]
    m = PoseSolver(fit, limits="off", calibrate=False).solve_track(bent, valid)
    err = np.linalg.norm(forward_kinematics(fit, m.local_quats, m.root_location, stretch=m.stretch) - bent, axis=-1)
    rigid = PoseSolver(fit, limits="off", calibrate=False, stretch=False).solve_track(bent, valid)
    err_rigid = np.linalg.norm(forward_kinematics(fit, rigid.local_quats, rigid.root_location) - bent, axis=-1)
    worst = fit.hip_half_width * np.sin(np.radians(12.0))
    assert err_rigid[:, legs].max() > 0.8 * worst
    # What is left is the hips' line shortening by the cosine of the bend (the channel moves along the
    # pelvis only): half width x (1 - cos 12 degrees) = 2 mm.
    assert err[:, legs].max() < 1.1 * fit.hip_half_width * (1 - np.cos(np.radians(12.0))) + 1e-4
    np.testing.assert_allclose(m.stretch[:, BI["LEFT_HIP"]], -m.stretch[:, BI["RIGHT_HIP"]], atol=1e-9)

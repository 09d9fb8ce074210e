"""Bone maps and the retargeting maths without Blender: names cleaned, every preset found from its
published names and rest pose (T and A), maps checked against the tree and the geometry, and the
rest-pose compensation exact on every preset whatever the bone rolls and axes."""
from __future__ import annotations

import json

import numpy as np
import pytest

from kinect_mocap.core import joints, retarget_map as rmap
from kinect_mocap.core.retarget_solve import RetargetPlan
from kinect_mocap.core.skeleton_fit import build_rest_skeleton

import retarget_scenes as scenes

PRESETS = rmap.load_presets()


def _fit():
    lengths = {"PELVIS": 0.12, "TORSO": 0.36, "NECK": 0.12, "LEFT_CLAVICLE": 0.17, "RIGHT_CLAVICLE": 0.17,
               "LEFT_SHOULDER": 0.29, "RIGHT_SHOULDER": 0.29, "LEFT_ELBOW": 0.26, "RIGHT_ELBOW": 0.26,
               "LEFT_HIP": 0.43, "RIGHT_HIP": 0.43, "LEFT_KNEE": 0.42, "RIGHT_KNEE": 0.42}
    return build_rest_skeleton(lengths, 0.09, 0.08)


def _preset_skeleton(preset, pose="T", odd_axes=False, seed=0):
    if "skeleton_file" in preset:
        scenes.MPFB_RIGS.joinpath(preset["skeleton_file"]).exists() or pytest.skip(
            f"third-party data not available: {scenes.MPFB_RIGS / preset['skeleton_file']}")
    return scenes.skeleton(*scenes.preset_rest(preset, pose, seed=seed, odd_axes=odd_axes))


@pytest.mark.parametrize("name, expected", [
    ("mixamorig:LeftUpLeg", ("L", "upleg", 0)), ("mixamorig1:RightForeArm", ("R", "forearm", 0)),
    ("DEF-upper_arm.L", ("L", "upperarm", 0)), ("ORG-thigh.R", ("R", "thigh", 0)),
    ("Bip01 L UpperArm", ("L", "upperarm", 0)), ("Bip001 R Calf", ("R", "calf", 0)),
    ("CC_Base_L_Upperarm", ("L", "upperarm", 0)), ("J_Bip_C_Hips", ("", "hips", 0)),
    ("J_Bip_L_LowerArm", ("L", "lowerarm", 0)), ("ValveBiped.Bip01_R_Thigh", ("R", "thigh", 0)),
    ("Armature|spine_03", ("", "spine", 3)), ("lShldrBend", ("L", "shldr", 0)), ("upperarm_l", ("L", "upperarm", 0)),
    ("leftLowerLeg", ("L", "lowerleg", 0)), ("l_hand", ("L", "hand", 0)), ("Spine1", ("", "spine", 1)),
])
def test_names_are_cleaned_of_prefixes_separators_numbers_and_sides(name, expected):
    assert rmap.clean_name(name) == expected


@pytest.mark.parametrize("rig", sorted(PRESETS))
@pytest.mark.parametrize("pose", ["T", "A"])
def test_every_preset_is_found_from_its_names_and_rest_pose(rig, pose):
    preset = PRESETS[rig]
    sk = _preset_skeleton(preset, pose)
    found = rmap.auto_map(sk, presets=PRESETS)
    assert found.source.startswith("preset")
    for c, t in preset["map"].items():
        assert found.bones[c] == t, (c, found.bones[c], t)
    # Names alone, with no preset, find every limb bone too (the chains' tops may differ).
    guessed = rmap.guess_map(sk)
    for c in ("LEFT_SHOULDER", "LEFT_ELBOW", "RIGHT_HAND", "LEFT_HIP", "RIGHT_KNEE", "LEFT_FOOT"):
        assert guessed.bones[c] == preset["map"][c], (c, guessed.bones[c])


def test_a_mixamo_second_character_prefix_resolves():
    preset = PRESETS["Mixamo"]
    names, parents, heads, tails, rolls = scenes.preset_rest(preset, "A")
    names = [n.replace("mixamorig:", "mixamorig1:") for n in names]
    parents = [p.replace("mixamorig:", "mixamorig1:") for p in parents]
    found = rmap.auto_map(scenes.skeleton(names, parents, heads, tails, rolls), presets=PRESETS)
    assert found.bones["LEFT_SHOULDER"] == "mixamorig1:LeftArm"


def test_sides_named_from_the_viewer_are_swapped_by_geometry():
    preset = PRESETS["Unreal mannequin"]
    names, parents, heads, tails, rolls = scenes.preset_rest(preset, "T")
    swap = {n: (n[:-2] + "_r" if n.endswith("_l") else n[:-2] + "_l" if n.endswith("_r") else n) for n in names}
    sk = scenes.skeleton([swap[n] for n in names], [swap.get(p, p) for p in parents], heads, tails, rolls)
    guessed = rmap.guess_map(sk)
    assert any("swapped" in n for n in guessed.notes)
    left_arm = sk.index[guessed.bones["LEFT_SHOULDER"]]
    assert sk.heads[left_arm][0] > 0  # the character's left is +X: it faces -Y


def test_a_broken_map_names_the_bones_and_what_is_wrong():
    preset = PRESETS["Mixamo"]
    sk = _preset_skeleton(preset)
    bones = dict(preset["map"])
    bones["LEFT_KNEE"], bones["LEFT_FOOT"] = bones["LEFT_FOOT"], bones["LEFT_KNEE"]
    with pytest.raises(rmap.BoneMapError, match="LEFT_FOOT -> mixamorig:LeftLeg is not below LEFT_KNEE"):
        rmap.check_map(sk, rmap.BoneMap(bones))
    bones = dict(preset["map"], LEFT_HIP="mixamorig:NoSuchBone")
    with pytest.raises(rmap.BoneMapError, match="no bone 'mixamorig:NoSuchBone'"):
        rmap.check_map(sk, rmap.BoneMap(bones))


def test_map_files_round_trip_and_bad_ones_say_where(tmp_path):
    preset = PRESETS["Daz Genesis 8"]
    sk = _preset_skeleton(preset, "A")
    saved = rmap.save_map_file(tmp_path / f"{sk.signature()}.json", rmap.BoneMap(dict(preset["map"])), sk)
    again = rmap.saved_map_for(sk, tmp_path)
    assert again is not None and again.bones == {c: preset["map"].get(c) for c in rmap.CAPTURE_BONES}
    assert json.loads(saved.read_text())["signature"] == sk.signature()
    bad = tmp_path / "bad.json"
    bad.write_text('{"map": {"LEFT_HIP": "lThighBend",\n "ELBOW": 3}}')
    with pytest.raises(rmap.BoneMapError, match="bad.json"):
        rmap.load_map_file(bad)
    bad.write_text('{"map": {"LEFT_HIP": "lThighBend",}')
    with pytest.raises(rmap.BoneMapError, match="bad.json: line 1"):
        rmap.load_map_file(bad)


def _chord_error_deg(plan, q, loc, delta, cap_heads):
    out = plan.solve(delta, cap_heads)
    heads = plan.chord_heads(out.local_quats, out.root_location)
    mapped = plan.bone_map.mapped()
    sk = plan.skeleton
    fit = plan.fit
    worst = 0.0
    for c, nxt in rmap.NEXT_BONE.items():
        if not (mapped.get(c) and mapped.get(nxt)):
            continue
        d_t = heads[:, sk.index[mapped[nxt]]] - heads[:, sk.index[mapped[c]]]
        d_t = d_t @ plan.facing.T
        d_c = cap_heads[:, joints.BONE_INDEX[nxt]] - cap_heads[:, joints.BONE_INDEX[c]]
        cos = (d_t * d_c).sum(-1) / np.linalg.norm(d_t, axis=-1) / np.linalg.norm(d_c, axis=-1)
        worst = max(worst, float(np.degrees(np.arccos(np.clip(cos, -1, 1))).max()))
    del fit
    return worst


@pytest.mark.parametrize("rig", sorted(PRESETS))
@pytest.mark.parametrize("pose, odd", [("T", False), ("A", False), ("relaxed", False), ("A", True)])
def test_rest_pose_compensation_puts_every_chord_where_the_performer_bone_was(rig, pose, odd):
    fit = _fit()
    sk = _preset_skeleton(PRESETS[rig], pose, odd_axes=odd, seed=3)
    plan = RetargetPlan(fit, sk, rmap.auto_map(sk, presets=PRESETS))
    q, loc, delta, heads = scenes.random_capture_motion(fit)
    assert _chord_error_deg(plan, q, loc, delta, heads) < 1e-4


def test_fingers_face_and_unmapped_bones_are_untouched_and_extra_spine_bones_share():
    fit = _fit()
    preset = PRESETS["Unreal mannequin"]
    sk = _preset_skeleton(preset, "A")
    plan = RetargetPlan(fit, sk, rmap.auto_map(sk, presets=PRESETS))
    q, loc, delta, heads = scenes.random_capture_motion(fit, spread=0.3)
    out = plan.solve(delta, heads)
    col = {n: i for i, n in enumerate(out.bone_names)}
    for untouched in ("index_01_l", "thumb_01_r", "upperarm_twist_01_l", "ik_foot_l", "hand_l", "ball_r"):
        assert np.allclose(out.local_quats[:, col[untouched]], [1, 0, 0, 0])
    angle = {n: np.degrees(2 * np.arccos(np.clip(np.abs(out.local_quats[:, col[n], 0]), 0, 1))).mean()
             for n in ("spine_01", "spine_02", "spine_03", "spine_04", "spine_05", "neck_01", "neck_02")}
    assert all(a > 0.5 for a in angle.values()), angle  # every extra spine and neck bone takes a share


def test_root_travel_is_scaled_by_leg_length_and_the_feet_stay_down():
    fit = _fit()
    preset = PRESETS["Mixamo"]
    names, parents, heads, tails, rolls = scenes.preset_rest(preset, "T")
    small = scenes.skeleton(names, parents, heads * 0.5, tails * 0.5, rolls)
    plan = RetargetPlan(fit, small, rmap.auto_map(small, presets=PRESETS))
    assert plan.scale == pytest.approx(0.5 * 0.91 / 0.85, rel=0.08)
    # A standing performer stepping 1 m forward: the half-size character steps `scale` metres.
    n = 5
    q = np.tile([1.0, 0, 0, 0], (n, joints.BONE_COUNT, 1))
    loc = np.zeros((n, 3))
    loc[:, 2] = np.linspace(0, 1.0, n)  # PELVIS's rest frame: Z is forward (-Y in the world)
    from kinect_mocap.core.solve import forward_kinematics
    _, delta, cap_heads = forward_kinematics(fit, q, loc, return_world=True)
    out = plan.solve(delta, cap_heads)
    posed = plan.chord_heads(out.local_quats, out.root_location)
    foot = small.index["mixamorig:LeftFoot"]
    travel = posed[-1, foot] - posed[0, foot]
    cap_travel = cap_heads[-1, joints.BONE_INDEX["LEFT_FOOT"]] - cap_heads[0, joints.BONE_INDEX["LEFT_FOOT"]]
    assert np.allclose(travel, cap_travel * plan.scale, atol=1e-6)
    # The foot stays at one height: its rest height with the legs brought straight like the performer's.
    assert np.ptp(posed[:, foot, 2]) < 1e-6
    assert abs(posed[0, foot, 2] - small.heads[foot, 2]) < 0.002
    # Bone lengths never change: only rotations are written, and head distances are kept.
    for b, p in enumerate(small.parents):
        if p >= 0:
            assert np.allclose(np.linalg.norm(posed[:, b] - posed[:, p], axis=-1),
                               np.linalg.norm(small.heads[b] - small.heads[p]), atol=1e-9)


def test_the_live_forward_kinematics_equals_the_solver_s():
    from kinect_mocap.core.solve import forward_kinematics
    fit = _fit()
    sk = _preset_skeleton(PRESETS["Mixamo"], "A")
    plan = RetargetPlan(fit, sk, rmap.auto_map(sk, presets=PRESETS))
    q, loc, delta, heads = scenes.random_capture_motion(fit, frames=7)
    world, fast_heads = plan.capture_pose(q, loc)
    assert np.allclose(world, delta, atol=1e-12) and np.allclose(fast_heads, heads, atol=1e-12)


def test_rotation_powers_slerp_from_identity_also_near_a_half_turn():
    from kinect_mocap.core.retarget_solve import _rotation_powers
    from kinect_mocap.core.rotations import quat_to_matrix
    for angle in (0.0, 1e-7, 0.4, 2.0, 3.1):
        axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
        q = lambda t: np.concatenate([[np.cos(t * angle / 2)], axis * np.sin(t * angle / 2)])
        got = _rotation_powers(quat_to_matrix(q(1.0))[None], [0.25, 0.5, 1.0])
        for k, t in enumerate((0.25, 0.5, 1.0)):
            assert np.allclose(got[k, 0], quat_to_matrix(q(t)), atol=1e-9), (angle, t)

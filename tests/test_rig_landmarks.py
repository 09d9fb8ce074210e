"""The joints the sphere graph is too coarse for, placed from the volume (rig/landmarks.py): the neck
base at the neck's waist, the skull base and head top, the hips from the crotch, knees and ankles;
and how separate small pieces (eyes, buttons) are weighted (attach.SMALL_PIECE_MODES)."""
from __future__ import annotations

import numpy as np
import pytest

from blender_test_scenes import multipiece as M
from kinect_mocap.core import joints as J
from kinect_mocap.rig import attach
from kinect_mocap.rig.pipeline import discretize, embed_discretized
from kinect_mocap.rig.skeleton import SKELETON

from conftest import SHARED_DATA, shared_path


@pytest.fixture(scope="module")
def makehuman_base():
    shared_path("meshes", "makehuman_mpfb2", "derived", "base_body_only.obj")
    from blender_test_scenes.caricatures import load_base
    return load_base(SHARED_DATA)


def _errors(v, f, truth, up=1, **kw):
    disc = discretize(v, f, up_axis="auto", forward="auto")
    with_landmarks = embed_discretized(disc, **kw)
    graph_only = embed_discretized(disc, landmarks=False, **kw)
    h = np.ptp(v[:, up])
    return [np.linalg.norm(r.joint_positions - truth, axis=1) / h * 100 for r in (with_landmarks, graph_only)], \
        with_landmarks


@pytest.mark.slow
def test_makehuman_neck_head_and_hips_where_the_body_has_them(makehuman_base):
    v, f, truth, _ = makehuman_base
    (err, graph_only), res = _errors(v, f, truth)
    # before: the neck on the chest's big sphere 4.7% of the height too low, the head 5.6%
    assert graph_only[J.NECK] > 4.0 and graph_only[J.HEAD] > 4.0
    assert err[J.NECK] < 2.5 and err[J.HEAD] < 2.0 and err[J.TORSO] < 1.5, err.round(1)
    assert err[J.L_HIP] < 1.5 and err[J.R_HIP] < 1.5 and err[J.L_KNEE] < 2.5, err.round(1)
    assert err.mean() < 2.58 and err.max() < 4.3, err.round(1)        # the figures before issue 10
    top = res.skeleton_joints[SKELETON.index("HEAD_TOP")]
    assert abs(top[1] - v[:, 1].max()) < 0.01 * np.ptp(v[:, 1])         # the head top at the top
    assert res.diagnostics["neck_moved"] > 0.02 and 0.4 < res.diagnostics["crotch_height"] < 0.5


@pytest.mark.slow
@pytest.mark.parametrize("name", ["chibi", "stout"])
def test_short_legged_wide_caricatures_get_their_hips_at_the_legs(makehuman_base, name):
    from blender_test_scenes.caricatures import HELD_OUT, TUNE, caricature
    c = next(x for x in TUNE + HELD_OUT if x.name == name)
    v, f, truth = caricature(*makehuman_base, c)
    (err, graph_only), res = _errors(v, f, truth)
    hips = [J.L_HIP, J.R_HIP]
    # the pelvis on the belly's big sphere put the hips 9-11% of the height off
    assert graph_only[hips].min() > 8.0
    assert err[hips].max() < 3.0 and err[[J.L_KNEE, J.R_KNEE]].max() < 4.0, err.round(1)
    p = res.joint_positions
    assert p[J.L_HIP, 0] > p[J.R_HIP, 0] and p[J.TORSO, 1] > 0.5 * (p[J.L_HIP, 1] + p[J.NECK, 1]) - 1e-9


# MakeHuman's OBJ axes (Y up, facing +Z) to Blender's after its OBJ import (Z up, facing -Y)
_TO_BLENDER = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)


@pytest.mark.slow
@pytest.mark.parametrize("axes", ["obj", "blender"])
def test_makehuman_shoulders_at_the_armpit_in_both_axes(makehuman_base, axes):
    v, f, truth, _ = makehuman_base
    up = 1
    if axes == "blender":
        v, truth, up = v @ _TO_BLENDER.T, truth @ _TO_BLENDER.T, 2
    (err, graph_only), res = _errors(v, f, truth, up=up)
    shoulders, elbows = [J.L_SHOULDER, J.R_SHOULDER], [J.L_ELBOW, J.R_ELBOW]
    # before: where the neck->hand path's spheres shrink, out on the arm and low (3.7% and 4.6%)
    assert graph_only[shoulders].max() > 3.0, graph_only.round(1)
    assert err[shoulders].max() < 2.0 and err[elbows].max() < 2.5, err.round(1)
    assert err.max() < 4.3 and err.mean() < 1.9, err.round(1)
    d = res.diagnostics
    assert d["shoulder_moved_left"] > 0.02 and d["shoulder_moved_right"] > 0.02
    p = res.joint_positions
    assert p[J.L_SHOULDER, 0] > p[J.NECK, 0] > p[J.R_SHOULDER, 0]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["longlimbs", "thin"])
def test_long_armed_caricatures_get_their_shoulders_in_from_the_arm(makehuman_base, name):
    from blender_test_scenes.caricatures import TUNE, caricature
    c = next(x for x in TUNE if x.name == name)
    v, f, truth = caricature(*makehuman_base, c)
    (err, graph_only), _ = _errors(v, f, truth)
    shoulders, elbows = [J.L_SHOULDER, J.R_SHOULDER], [J.L_ELBOW, J.R_ELBOW]
    assert graph_only[shoulders].max() > 5.0          # the arm's exit sphere: 5.6-5.8% off
    assert err[shoulders].max() < 2.0 and err[elbows].max() < 3.5, err.round(1)


def test_capsule_figure_shoulders_where_the_arm_meets_the_trunk():
    """The capsule figure's trunk (radius 0.15 m) meets its arm (radius 0.06 m at 1.43 m) at
    |x| = 0.15 m: the shoulder goes SHOULDER_IN_FROM_ARMPIT of the height inside that, at the arm's
    middle height, the same on both sides; an arm with no section to measure keeps its shoulder."""
    from blender_test_scenes.capsule_figure import capsule_figure
    from kinect_mocap.rig import landmarks
    v, f, _ = capsule_figure()
    disc = discretize(v, f, up_axis="auto", forward="auto")
    res = embed_discretized(disc)
    h = float(np.ptp(v[:, 2]))
    p = res.joint_positions
    expect = 0.15 - landmarks.SHOULDER_IN_FROM_ARMPIT * h
    for sh, sign in ((J.L_SHOULDER, 1), (J.R_SHOULDER, -1)):
        assert abs(sign * p[sh, 0] - expect) < 0.015 * h, p[sh]     # before: 0.17 m, 3.6% out
        assert abs(p[sh, 2] - 1.43) < 0.02 * h, p[sh]
    assert "shoulder_moved_left" in res.diagnostics and "shoulder_moved_right" in res.diagnostics
    # the hand put in the trunk (no forearm to measure): the shoulder stays
    joints = disc.field.normalization.to_unit(res.skeleton_joints) @ disc.rotation.T
    joints[J.L_HAND] = joints[J.NECK]
    out, info = landmarks.place_shoulders(disc.field, disc.rotation, joints, disc.height)
    assert "shoulder_moved_left" not in info and "shoulder_moved_right" in info and np.allclose(out[J.L_SHOULDER], joints[J.L_SHOULDER])


def test_a_character_without_a_neck_waist_keeps_the_embedded_neck():
    """The capsule figure without its head ball: the profile narrows into the neck and never widens
    again, so no 'waist' is invented; the head top still goes to the top of the volume."""
    from blender_test_scenes.capsule_figure import CAPSULES, posed_joints
    j = posed_joints(0.0)
    v, f = M._figure([c for c in CAPSULES if c != (0, 0, 0.12)], j)
    disc = discretize(v, f, up_axis="auto", forward="auto")
    res = embed_discretized(disc)
    graph_only = embed_discretized(disc, landmarks=False)
    assert "neck_moved" not in res.diagnostics
    assert np.allclose(res.joint_positions[J.NECK], graph_only.joint_positions[J.NECK], atol=1e-9)
    top = res.skeleton_joints[SKELETON.index("HEAD_TOP")]
    assert abs(top[2] - v[:, 2].max()) < 0.01 * np.ptp(v[:, 2])


# ---------------------------------------------------------------------------- small pieces
def _pieces_weights(build, mode):
    from kinect_mocap.rig.pipeline import embed_skeleton
    v, f, _, ranges = build()
    res = embed_skeleton(v, f, up_axis="auto", forward="auto")
    w = attach.attach(v, f, res.bone_heads, res.bone_tails, res.bone_names, small_pieces=mode)
    return w, ranges, res


def test_eyes_take_the_head_skin_weights_as_one_and_the_body_is_unchanged():
    w, ranges, _ = _pieces_weights(M.with_eyes, attach.DEFAULT_SMALL_PIECES)
    heat, _, _ = _pieces_weights(M.with_eyes, "heat")
    dense, dense_heat = w.dense(), heat.dense()
    (b0, b1), eyes = ranges[0], ranges[1:]
    assert np.allclose(dense[b0:b1], dense_heat[b0:b1])                # the body's own solve
    head = w.names.index("HEAD")
    for lo, hi in eyes:
        rows = dense[lo:hi]
        assert np.allclose(rows, rows[0], atol=1e-6)                   # one weight vector: rigid
        assert rows[0].argmax() == head and rows[0][head] > 0.5
        assert np.allclose(rows.sum(1), 1.0, atol=1e-5)


def test_jacket_is_not_a_small_piece():
    v, f, _, ranges = M.with_jacket()
    small = attach.small_piece_labels(v, f)
    assert not small.any()
    v, f, _, ranges = M.with_buttons()
    small = attach.small_piece_labels(v, f)
    assert not small[slice(*ranges[0])].any() and small[ranges[1][0]:].all()


def test_the_default_for_small_pieces_is_the_measured_best():
    """bench_pieces' measurement: posed eyes and buttons drift from their skin and stretch less with
    the default than with heat on their own surface (the way before) and than nearest bone."""
    from bench.bench_pieces import measure
    for build in (M.with_eyes, M.with_buttons):
        m = measure(build, modes=("heat", "nearest", attach.DEFAULT_SMALL_PIECES))
        score = {k: m[k]["drift"][0] + m[k]["stretch"][0] for k in ("heat", "nearest", attach.DEFAULT_SMALL_PIECES)}
        assert score[attach.DEFAULT_SMALL_PIECES] < min(score["heat"], score["nearest"]), (build.__name__, score)
        assert m[attach.DEFAULT_SMALL_PIECES]["stretch"][1] < 0.1, m                   # % of the height


def test_unknown_small_piece_mode_is_refused():
    v, f, _, _ = M.with_eyes()
    with pytest.raises(ValueError, match="small_pieces: expected one of heat, nearest"):
        attach.attach(v, f, np.zeros((1, 3)), np.ones((1, 3)), ["B"], small_pieces="glue")


@pytest.mark.slow
def test_a_head_bigger_than_the_chest_does_not_take_the_arms(makehuman_base):
    """giant_head_short (head x2.5, arms x0.65, width 1.5): the biggest sphere is the head, so the
    arms' and head's branching joint went into it and the arms were split from there (shoulders and
    elbows 12-13% of the height off); the neck's waist sends the search below it."""
    from blender_test_scenes.caricatures import HELD_OUT, caricature
    c = next(x for x in HELD_OUT if x.name == "giant_head_short")
    v, f, truth = caricature(*makehuman_base, c)
    (err, graph_only), res = _errors(v, f, truth)
    arms = [J.L_SHOULDER, J.R_SHOULDER, J.L_ELBOW, J.R_ELBOW]
    assert graph_only[arms].min() > 10.0
    assert res.diagnostics.get("neck_searched_below_the_waist") == 1
    assert err[arms].max() < 8.0 and err.mean() < 3.5, err.round(1)


def test_eyes_as_objects_of_their_own_follow_the_skin_like_eyes_in_the_body_mesh():
    """The operator weights each selected object apart; eyes given as their own object are small
    against the whole character and take the same weights as eyes inside the body's mesh."""
    from kinect_mocap.rig.pipeline import embed_skeleton
    v, f, _, ranges = M.with_eyes()
    res = embed_skeleton(v, f, up_axis="auto", forward="auto")
    bones = (res.bone_heads, res.bone_tails, res.bone_names)
    together = attach.attach(v, f, *bones).dense()
    (b0, b1), e0, e1 = ranges[0], ranges[1][0], ranges[-1][1]
    parts = []
    for lo, hi in ((b0, b1), (e0, e1)):
        keep = np.all((f >= lo) & (f < hi), axis=1)
        parts.append((v[lo:hi], f[keep] - lo))
    apart = [attach.attach(pv, pf, *bones) for pv, pf in parts]
    assert not np.allclose(apart[1].dense(), together[e0:e1], atol=1e-3)     # heat on the eyes alone
    across = attach.reweight_small_pieces_across(parts, apart, res.bone_heads, res.bone_tails)
    assert np.allclose(across[0].dense(), apart[0].dense())                  # the body as it was
    # the same up to the body's own weights, which the eyes' faces shade a little in the joint solve
    assert np.abs(across[1].dense() - together[e0:e1]).max() < 0.02
    for lo, hi in ranges[1:]:
        rows = across[1].dense()[lo - e0:hi - e0]
        assert np.allclose(rows, rows[0], atol=1e-6)
    assert across[1].stats["small_piece_vertices"] == e1 - e0 and across[0].stats["small_piece_vertices"] == 0

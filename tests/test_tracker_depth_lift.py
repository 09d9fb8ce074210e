"""Depth mode's lifting refinements: the torso joints' body-frame offsets, the face's depth from the shoulders,
joints neither measured nor seen not reported, and the ray geometry of ``tracker.depth_lift``. Real MediaPipe on
frames of the MakeHuman body rendered by real Blender (the model's output is corrupted in place where a test needs
the model to be wrong)."""
from __future__ import annotations

import numpy as np
import pytest

from kinect_mocap.core import joints as J
from kinect_mocap.tracker import depth_lift, mapping
from tracker_fixtures import load_frames, pose, render_folder  # noqa: F401 (pose: a fixture)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    return load_frames(render_folder(tmp_path_factory, "depth_lift", frames=3))


@pytest.fixture(autouse=True)
def _lifting_only(monkeypatch):
    """These tests check the depth lifting itself; the plausibility gate after it (which, among others, does not
    report a limb without depth) is tested in test_tracker_depth_gate.py."""
    from kinect_mocap.tracker import pose
    monkeypatch.setattr(pose, "PLAUSIBILITY_GATE", False)


def _corrupting(tracker, edit):
    """Wrap the tracker's MediaPipe result parsing so that ``edit(MediaPipeResult)`` changes it in place."""
    parse = tracker._result

    def result(res, w, h):
        mpr, mask = parse(res, w, h)
        if mpr.detected:
            edit(mpr)
        return mpr, mask
    tracker._result = result
    return tracker


# -- pure geometry -----------------------------------------------------------------------------------------

def test_a_joint_on_its_ray_at_the_bone_length_is_found_on_either_side():
    intr = type("I", (), {"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5})()
    parent = np.array([[100.0, 200.0, 2500.0], [-50.0, 0.0, 3000.0]])
    child = np.array([[300.0, 50.0, 2350.0], [-60.0, -250.0, 3100.0]])
    px = np.stack([intr.fx * child[:, 0] / child[:, 2] + intr.cx, -intr.fy * child[:, 1] / child[:, 2] + intr.cy], 1)
    d = depth_lift.rays(px, intr)
    length = np.linalg.norm(child - parent, axis=1)
    s_near, s_far, disc = depth_lift.solve_on_ray(parent, d, length)
    assert (disc > 0).all()
    got = np.where((np.abs(s_near * d[:, 2] - child[:, 2]) < np.abs(s_far * d[:, 2] - child[:, 2]))[:, None],
                   s_near[:, None] * d, s_far[:, None] * d)
    assert np.allclose(got, child, atol=1e-6)
    # both solutions are at the bone length; a bone too short to reach the ray takes the closest point
    for s in (s_near, s_far):
        assert np.allclose(np.linalg.norm(s[:, None] * d - parent, axis=1), length)
    s_near, s_far, disc = depth_lift.solve_on_ray(parent, d, np.full(2, 1.0))
    assert (disc < 0).all() and np.allclose(s_near, s_far)


def test_bone_lengths_are_a_running_median_that_ignores_outliers():
    bl = depth_lift.BoneLengths(history=50)
    assert np.isnan(bl.get([0])).all()            # too few samples: the caller uses the model's length
    rng = np.random.default_rng(0)
    for _ in range(40):
        bl.add([0, 0, 2], [rng.normal(300, 5), 900.0 if rng.random() < 0.2 else rng.normal(300, 5), 260.0])
    assert bl.get([0])[0] == pytest.approx(300, abs=6)       # 900 mm glitches are refused, the median holds
    assert bl.get([2])[0] == pytest.approx(260)
    assert np.isnan(bl.get([1])).all()


def test_body_offsets_are_measured_in_the_body_frame_and_applied_back():
    rng = np.random.default_rng(3)
    truth = rng.normal(scale=300.0, size=(40, 15, 3)) * 0.05
    base = np.zeros((15, 3))
    base[[J.L_SHOULDER, J.R_SHOULDER, J.L_HIP, J.R_HIP, J.NECK]] = [[180, 0, 0], [-180, 0, 0], [100, -500, 0],
                                                                   [-100, -500, 0], [0, 50, 0]]
    truth = truth + base
    # rotate each frame about the vertical axis: the offsets must follow the body, not the camera
    planted = {j: np.zeros(3) for j in depth_lift.TORSO_JOINTS}
    planted[J.L_SHOULDER] = np.array([15.0, -10.0, -12.0])
    planted[J.R_SHOULDER] = np.array([-15.0, -10.0, -12.0])
    planted[J.NECK] = np.array([0.0, -20.0, 40.0])
    pred = truth.copy()
    for n in range(len(truth)):
        a = rng.uniform(-1.0, 1.0)
        r = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        truth[n] = truth[n] @ r.T
        pred[n] = truth[n].copy()
        f = depth_lift.body_frames(truth[n])
        for j, o in planted.items():
            pred[n, j] -= o @ f
    got = depth_lift.measure_body_offsets(pred, truth)
    for j, o in planted.items():
        assert np.allclose(got[j], o, atol=6.0), (J.JOINTS[j], got[j], o)
    fixed = np.array([depth_lift.apply_body_offsets(p, got) for p in pred])
    before = np.linalg.norm(pred - truth, axis=-1)[:, list(planted)].mean()
    after = np.linalg.norm(fixed - truth, axis=-1)[:, list(planted)].mean()
    assert after < 0.3 * before


# -- real MediaPipe on rendered frames ---------------------------------------------------------------------

def test_the_torso_offsets_bring_the_torso_joints_to_the_rigs(rendered, pose, monkeypatch):
    src, frames, truth = rendered
    torso = [J.HEAD, J.NECK, J.TORSO, J.L_SHOULDER, J.R_SHOULDER, J.L_HIP, J.R_HIP]

    def run():
        with pose.PoseTracker(src.intrinsics, static_image_mode=True) as tr:
            ests = [tr.process(f.rgb, f.depth_mm, f.timestamp_s) for f in frames]
        return np.array([np.linalg.norm(e.joints_mm - t, axis=1) for e, t in zip(ests, truth)])
    with_offsets = run()
    monkeypatch.setattr(pose, "BODY_OFFSETS_MM", {})
    without = run()
    # measured on this clip's frames: torso joints 34 -> 16 mm (the offsets were fitted on the tune split's
    # 300 frames, these are 3 of its first clip's)
    assert np.nanmean(with_offsets[:, torso]) < 0.8 * np.nanmean(without[:, torso])
    assert np.nanmean(with_offsets) < np.nanmean(without)


def test_a_face_the_model_bows_forward_still_takes_its_depth(rendered, pose):
    src, frames, truth = rendered
    f, t = frames[0], truth[0]

    def bow(mpr):
        # the model's world landmarks put the face 300 mm nearer than its shoulders (as a still-settling
        # model does on a clip's first frames)
        mpr.world_m[list(mapping.FACE), 2] -= 0.3
    with pose.PoseTracker(src.intrinsics, static_image_mode=True) as tr:
        clean = tr.process(f.rgb, f.depth_mm, 0.0)
        _corrupting(tr, bow)
        est = tr.process(f.rgb, f.depth_mm, 0.1)
    assert est.from_depth[J.HEAD] and est.from_depth[J.NECK]
    assert "left_ear" not in est.info.get("fallback", {})
    assert np.linalg.norm(est.joints_mm[J.HEAD] - clean.joints_mm[J.HEAD]) < 30.0
    assert np.linalg.norm(est.joints_mm[J.HEAD] - t[J.HEAD]) < 80.0


def _disk(shape, centre, r):
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    return (xx - centre[0]) ** 2 + (yy - centre[1]) ** 2 <= r * r


def test_a_joint_neither_measured_nor_seen_is_not_reported(rendered, pose):
    src, frames, truth = rendered
    f, t = frames[0], truth[0]
    wrist, elbow = mapping.LM["left_wrist"], mapping.LM["left_elbow"]
    with pose.PoseTracker(src.intrinsics, static_image_mode=True) as tr:
        px = tr.process(f.rgb, f.depth_mm, 0.0).mediapipe.landmarks_px
        d = f.depth_mm.copy()
        # no depth reading at the left wrist, nor on the forearm's last 70%
        for a in np.linspace(0.3, 1.0, 15):
            d[_disk(d.shape, px[elbow] + a * (px[wrist] - px[elbow]), 14)] = 0
        seen = tr.process(f.rgb, d, 0.1)

        def hide(mpr):
            mpr.visibility[wrist] = 0.2                      # ... and the model barely sees it
        _corrupting(tr, hide)
        unseen = tr.process(f.rgb, d, 0.2)
    # well seen, without depth: the model's bone from the elbow, reported, near the truth
    assert not seen.from_depth[J.L_HAND] and seen.confidence[J.L_HAND] > 0.5
    assert np.linalg.norm(seen.joints_mm[J.L_HAND] - t[J.L_HAND]) < 120.0
    # barely seen and without depth: a guess, not reported; every other joint still is
    assert np.isnan(unseen.joints_mm[J.L_HAND]).all() and unseen.confidence[J.L_HAND] == 0.0
    assert unseen.info["not_reported"] == ["LEFT_HAND"]
    others = [j for j in range(J.JOINT_COUNT) if j != J.L_HAND]
    assert np.isfinite(unseen.joints_mm[others]).all() and unseen.detected


def test_a_wrist_without_its_own_depth_takes_the_forearms(rendered, pose, monkeypatch):
    src, frames, truth = rendered
    wrist = mapping.LM["left_wrist"]

    def run(segments):
        monkeypatch.setattr(pose, "SEGMENT_SAMPLES", segments)
        out = []
        with pose.PoseTracker(src.intrinsics, static_image_mode=True) as tr:
            for f in frames:
                px = tr.process(f.rgb, f.depth_mm, f.timestamp_s).mediapipe.landmarks_px
                d = f.depth_mm.copy()
                d[_disk(d.shape, px[wrist], 8)] = 0          # a dropout at the wrist (thin, at an edge)
                out.append(tr.process(f.rgb, d, f.timestamp_s + 0.01))
        return out
    with_segments, without = run(True), run(False)
    assert all("left_wrist" in e.info.get("from_segment", []) and e.from_depth[J.L_HAND] for e in with_segments)
    assert not any(e.from_depth[J.L_HAND] for e in without)
    err = [np.linalg.norm(e.joints_mm[J.L_HAND] - t[J.L_HAND]) for e, t in zip(with_segments, truth)]
    err_without = [np.linalg.norm(e.joints_mm[J.L_HAND] - t[J.L_HAND]) for e, t in zip(without, truth)]
    # measured: 9-20 mm from the forearm, 65-88 mm from the model's bone
    assert max(err) < 50.0, err
    assert np.mean(err) < 0.6 * np.mean(err_without), (err, err_without)


def test_with_limb_rays_a_hand_without_depth_is_on_its_ray_at_the_forearms_length(rendered, pose):
    src, frames, truth = rendered
    f, t = frames[0], truth[0]
    wrist, elbow = mapping.LM["left_wrist"], mapping.LM["left_elbow"]
    with pose.PoseTracker(src.intrinsics, static_image_mode=True) as tr:
        tr.limb_rays = True
        assert tr.settings()["depth_lifting"]["limb_rays"]
        est = tr.process(f.rgb, f.depth_mm, 0.0)
        px = est.mediapipe.landmarks_px
        d = f.depth_mm.copy()
        for a in np.linspace(0.3, 1.0, 15):
            d[_disk(d.shape, px[elbow] + a * (px[wrist] - px[elbow]), 14)] = 0
        est = tr.process(f.rgb, d, 0.1)
    lm = est.landmarks_mm
    assert not est.from_depth[J.L_HAND]
    # on the ray through its pixel ...
    intr = src.intrinsics
    u = intr.fx * lm[wrist, 0] / lm[wrist, 2] + intr.cx
    v = -intr.fy * lm[wrist, 1] / lm[wrist, 2] + intr.cy
    assert np.hypot(u - px[wrist, 0], v - px[wrist, 1]) < 0.5
    # ... at the model's forearm length from the elbow (too few frames yet for a running length)
    from kinect_mocap.tracker.pose import mp_world_to_sensor
    model = mp_world_to_sensor(est.mediapipe.world_m)
    want = np.linalg.norm(model[wrist] - model[elbow])
    got = np.linalg.norm(lm[wrist] - lm[elbow])
    assert got == pytest.approx(want, rel=0.01)
    assert np.linalg.norm(est.joints_mm[J.L_HAND] - t[J.L_HAND]) < 150.0
    assert est.info["bone_lengths_mm"]["forearm"] is None


def test_a_limb_sample_the_model_misjudges_is_taken_within_the_bones_reach(rendered, pose, monkeypatch):
    src, frames, truth = rendered
    f, t = frames[0], truth[0]
    hand = [mapping.LM[n] for n in ("left_wrist", "left_pinky", "left_index", "left_thumb")]

    def forward(mpr):
        # the model puts the left hand 450 mm nearer than it is (a hand behind the body guessed in front of it)
        mpr.world_m[hand, 2] -= 0.45

    def run(reach, seen_through=None):
        monkeypatch.setattr(pose, "REACH_FALLBACK", reach)
        monkeypatch.setattr(pose, "BONE_CHECK", False)   # the reach rule alone (one frame: no bone lengths yet)
        monkeypatch.setattr(pose, "GUESS_BEHIND_MM", seen_through)
        with pose.PoseTracker(src.intrinsics, static_image_mode=True) as tr:
            _corrupting(tr, forward)
            return tr.process(f.rgb, f.depth_mm, 0.0)
    taken, refused = run(True), run(False)
    assert "left_wrist" in taken.info.get("by_reach", []) and taken.from_depth[J.L_HAND]
    assert not refused.from_depth[J.L_HAND] and "left_wrist" in refused.info["fallback"]
    err = np.linalg.norm(taken.joints_mm[J.L_HAND] - t[J.L_HAND])
    assert err < 60.0
    assert err < 0.5 * np.linalg.norm(refused.joints_mm[J.L_HAND] - t[J.L_HAND])
    # without the reach rule, the model's guess 450 mm in front of the hand its own pixel shows is seen through
    guess = run(False, 200.0)
    assert "LEFT_HAND" in guess.info["seen_through"] and np.isnan(guess.joints_mm[J.L_HAND]).all()
    assert guess.confidence[J.L_HAND] == 0.0 and guess.detected
    assert "seen_through" not in run(True, 200.0).info          # taken within the reach: measured, not judged


# -- the bone-length check on a limb's depth sample ----------------------------------------------------------

def _bone_case(pose, sample_surfaces, elbow_offset_px=(10.0, 0.0), length=240.0):
    """A shoulder on the optical axis at 2300 mm (its centre), the elbow's pixel ``elbow_offset_px`` from it, the
    upper arm's running length ``length``; the elbow window's samples at ``sample_surfaces`` (mm, 20 each)."""
    tr = pose.PoseTracker.__new__(pose.PoseTracker)
    tr._checked_bones = depth_lift.BoneLengths(min_samples=pose.BONE_MIN_SAMPLES)
    tr._checked_bones.add(np.zeros(pose.BONE_MIN_SAMPLES, int), np.full(pose.BONE_MIN_SAMPLES, length))
    intr = pose.KINECT_V1
    sh, el = mapping.L_SHOULDER, mapping.LM["left_elbow"]
    px = np.full((33, 2), np.nan)
    px[sh] = (intr.cx, intr.cy)
    px[el] = px[sh] + np.asarray(elbow_offset_px)
    z = np.full(33, np.nan)
    z[sh] = 2300.0
    shape = np.zeros((33, 3))
    shape[el] = (45.0, 0.0, 0.0)     # the model's guess: the elbow level with the shoulder
    samples = np.concatenate([np.full(20, s) for s in sample_surfaces]).astype(np.uint16)
    return tr, (el, sh, intr, px, z, shape, samples)


def _keep(tr, case, surface, want):
    el, sh, intr, px, z, shape, samples = case
    info = {}
    got, why = tr._keep_bone(el, sh, surface, None, samples, want, np.inf, px, z, intr, info)
    return got, info


def test_an_elbow_hidden_behind_its_upper_arm_is_placed_behind_at_the_bone_length(pose):
    # the elbow's pixel, 10 px (45 mm) from the shoulder's, shows the upper arm's surface (the shoulder's own, 2245):
    # a 240 mm bone that short in the image points away, and the elbow is behind that surface
    tr, case = _bone_case(pose, [2245.0])
    got, info = _keep(tr, case, 2245.0, 2245.0)
    el, sh, intr, px, z, *_ = case
    centre = pose.back_project(px[[el]], np.array([got + pose.SURFACE_TO_CENTRE_MM[el]]), intr)[0]
    shoulder = pose.back_project(px[[sh]], z[[sh]], intr)[0]
    assert info["on_bone_ray"] == ["left_elbow"]
    assert np.linalg.norm(centre - shoulder) == pytest.approx(240.0, abs=1.0)
    assert centre[2] > shoulder[2] + 200.0


def test_a_child_in_front_of_its_parent_keeps_its_sample_and_a_fitting_cluster_is_preferred(pose):
    # nearer than the shoulder's surface: the elbow is what the pixel shows, too short or not
    tr, case = _bone_case(pose, [2150.0])
    got, info = _keep(tr, case, 2150.0, 2150.0)
    assert got == 2150.0 and not info
    # a sample of the bone's length is kept as it is
    tr, case = _bone_case(pose, [2250.0, 2470.0], elbow_offset_px=(50.0, 0.0))   # 50 px: 219 mm across
    got, info = _keep(tr, case, 2250.0, 2250.0)
    assert got == 2250.0 and not info
    # the model's guess took the far cluster (a bone of 355 mm); the near one keeps 240 mm
    tr, case = _bone_case(pose, [2250.0, 2500.0], elbow_offset_px=(50.0, 0.0))
    got, info = _keep(tr, case, 2500.0, 2500.0)
    assert got == 2250.0 and info["by_bone_length"] == ["left_elbow"]


def test_a_landmark_the_model_barely_sees_is_not_sampled(rendered, pose):
    src, frames, truth = rendered
    f = frames[0]
    wrist = mapping.LM["left_wrist"]
    with pose.PoseTracker(src.intrinsics, static_image_mode=True) as tr:
        seen = tr.process(f.rgb, f.depth_mm, 0.0)

        def hide(mpr):
            mpr.visibility[wrist] = 0.5 * pose.MIN_SAMPLE_VISIBILITY   # a guess at a hidden point
        _corrupting(tr, hide)
        hidden = tr.process(f.rgb, f.depth_mm, 0.1)
    assert seen.from_depth[J.L_HAND]
    assert hidden.info["fallback"]["left_wrist"] == "unseen" and not hidden.from_depth[J.L_HAND]
    # the model's guess, barely seen: not reported
    assert np.isnan(hidden.joints_mm[J.L_HAND]).all()


def test_an_elbow_on_its_hands_surface_takes_the_cluster_that_keeps_both_bones(pose):
    # a forearm pointing at the camera: the hand (its wrist 5 px from the elbow, surface 2200) hides the elbow, whose
    # window shows the hand's surface and, beside it, the elbow's own (2410); both keep the upper arm's 240 mm from
    # the shoulder (2300), only the far one keeps the forearm's 240 mm to the hand
    tr, case = _bone_case(pose, [2200.0, 2410.0], elbow_offset_px=(43.0, 0.0))
    tr._checked_bones.add(np.full(pose.BONE_MIN_SAMPLES, 2), np.full(pose.BONE_MIN_SAMPLES, 240.0))
    el, sh, intr, px, z, shape, samples = case
    wr = mapping.LM["left_wrist"]
    px[wr] = px[el] + (5.0, 0.0)
    hand = np.full(20, 2200, np.uint16)
    info = {}
    got = tr._keep_chain(el, sh, wr, 2200.0, samples, np.inf, hand, px, z, intr, info)
    assert got == 2410.0 and info["by_bone_chain"] == ["left_elbow"]
    # a forearm across the image (the wrist 50 px away) keeps its length from the hand's depth: unchanged
    px[wr] = px[el] + (0.0, 50.0)
    info = {}
    assert tr._keep_chain(el, sh, wr, 2200.0, samples, np.inf, hand, px, z, intr, info) == 2200.0 and not info


# -- a guessed joint the depth camera sees through -------------------------------------------------------------

def test_a_guessed_joint_whose_pixel_shows_only_what_is_behind_it_is_seen_through(pose, monkeypatch):
    monkeypatch.setattr(pose, "GUESS_BEHIND_MM", 200.0)
    intr = pose.KINECT_V1
    depth = np.full((intr.height, intr.width), 3000, np.uint16)         # a wall at 3 m
    depth[200:280, 100:180] = 1800                                       # something nearer, left of centre
    depth[:, 600:] = 0                                                   # no depth at the right edge

    def at(u, v, z):
        return np.array([(u - intr.cx) * z / intr.fx, -(v - intr.cy) * z / intr.fy, z])
    joints = np.stack([at(320, 240, 2000.0),    # in front of the wall, which its pixel shows: seen through
                       at(320, 240, 2900.0),    # just in front of the wall: within the margin, kept
                       at(140, 240, 2000.0),    # behind the nearer thing: hidden there, kept
                       at(620, 240, 2000.0),    # no depth at its pixel: nothing says, kept
                       at(320, 240, 2000.0)])   # measured in depth (not guessed): not judged
    guessed = np.array([True, True, True, True, False])
    got = pose.PoseTracker._seen_through(joints, guessed, depth, intr)
    assert got.tolist() == [True, False, False, False, False]


# -- a limb sample that is another limb's surface ---------------------------------------------------------------

def test_a_far_ankle_on_the_near_shin_is_that_shin_not_its_own(pose, monkeypatch):
    monkeypatch.setattr(pose, "OTHER_LIMB_MM", 80.0)
    lk, la, rk, ra = (mapping.LM[n] for n in ("left_knee", "left_ankle", "right_knee", "right_ankle"))
    off = pose.SURFACE_TO_CENTRE_MM
    px = np.full((33, 2), np.nan)
    z = np.full(33, np.nan)
    # walking sideways: the right shin (near, 3150-3200 mm) crosses the image in front of the left ankle
    px[rk], px[ra] = (300.0, 300.0), (320.0, 360.0)
    z[rk], z[ra] = 3200.0 + off[rk], 3150.0 + off[ra]
    px[lk] = (330.0, 300.0)
    z[lk] = 3550.0 + off[lk]
    px[la] = (312.0, 340.0)                      # 2 px from the right shin's line in the image
    z[la] = 3170.0 + off[la]                     # the sample its bone's reach took: the right shin's surface
    assert pose.PoseTracker._other_limbs(z, px, [la], 8.0) == [la]
    z[la] = 3700.0 + off[la]                     # its own surface, seen past the shin: kept
    assert pose.PoseTracker._other_limbs(z, px, [la], 8.0) == []
    z[la] = 3170.0 + off[la]
    px[la] = (360.0, 340.0)                      # the shin elsewhere in the image: nothing says, kept
    assert pose.PoseTracker._other_limbs(z, px, [la], 8.0) == []
    px[la] = (312.0, 340.0)
    z[ra] = np.nan                               # the shin not measured at both ends: not judged
    assert pose.PoseTracker._other_limbs(z, px, [la], 8.0) == []
    # its own shin (from its parent, the knee) is never the other limb
    z[ra] = 3150.0 + off[ra]
    px[lk], z[lk] = (300.0, 300.0), 3200.0 + off[lk]
    px[rk], px[ra] = (500.0, 300.0), (520.0, 360.0)
    assert pose.PoseTracker._other_limbs(z, px, [la], 8.0) == []


# -- limbs measured on the monocular lift, the torso beyond the depth's range -----------------------------------

def test_a_foot_stepping_into_the_depths_range_is_measured_on_the_monocular_lift(pose, monkeypatch):
    from types import SimpleNamespace
    monkeypatch.setattr(pose, "LIMBS_ON_MONOCULAR", True)
    intr = pose.KINECT_V1
    tr = pose.PoseTracker.__new__(pose.PoseTracker)

    def at(u, v, z):
        return np.array([(u - intr.cx) * z / intr.fx, -(v - intr.cy) * z / intr.fy, z])
    px = np.tile([[320.0, 200.0]], (33, 1))
    px[[11, 12, 23, 24]] = [(335, 150), (305, 150), (332, 250), (308, 250)]
    knee, ankle, other = mapping.LM["left_knee"], mapping.LM["left_ankle"], mapping.LM["right_ankle"]
    px[knee], px[ankle] = (330, 320), (330, 390)
    px[mapping.LM["right_knee"]], px[other] = (300, 320), (300, 390)
    points = np.stack([at(u, v, 4800.0) for u, v in px])       # the monocular lift: everything at 4.8 m
    mpr = SimpleNamespace(landmarks_px=px, visibility=np.ones(33))
    depth = np.zeros((intr.height, intr.width), np.uint16)       # beyond the range, but:
    depth[385:396, 325:336] = 4400                               # the left foot, stepped forward, is read
    depth[385:396, 295:306] = 3000                               # something 1.8 m nearer at the right foot's pixel
    info = {}
    out, fd = tr._limbs_on_monocular(points, mpr, None, depth, intr, info)
    assert fd[ankle] and info["limbs_on_monocular"] == ["left_ankle"]
    assert out[ankle][2] == pytest.approx(4400.0 + pose.SURFACE_TO_CENTRE_MM[ankle])
    assert not fd[other] and np.allclose(out[other], points[other])   # out of the shin's reach: not its own
    assert not fd[knee] and np.allclose(out[knee], points[knee])       # no reading: the monocular lift's
    assert fd.sum() == 1

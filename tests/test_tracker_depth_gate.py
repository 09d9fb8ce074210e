"""Depth mode's plausibility gate (``tracker.plausibility``): a limb (or the head) without depth, a bone of
impossible length, an impossible jump and a track's first frame are sent as not tracked. Synthetic skeleton
sequences for the gate's logic; real MediaPipe on frames of the MakeHuman body rendered by real Blender for the
tracker's use of it (the model's output is corrupted in place where a test needs the model to be wrong)."""
from __future__ import annotations

import numpy as np
import pytest

from kinect_mocap.core import joints as J
from kinect_mocap.tracker import mapping, plausibility
from tracker_fixtures import load_frames, pose, render_folder  # noqa: F401 (pose: a fixture)

DT = 1.0 / 30.0


def _skeleton(x_mm: float = 0.0) -> np.ndarray:
    """A performer facing the camera 2.5 m away (sensor mm), shifted by x_mm sideways."""
    s = np.zeros((J.JOINT_COUNT, 3))
    s[J.HEAD] = (0, 600, 0)
    s[J.NECK] = (0, 450, 0)
    s[J.TORSO] = (0, 200, 0)
    s[J.L_SHOULDER], s[J.R_SHOULDER] = (-180, 430, 0), (180, 430, 0)
    s[J.L_ELBOW], s[J.R_ELBOW] = (-200, 150, 0), (200, 150, 0)
    s[J.L_HAND], s[J.R_HAND] = (-210, -100, -30), (210, -100, -30)
    s[J.L_HIP], s[J.R_HIP] = (-100, -40, 0), (100, -40, 0)
    s[J.L_KNEE], s[J.R_KNEE] = (-110, -460, -20), (110, -460, -20)
    s[J.L_FOOT], s[J.R_FOOT] = (-110, -880, 20), (110, -880, 20)
    return s + np.array([x_mm, 0.0, 2500.0])


def _run(gate, joints, t, from_depth=None, model=None, new_track=False):
    fd = np.ones(J.JOINT_COUNT, bool) if from_depth is None else from_depth
    out = gate.check(joints, fd, _skeleton() if model is None else model, t, new_track=new_track)
    return {k: sorted(J.JOINTS[i] for i in np.nonzero(v)[0]) for k, v in out.items() if v.any()}


LIMBS = sorted(J.JOINTS[k] for k in plausibility.LIMB_JOINTS)


@pytest.fixture(autouse=True)
def every_rule_on(monkeypatch):
    """The gate's tests exercise every rule: the default turns some off (measured: see the module's docstring)."""
    for k in plausibility.RULES:
        monkeypatch.setitem(plausibility.RULES, k, True)


def test_the_default_rules_are_the_jump_and_the_settling():
    # measured on the tune split through filter + solve (tracker/plausibility.py's docstring): the other rules
    # made the solved skeleton worse than no gate
    assert {k for k, on in plausibility.DEFAULT_RULES.items() if on} == {"jump", "settling"}
    assert set(plausibility.RULES) == set(plausibility.DEFAULT_RULES)


def test_the_gate_is_off_by_default():
    # measured through filter + solve (tracker/plausibility.py's docstring): the solved skeleton was worse
    from kinect_mocap.tracker import pose
    assert pose.PLAUSIBILITY_GATE is False


def test_a_rule_switched_off_rejects_nothing(monkeypatch):
    monkeypatch.setitem(plausibility.RULES, "no_depth", False)
    gate = plausibility.JointGate()
    fd = np.ones(J.JOINT_COUNT, bool)
    fd[J.L_HAND] = False
    assert _run(gate, _skeleton(), 0.0, from_depth=fd) == {}


def test_a_steady_performer_loses_only_the_limbs_of_the_tracks_first_frame():
    gate = plausibility.JointGate()
    assert _run(gate, _skeleton(), 0.0, new_track=True) == {"settling": LIMBS}
    # walking sideways at 1.5 m/s: nothing is rejected afterwards
    for k in range(1, 20):
        assert _run(gate, _skeleton(50.0 * k), k * DT) == {}
    # frames far apart (a sparse source, --every K) are not each a new track
    assert _run(gate, _skeleton(), 5.0) == {}
    assert _run(gate, _skeleton(), 6.0, new_track=True) == {"settling": LIMBS}


def test_a_one_frame_spike_is_dropped_and_the_joint_comes_back():
    gate = plausibility.JointGate()
    for k in range(3):
        _run(gate, _skeleton(), k * DT)
    spiked = _skeleton()
    spiked[J.R_HAND] += (0, 0, -400)          # 12 m/s in one frame: a depth sample of another surface
    assert _run(gate, spiked, 3 * DT, model=spiked) == {"jump": ["RIGHT_HAND"]}   # (its bone: the model's)
    assert _run(gate, _skeleton(), 4 * DT) == {}
    # a hand moving fast but physically (5 m/s) is kept
    moving = _skeleton()
    moving[J.R_HAND] += (0, 0, -5000.0 * DT)
    assert _run(gate, moving, 5 * DT, model=moving) == {}


def test_a_torso_joint_has_a_lower_speed_limit_than_a_hand():
    gate = plausibility.JointGate()
    for k in range(3):
        _run(gate, _skeleton(), k * DT)
    s = _skeleton()
    s[J.L_SHOULDER] += (0, 0, -200)           # 6 m/s: a hand can, a shoulder cannot
    s[J.L_HAND] += (0, 0, -200)
    assert _run(gate, s, 3 * DT, model=s) == {"jump": ["LEFT_SHOULDER"]}
    # the hips (the solver's root: core.solve holds a rest pelvis until they are seen) are never dropped
    s = _skeleton()
    s[[J.L_HIP, J.R_HIP]] += (0, 0, -300)
    assert _run(gate, s, 4 * DT, model=s) == {}


def test_a_persistent_far_guess_is_dropped_until_its_reference_grows_old():
    gate = plausibility.JointGate()
    for k in range(3):
        _run(gate, _skeleton(), k * DT)
    far = _skeleton()
    far[J.L_FOOT] += (0, 0, -900)
    rejected = [bool(_run(gate, far, (3 + k) * DT, model=far)) for k in range(12)]
    # the allowance grows with the time since the last accepted position (50 mm + 6 m/s x dt) and a reference
    # older than REFERENCE_MAX_AGE_S is dropped: the foot is back within a quarter of a second
    assert rejected[0] and rejected[1] and not all(rejected)
    first_back = rejected.index(False)
    assert first_back * DT <= plausibility.REFERENCE_MAX_AGE_S + DT
    assert not any(rejected[first_back:])


def test_a_limb_or_the_head_without_depth_is_dropped_the_torso_kept():
    gate = plausibility.JointGate()
    _run(gate, _skeleton(), 0.0)
    fd = np.ones(J.JOINT_COUNT, bool)
    fd[[J.L_HAND, J.HEAD, J.TORSO, J.R_HIP]] = False
    assert _run(gate, _skeleton(), DT, fd) == {"limb without depth": ["HEAD", "LEFT_HAND"]}


def test_a_bone_of_impossible_length_is_dropped():
    gate = plausibility.JointGate()
    _run(gate, _skeleton(), 0.0)
    s = _skeleton()
    s[J.L_HAND] = s[J.L_ELBOW] + 1.8 * (s[J.L_HAND] - s[J.L_ELBOW])
    model = _skeleton()
    out = gate.check(s, np.ones(J.JOINT_COUNT, bool), model, DT)
    assert np.nonzero(out["bone length"])[0].tolist() == [J.L_HAND]
    # the same hand where the model's own forearm is as long: kept
    out = gate.check(s, np.ones(J.JOINT_COUNT, bool), s, 2 * DT)
    assert not out["bone length"].any()


def test_squashed_shoulders_drop_the_far_one():
    """In profile the far shoulder's pixel shows the near side's surface: the shoulders come out nearly
    on top of each other in depth; the one the model puts behind is the wrong one."""
    gate = plausibility.JointGate()
    model = _skeleton()
    model[J.L_SHOULDER] += (170, 0, 200)       # turned: the left shoulder behind the right
    model[J.R_SHOULDER] += (-170, 0, -200)
    s = model.copy()
    s[J.L_SHOULDER, 2] = s[J.R_SHOULDER, 2] + 30   # the far shoulder took the near surface
    s[J.L_SHOULDER, 0] = s[J.R_SHOULDER, 0] + 60
    out = gate.check(s, np.ones(J.JOINT_COUNT, bool), model, 0.0)
    assert np.nonzero(out["bone length"])[0].tolist() == [J.L_SHOULDER]


# -- real MediaPipe on rendered frames ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    return load_frames(render_folder(tmp_path_factory, "depth_gate", frames=2))


def _corrupting(tracker, edit):
    parse = tracker._result

    def result(res, w, h):
        mpr, mask = parse(res, w, h)
        if mpr.detected:
            edit(mpr)
        return mpr, mask
    tracker._result = result


def test_the_tracker_drops_a_first_frame_a_spike_and_limbs_beyond_the_depth_range(rendered, pose):
    src, frames, truth = rendered
    f, t = frames[0], truth[0]
    hand = [mapping.LM[n] for n in ("left_wrist", "left_pinky", "left_index", "left_thumb")]
    spike = {"on": False}

    def jump(mpr):
        if spike["on"]:       # the model's left hand 90 px off, on the background or the other arm
            mpr.landmarks_px[hand] += (90.0, 60.0)
    with pose.PoseTracker(src.intrinsics, static_image_mode=True) as tr:
        tr.plausibility_gate = True       # off by default (measured: plausibility's docstring)
        _corrupting(tr, jump)
        first = tr.process(f.rgb, f.depth_mm, 0.0)
        steady = tr.process(f.rgb, f.depth_mm, DT)
        spike["on"] = True
        spiked = tr.process(f.rgb, f.depth_mm, 2 * DT)
        spike["on"] = False
        back = tr.process(f.rgb, f.depth_mm, 3 * DT)
        beyond = tr.process(f.rgb, np.zeros_like(f.depth_mm), 4 * DT)     # no reading on the body
    limbs = list(plausibility.LIMB_JOINTS)
    torso = [J.NECK, J.TORSO, J.L_SHOULDER, J.R_SHOULDER, J.L_HIP, J.R_HIP]
    # the track's first frame: the body, not the limbs (the model still settles)
    assert first.detected and np.isfinite(first.joints_mm[torso]).all()
    assert np.isnan(first.joints_mm[limbs]).all() and (first.confidence[limbs] == 0).all()
    assert sorted(first.info["implausible"]["settling"]) == sorted(J.JOINTS[k] for k in limbs)
    # then everything, near the rendered body's joints
    assert np.isfinite(steady.joints_mm).all() and "implausible" not in steady.info
    assert np.nanmax(np.linalg.norm(steady.joints_mm - t, axis=1)) < 150.0
    # the left hand 90 px off in one frame: not reported (it is not sent as a far guess) ...
    assert np.isnan(spiked.joints_mm[J.L_HAND]).all() and spiked.confidence[J.L_HAND] == 0.0
    assert "LEFT_HAND" in sum(spiked.info["implausible"].values(), [])
    assert np.isfinite(spiked.joints_mm[[J.R_HAND, J.TORSO]]).all()
    # ... and back on the next
    assert np.isfinite(back.joints_mm).all()
    # no depth on the body (beyond the range): the monocular body is sent without its limbs and head
    assert beyond.detected and np.isfinite(beyond.joints_mm[torso]).all()
    assert np.isnan(beyond.joints_mm[limbs + [J.HEAD]]).all()
    assert beyond.info["depth"] == "no body depth on the torso"


def test_without_the_gate_every_joint_is_sent(rendered, pose, monkeypatch):
    src, frames, truth = rendered
    f = frames[0]
    monkeypatch.setattr(pose, "PLAUSIBILITY_GATE", False)
    with pose.PoseTracker(src.intrinsics, static_image_mode=True) as tr:
        est = tr.process(f.rgb, f.depth_mm, 0.0)
    assert np.isfinite(est.joints_mm).all() and "implausible" not in est.info

"""The tracker's pose: real MediaPipe on frames of the MakeHuman body rendered by real Blender; the 33 -> 15
mapping, depth lifting, the fallbacks where depth lies (background at an edge, something in front), monocular
mode, confidence from visibility, the one-performer lock."""
from __future__ import annotations

import numpy as np
import pytest

from kinect_mocap.core import joints as J
from kinect_mocap.tracker import mapping
from tracker_fixtures import load_frames, render_folder


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    return load_frames(render_folder(tmp_path_factory, "pose", frames=3))


@pytest.fixture(scope="module")
def tracker_cls():
    pytest.importorskip("mediapipe")
    from kinect_mocap.tracker.pose import PoseTracker
    return PoseTracker


def test_mapping_rows_are_affine_and_follow_the_documented_definitions():
    w = mapping.weight_matrix()
    assert w.shape == (15, 33) and np.allclose(w.sum(1), 1.0)
    lm = np.random.default_rng(0).normal(size=(33, 3))
    out = mapping.map_points(lm)
    assert np.allclose(out[J.L_HAND], lm[mapping.LM["left_wrist"]])
    assert np.allclose(out[J.R_FOOT], lm[mapping.LM["right_ankle"]])
    hips = 0.5 * (lm[mapping.L_HIP] + lm[mapping.R_HIP])
    assert np.allclose(out[J.TORSO], 0.5 * (out[J.NECK] + hips))
    ears, sh = 0.5 * (lm[mapping.L_EAR] + lm[mapping.R_EAR]), 0.5 * (lm[mapping.L_SHOULDER] + lm[mapping.R_SHOULDER])
    assert np.allclose(out[J.HEAD], ears + mapping.HEAD_TOWARD_SHOULDERS * (sh - ears))
    # measure_fractions recovers fractions planted in synthetic data
    lms = np.random.default_rng(1).normal(size=(20, 33, 3))
    truth = mapping.map_points(lms, mapping.weight_matrix(0.4, 0.1))
    fit = mapping.measure_fractions(lms, truth)
    assert fit["head_toward_shoulders"] == pytest.approx(0.4) and fit["neck_toward_ears"] == pytest.approx(0.1)
    vis = np.linspace(0.1, 1.0, 33)
    conf = mapping.map_confidence(vis)
    assert conf[J.HEAD] == pytest.approx(min(vis[[mapping.L_EAR, mapping.R_EAR, mapping.L_SHOULDER,
                                                  mapping.R_SHOULDER]]))


def test_depth_lifting_puts_the_joints_where_the_rendered_body_has_them(rendered, tracker_cls):
    src, frames, truth = rendered
    with tracker_cls(src.intrinsics, static_image_mode=True) as tr:
        tr.plausibility_gate = False     # the lifting itself (the gate after it: test_tracker_depth_gate.py)
        ests = [tr.process(f.rgb, f.depth_mm, f.timestamp_s) for f in frames]
    assert all(e.detected for e in ests)
    err = np.array([np.linalg.norm(e.joints_mm - t, axis=1) for e, t in zip(ests, truth)])
    assert np.nanmean(err) < 60.0, err.mean(0)        # measured 26 mm on this clip
    assert np.nanmax(err) < 200.0
    assert np.mean([e.from_depth.sum() for e in ests]) >= 10
    # The raw MediaPipe run is there for the baselines
    m = ests[0].mediapipe
    assert m.landmarks_px.shape == (33, 2) and m.world_m.shape == (33, 3) and m.visibility.shape == (33,)
    assert np.all(ests[0].confidence > 0.3)


def _disk(shape, centre, r):
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    return (xx - centre[0]) ** 2 + (yy - centre[1]) ** 2 <= r * r


def test_background_and_an_object_in_front_are_not_taken_for_the_body(rendered, tracker_cls):
    src, frames, truth = rendered
    f, t = frames[0], truth[0]
    with tracker_cls(src.intrinsics, static_image_mode=True) as tr:
        tr.plausibility_gate = False     # the lifting itself (the gate after it: test_tracker_depth_gate.py)
        clean = tr.process(f.rgb, f.depth_mm, 0.0)
        px = clean.mediapipe.landmarks_px
        d = f.depth_mm.copy()
        # the wrist's window shows the wall behind (a silhouette edge), the left hip's shows a box 300 mm
        # nearer than the body (an arm or a prop in front of it)
        d[_disk(d.shape, px[mapping.LM["left_wrist"]], 12)] = 3900
        hip = _disk(d.shape, px[mapping.L_HIP], 12)
        d[hip] = np.maximum(d[hip].astype(int) - 300, 1).astype(np.uint16)
        est = tr.process(f.rgb, d, 0.1)
    assert not est.from_depth[J.L_HIP] and "left_hip" in est.info["fallback"]
    # the wrist: the model's fallback, or the forearm's surface just before it (tracker.pose._SEGMENT_T)
    assert "left_wrist" in est.info["fallback"] or "left_wrist" in est.info.get("from_segment", [])
    # a wrist guessed in front of a wall its whole window shows is seen through (tracker.pose._seen_through)
    assert est.info.get("seen_through") == ["LEFT_HAND"] and np.isnan(est.joints_mm[J.L_HAND]).all()
    for j in (J.L_HIP,):
        # the fallback (model geometry on the visible torso) stays near the truth; the corrupted sample would
        # have been ~1 m (wall) or 300 mm (box) off
        assert np.linalg.norm(est.joints_mm[j] - t[j]) < 120.0
        naive = np.linalg.norm(est.joints_mm[j] - clean.joints_mm[j])
        assert naive < 120.0


def test_monocular_mode_gives_metric_joints_from_colour_alone(rendered, tracker_cls):
    src, frames, truth = rendered
    with tracker_cls(None, monocular_hfov_deg=62.7) as tr:        # Kinect v1's colour field of view
        ests = [tr.process(f.rgb, None, f.timestamp_s) for f in frames]
        assert tr.settings()["mode"] == "monocular"
    assert all(e.detected and not e.from_depth.any() for e in ests)
    for e, t in zip(ests, truth):
        # the shape is metric: shoulder width and leg length within 25% of the body's
        for a, b in ((J.L_SHOULDER, J.R_SHOULDER), (J.L_HIP, J.L_FOOT), (J.NECK, J.TORSO)):
            got, want = np.linalg.norm(e.joints_mm[a] - e.joints_mm[b]), np.linalg.norm(t[a] - t[b])
            assert got == pytest.approx(want, rel=0.25)
        # placed in the room: distance to the camera within 15%, performer's left at larger X, head up
        assert e.joints_mm[J.TORSO, 2] == pytest.approx(t[J.TORSO, 2], rel=0.15)
        assert e.joints_mm[J.L_SHOULDER, 0] > e.joints_mm[J.R_SHOULDER, 0]
        assert e.joints_mm[J.HEAD, 1] > e.joints_mm[J.TORSO, 1] > e.joints_mm[J.L_FOOT, 1]


def test_the_locked_performer_is_kept_and_someone_leaving_is_lost(rendered, tracker_cls):
    src, frames, truth = rendered
    f = frames[0]
    with tracker_cls(src.intrinsics, static_image_mode=True, lost_after_s=0.5) as tr:
        a = tr.process(f.rgb, f.depth_mm, 0.0)
        assert a.detected and tr.user_id == 1
        # Someone 1.5 m to the side one frame later: not the locked performer (a jump no one makes in 33 ms)
        shift = 200
        rgb = np.roll(f.rgb, shift, axis=1)
        rgb[:, :shift] = f.rgb[:, :1]
        depth = np.roll(f.depth_mm, shift, axis=1)
        b = tr.process(rgb, depth, 0.033)
        assert not b.detected and "lock" in b.info
        # nobody at all: lost, not extrapolated
        empty = np.full_like(f.rgb, 90)
        c = tr.process(empty, None, 0.3)
        assert not c.detected and np.isnan(c.joints_mm).all() and (c.confidence == 0).all()
        # after lost_after_s the next performer is locked, with a new user id
        d = tr.process(rgb, depth, 1.2)
        assert d.detected and tr.user_id == 2

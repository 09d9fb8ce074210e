"""Monocular lifting (``tracker.monocular``): what each source of information is trusted for.

Pure tests on a synthetic body seen by a pinhole camera (the geometry: bone lengths held over time, depth from
the rays and the lengths, the floor fitted under the ankles with a pitched camera, feet held on it), then real
MediaPipe on frames of the MakeHuman body rendered by real Blender, against baseline (a) of the validation."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from kinect_mocap.core import joints as J
from kinect_mocap.tracker import mapping
from kinect_mocap.tracker import monocular as mono
from kinect_mocap.tracker.pose import Intrinsics, mp_world_to_sensor
from kinect_mocap.validation import tracker_eval as te

INTR = Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
CAM = {"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5}


def _rot_x(deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _pitch(deg):
    """The rotation from the floor frame to the frame of a camera pitched ``deg`` down."""
    return _rot_x(-deg)


def _body(phase: float) -> np.ndarray:
    """(33, 3) landmarks of a walking person in a floor frame (mm; X the performer's left, Y up, Z away from a
    camera they face): ankles 80 mm above the floor (y = 0) when planted, arms and legs swinging with ``phase``."""
    p = np.zeros((33, 3))
    swing = 25.0 * math.sin(phase)                       # degrees
    hip_y, sh_y = 950.0, 1450.0
    for side, sx in ((0, 1.0), (1, -1.0)):               # 0: left, 1: right
        s = swing if side == 0 else -swing
        sh = np.array([sx * 180.0, sh_y, 0.0])
        el = sh + 290.0 * np.array([0.15 * sx, -math.cos(math.radians(s)), math.sin(math.radians(s))])
        wr = el + 250.0 * np.array([0.05 * sx, -math.cos(math.radians(1.6 * s)), math.sin(math.radians(1.6 * s))])
        hp = np.array([sx * 100.0, hip_y, 0.0])
        th = -s
        kn = hp + 430.0 * np.array([0.0, -math.cos(math.radians(th)), math.sin(math.radians(th))])
        bend = max(0.0, -th) * 0.8
        an = kn + 390.0 * np.array([0.0, -math.cos(math.radians(th - bend)), math.sin(math.radians(th - bend))])
        p[[11, 12][side]], p[[13, 14][side]], p[[15, 16][side]] = sh, el, wr
        p[[23, 24][side]], p[[25, 26][side]], p[[27, 28][side]] = hp, kn, an
        for k, d in zip(([17, 19, 21], [18, 20, 22])[side], ([0, -60, 10], [0, -70, -10], [0, -40, -30])):
            p[k] = wr + d
        p[[29, 30][side]] = an + [0, -50, 50]            # heel: behind (away from the camera) and below
        p[[31, 32][side]] = an + [0, -70, -140]          # toes: towards the camera
    head = np.array([0.0, 1650.0, 0.0])
    p[7], p[8] = head + [70, 0, 20], head + [-70, 0, 20]
    for k in (0, 1, 2, 3, 4, 5, 6, 9, 10):
        p[k] = head + [0.0, 20.0 - 8.0 * k, -90.0]
    # the lower ankle stands on the floor
    p[:, 1] -= min(p[27, 1], p[28, 1]) - 80.0
    return p


def _camera_view(body_floor, root_xz, pitch_deg=0.0, height=900.0):
    """Floor-frame landmarks placed at root (x, z) -> camera frame (sensor mm: X right, Y up, Z away), the
    camera ``height`` above the floor and pitched down by ``pitch_deg``."""
    world = body_floor + [root_xz[0], -height, root_xz[1]]
    return world @ _pitch(pitch_deg).T


def _mediapipe(points_cam, rng=None, scale=1.0, depth_noise=0.0):
    """What MediaPipe would report for these camera-frame landmarks: exact 2D, world landmarks in metres around
    the hips with an optional size error (``scale``) and noise in their relative depth."""
    px = np.stack([INTR.cx + INTR.fx * points_cam[:, 0] / points_cam[:, 2],
                   INTR.cy - INTR.fy * points_cam[:, 1] / points_cam[:, 2]], axis=1)
    rel = points_cam - 0.5 * (points_cam[23] + points_cam[24])
    if depth_noise:
        rel = rel + np.c_[np.zeros((33, 2)), rng.normal(0, depth_noise, 33)]
    rel = rel * scale / 1000.0
    world = np.stack([rel[:, 0], -rel[:, 1], rel[:, 2]], axis=1)
    return SimpleNamespace(detected=True, landmarks_px=px, world_m=world, visibility=np.ones(33))


def _lift(lifter, mp):
    info = {}
    return lifter.lift(mp, mp_world_to_sensor(mp.world_m), INTR, info), info


def test_lengths_are_held_so_the_distance_does_not_wobble_with_the_model_size():
    """World landmarks whose size wobbles +-8% frame to frame: baseline (a) moves the body along the rays by the
    same share of the distance, the lift keeps the lengths (running median: this model's errors are symmetric,
    MediaPipe's are not, hence the default 70th percentile) and the distance."""
    rng = np.random.default_rng(0)
    lifter = mono.MonocularLifter(mapping_offsets=None, floor=False, length_percentile=50.0)
    err_lift, err_a, arm = [], [], []
    for i in range(60):
        truth = _camera_view(_body(0.3 * i), (100.0, 3000.0))
        mp = _mediapipe(truth, rng, scale=1.0 + 0.08 * math.sin(1.7 * i), depth_noise=15.0)
        pts, _ = _lift(lifter, mp)
        shape = mp_world_to_sensor(mp.world_m)
        placed_a = shape + te.fit_translation(shape, mp.landmarks_px, mp.visibility, CAM)
        if i >= 10:
            hips = [23, 24]
            err_lift.append(abs(pts[hips, 2].mean() - truth[hips, 2].mean()))
            err_a.append(abs(placed_a[hips, 2].mean() - truth[hips, 2].mean()))
            arm.append(np.linalg.norm(pts[11] - pts[13]))
    assert np.mean(err_a) > 100.0                     # ~ 5% of 3 m
    assert np.mean(err_lift) < 0.25 * np.mean(err_a)
    # the held upper-arm length: steady (the model's wobbles by +-8%) and the true one (290 mm) within 3%
    assert np.std(arm) < 4.0 and np.mean(arm) == pytest.approx(290.0, rel=0.03)


def test_the_rays_carry_the_2d_and_the_lengths_fix_the_depth_that_the_model_gets_wrong():
    """Relative depths that are noisy (40 mm) give a worse skeleton placed rigidly (a) than on the rays at the
    held lengths; every solved landmark stays on its pixel's ray."""
    rng = np.random.default_rng(1)
    lifter = mono.MonocularLifter(mapping_offsets=None, floor=False, length_percentile=50.0)
    e_lift, e_a = [], []
    for i in range(40):
        truth = _camera_view(_body(0.4 * i), (-200.0, 2600.0))
        mp = _mediapipe(truth, rng, depth_noise=40.0)
        pts, _ = _lift(lifter, mp)
        shape = mp_world_to_sensor(mp.world_m)
        placed_a = shape + te.fit_translation(shape, mp.landmarks_px, mp.visibility, CAM)
        proj = np.stack([INTR.cx + INTR.fx * pts[:, 0] / pts[:, 2], INTR.cy - INTR.fy * pts[:, 1] / pts[:, 2]], 1)
        assert np.abs(proj[mono.SOLVED] - mp.landmarks_px[mono.SOLVED]).max() < 3.0
        tj, lj, aj = (mapping.map_points(x) for x in (truth, pts, placed_a))
        e_lift.append(np.linalg.norm(lj - tj, axis=1).mean())
        e_a.append(np.linalg.norm(aj - tj, axis=1).mean())
    assert np.mean(e_lift) < 0.85 * np.mean(e_a), (np.mean(e_lift), np.mean(e_a))


def test_lengths_are_held_above_the_median_as_a_model_that_flattens_depth_shortens_bones():
    """MediaPipe's world landmarks flatten depth: a bone pointing at the camera comes out short. A model whose
    relative depths are 0.6 of the truth: the held upper-arm length (70th percentile) is nearer the true one
    than the median of the model's lengths."""
    rng = np.random.default_rng(6)
    lifter = mono.MonocularLifter(mapping_offsets=None, floor=False)
    for i in range(60):
        truth = _camera_view(_body(0.25 * i), (0.0, 3000.0))
        rel = truth - 0.5 * (truth[23] + truth[24])
        flat = 0.5 * (truth[23] + truth[24]) + rel * [1.0, 1.0, 0.6]
        mp = _mediapipe(flat, rng)
        mp.landmarks_px = _mediapipe(truth, rng).landmarks_px
        _lift(lifter, mp)
    model = lifter._lengths[:lifter._n_lengths]
    k = [n for n, e in enumerate(mono.EDGES) if tuple(e) == (11, 13)][0]
    held = np.percentile(model[:, k], lifter.length_percentile)
    assert abs(held - 290.0) < abs(np.median(model[:, k]) - 290.0)
    assert held == pytest.approx(290.0, rel=0.03)


def _bow(points, deg):
    """The upper body (everything above the hips) turned ``deg`` about the hips' axis, towards the camera."""
    hips = 0.5 * (points[23] + points[24])
    up = np.zeros(33, bool)
    up[:23] = True
    out = points.copy()
    out[up] = (points[up] - hips) @ _rot_x(deg).T + hips
    return out


def test_a_long_bow_does_not_shorten_the_held_torso():
    """A performer who bows 60 degrees towards the camera and stays bowed, seen by a model that flattens depth
    (relative depths 0.6 of the truth: its torso comes out 20% short while bowed): the torso's held length is
    taken from the frames where the model has it across the image plane, so it stays the upright one, and the
    lift leans the torso as far as the truth; holding the 70th percentile of every frame, it shrinks."""
    rng = np.random.default_rng(7)
    lifters = {"tilt": mono.MonocularLifter(mapping_offsets=None, floor=False),
               "all": mono.MonocularLifter(mapping_offsets=None, floor=False, length_max_tilt=1.0)}
    k = [n for n, e in enumerate(mono.EDGES) if tuple(e) == (11, 23)][0]
    lean = {name: [] for name in lifters}
    true_lean = []
    for i in range(120):
        truth = _camera_view(_bow(_body(0.0), min(60.0, 6.0 * max(0, i - 10))), (0.0, 2800.0))
        rel = truth - 0.5 * (truth[23] + truth[24])
        mp = _mediapipe(0.5 * (truth[23] + truth[24]) + rel * [1.0, 1.0, 0.6], rng)
        mp.landmarks_px = _mediapipe(truth, rng).landmarks_px
        if i >= 40:
            d = truth[11] - truth[23]
            true_lean.append(math.degrees(math.atan2(-d[2], d[1])))
        for name, lifter in lifters.items():
            pts, _ = _lift(lifter, mp)
            if i >= 40:
                d = pts[11] - pts[23]
                lean[name].append(math.degrees(math.atan2(-d[2], d[1])))
    true_len = np.linalg.norm(_body(0.0)[11] - _body(0.0)[23])
    held = {name: lifter._bone_lengths(mp_world_to_sensor(mp.world_m))[k] for name, lifter in lifters.items()}
    assert held["tilt"] == pytest.approx(true_len, rel=0.03)
    assert held["all"] < 0.9 * true_len
    err = {name: np.mean(np.abs(np.subtract(v, true_lean))) for name, v in lean.items()}
    assert err["tilt"] < 3.0 and err["all"] > 2 * err["tilt"], (err, np.mean(true_lean))


def test_a_forearm_the_model_makes_too_long_is_held_at_the_length_the_2d_shows():
    """World landmarks whose forearms are 12% too long (MediaPipe's are, against its own 2D, on the tune
    split): the held forearm is capped (eased in over ``cap_ramp`` frames) at the longest the solved 2D has
    shown it, so it ends near the true 250 mm, and the wrists' depth error is smaller than with the model's
    length."""
    rng = np.random.default_rng(8)
    lifters = {"cap": mono.MonocularLifter(mapping_offsets=None, floor=False),
               "model": mono.MonocularLifter(mapping_offsets=None, floor=False, cap_groups=())}
    k = [n for n, e in enumerate(mono.EDGES) if tuple(e) == (13, 15)][0]
    err = {name: [] for name in lifters}
    for i in range(60):
        truth = _camera_view(_body(0.3 * i), (0.0, 3000.0))
        long = truth.copy()
        for el, wr in ((13, 15), (14, 16)):
            long[wr] = truth[el] + 1.12 * (truth[wr] - truth[el])
        mp = _mediapipe(long, rng, depth_noise=10.0)
        mp.landmarks_px = _mediapipe(truth, rng).landmarks_px
        for name, lifter in lifters.items():
            pts, _ = _lift(lifter, mp)
            if i >= 20:
                err[name].append(np.abs(pts[[15, 16], 2] - truth[[15, 16], 2]).mean())
    held = {name: lifter._bone_lengths(mp_world_to_sensor(mp.world_m))[k] for name, lifter in lifters.items()}
    assert held["cap"] == pytest.approx(250.0, rel=0.05)
    assert held["model"] > 1.08 * 250.0
    assert np.mean(err["cap"]) < 0.8 * np.mean(err["model"]), {n: np.mean(v) for n, v in err.items()}


def test_fit_plane_recovers_a_pitched_floor_under_feet_in_the_air_and_a_level_one_on_the_spot():
    rng = np.random.default_rng(2)
    n = _pitch(12.0) @ [0.0, 1.0, 0.0]                       # the floor's normal seen by a camera pitched 12 deg
    xz = np.c_[rng.uniform(-800, 800, 300), np.zeros(300), rng.uniform(2000, 5000, 300)]
    # points on the plane n . p = -900 (plus noise), a third of them lifted (a foot in the air)
    base = xz.copy()
    base[:, 1] = (-900.0 - n[0] * xz[:, 0] - n[2] * xz[:, 2]) / n[1]
    pts = base + rng.normal(0, 8, base.shape)
    pts[::3, 1] += rng.uniform(80, 400, len(pts[::3]))
    a, b, c = mono.fit_plane(pts)
    got = np.array([-a, 1.0, -b]) / math.sqrt(a * a + b * b + 1)
    assert math.degrees(math.acos(got @ n)) < 1.0
    # a performer on one spot placed at a wobbling distance (80 mm along the rays): the ankles smeared along
    # their rays would fit a plane tilted 17 degrees to contain them; the height there is right and the plane level
    spot = np.c_[rng.normal(0, 40, 200), np.full(200, -800.0), np.full(200, 2600.0)]
    spot[:, 1] += rng.normal(0, 5, 200)
    spot *= (1.0 + rng.normal(0, 80, 200) / 2600.0)[:, None]
    a, b, c = mono.fit_plane(spot)
    assert abs(a) < 0.05 and abs(b) < 0.05 and b * 2600 + c == pytest.approx(-800, abs=15)
    naive = np.linalg.lstsq(np.c_[spot[:, 0], spot[:, 2], np.ones(200)], spot[:, 1], rcond=None)[0]
    assert abs(naive[1]) > 0.2                               # what an unweighted least-squares plane does
    assert mono.fit_plane(np.full((3, 3), 1.0)) is None


def test_feet_on_a_floor_seen_by_a_pitched_camera_fix_the_depth_of_a_stride_the_model_gets_wrong():
    """A walk towards a camera pitched 10 deg down, the model putting both feet 200 mm behind where they are (as
    MediaPipe's world landmarks do for a stride towards the camera): the floor is fitted under the ankles from
    the frames so far, its normal and height right, and the planted ankle's depth comes from it."""
    rng = np.random.default_rng(3)
    # (every frame's lengths: the model's feet moved 200 mm back make its least tilted shins the short ones)
    on = mono.MonocularLifter(mapping_offsets=None, floor_after=20, length_max_tilt=1.0)
    off = mono.MonocularLifter(mapping_offsets=None, floor=False, length_max_tilt=1.0)
    e_on, e_off, contact = [], [], 0
    for i in range(80):
        truth = _camera_view(_body(0.35 * i), (0.0, 4200.0 - 25.0 * i), pitch_deg=10.0)
        mp = _mediapipe(truth, rng, depth_noise=10.0)
        shape_cam = truth.copy()
        shape_cam[[27, 28, 29, 30, 31, 32]] += _pitch(10.0) @ [0.0, 0.0, 200.0]   # behind, level
        mp_bad = _mediapipe(shape_cam, rng, depth_noise=10.0)
        mp_bad.landmarks_px = mp.landmarks_px                    # the 2D stays right
        p_on, info = _lift(on, mp_bad)
        p_off, _ = _lift(off, mp_bad)
        if i >= 30:
            lower = 27 if (truth[27] @ _pitch(10.0))[1] < (truth[28] @ _pitch(10.0))[1] else 28
            e_on.append(abs(p_on[lower, 2] - truth[lower, 2]))
            e_off.append(abs(p_off[lower, 2] - truth[lower, 2]))
            contact += lower in info["monocular"]["contact"]
    assert on.floor is not None and on.ankle_plane is not None
    point, normal = on.floor
    true_n = _pitch(10.0) @ [0.0, 1.0, 0.0]
    assert math.degrees(math.acos(np.clip(normal @ true_n, -1, 1))) < 3.0
    # the ground: 900 mm below the camera along the floor's normal (the toes, 70 mm below the planted ankle,
    # are 10 mm above it)
    assert point @ true_n == pytest.approx(-890.0, abs=25.0)
    assert contact >= 0.8 * len(e_on)
    assert np.mean(e_on) < 0.5 * np.mean(e_off), (np.mean(e_on), np.mean(e_off))


def test_reset_forgets_the_performer():
    rng = np.random.default_rng(4)
    lifter = mono.MonocularLifter(floor_after=10, mapping_offsets=None)
    for i in range(15):
        _lift(lifter, _mediapipe(_camera_view(_body(0.3 * i), (0.0, 3000.0)), rng))
    assert lifter.floor is not None
    lifter.reset()
    assert lifter.floor is None and lifter.ankle_plane is None
    # a smaller performer next: the held lengths are theirs from the first frame
    pts, _ = _lift(lifter, _mediapipe(_camera_view(0.8 * _body(0.0), (0.0, 3000.0)), rng))
    assert np.linalg.norm(pts[11] - pts[12]) == pytest.approx(0.8 * 360.0, rel=0.02)


def test_the_mapping_offsets_move_the_torso_joints_in_the_body_frame():
    """The measured offsets act in the performer's own frame: a performer turned 180 degrees has them mirrored in
    the camera's frame; the limbs are untouched."""
    rng = np.random.default_rng(5)
    raw, mapped = mono.MonocularLifter(mapping_offsets=None), mono.MonocularLifter()
    for yaw in (0.0, 180.0):
        c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
        body = _body(0.0) @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]).T
        mp = _mediapipe(_camera_view(body, (0.0, 3000.0)), rng)
        a, _ = _lift(raw, mp)
        b, _ = _lift(mapped, mp)
        d = b - a
        ears_z = mono.MONOCULAR_MAPPING_MM["ears"][2]
        # facing the camera the body's back is +Z (away): ears move away; turned round, towards the camera
        assert d[7, 2] == pytest.approx(ears_z if yaw == 0 else -ears_z, abs=10)
        assert np.allclose(d[[13, 14, 15, 16, 25, 26, 27, 28]], 0.0)


def test_the_monocular_neck_leans_back_from_the_nose_and_keeps_the_rows_translation_invariant():
    """NECK in the monocular weights: the shoulders' and ears' midpoints and the nose, summing to 1 (a moved
    body moves its joints with it); a head nodding forward (the nose down and towards the camera) moves NECK
    the other way, where mapping.py's fixed row (ears and shoulders only) does not move it at all; every other
    row but TORSO (halfway to NECK) is mapping.py's; NECK's confidence is still the ears' and shoulders'."""
    w = mono.MONOCULAR_WEIGHTS
    assert np.allclose(w.sum(1), 1.0)
    others = [j for j in range(J.JOINT_COUNT) if j not in (J.NECK, J.TORSO)]
    assert np.array_equal(w[others], mapping.WEIGHTS[others])
    body = _camera_view(_body(0.0), (0.0, 3000.0))
    shifted = body + [100.0, -50.0, 400.0]
    assert np.allclose(mapping.map_points(shifted, w), mapping.map_points(body, w) + [100.0, -50.0, 400.0])
    nod = body.copy()
    nod[mapping.NOSE] += [0.0, -40.0, -60.0]           # the nose down and towards the camera (-Z)
    moved = mapping.map_points(nod, w)[J.NECK] - mapping.map_points(body, w)[J.NECK]
    assert moved[1] > 0 and moved[2] > 0                # NECK up and back (away from the camera)
    fixed = mapping.WEIGHTS
    assert np.allclose(mapping.map_points(nod, fixed)[J.NECK], mapping.map_points(body, fixed)[J.NECK])
    vis = np.ones(33)
    vis[mapping.NOSE] = 0.1
    assert mapping.map_confidence(vis, w)[J.NECK] == 1.0
    vis[mapping.L_EAR] = 0.2
    assert mapping.map_confidence(vis, w)[J.NECK] == pytest.approx(0.2)


def test_only_a_colour_only_tracker_takes_the_monocular_weights():
    pytest.importorskip("mediapipe")
    from kinect_mocap.tracker.pose import PoseTracker
    with PoseTracker(None) as mono_tr, PoseTracker(INTR) as depth_tr, \
            PoseTracker(None, weights=mapping.WEIGHTS) as chosen:
        assert mono_tr.weights is mono.MONOCULAR_WEIGHTS
        assert depth_tr.weights is mapping.WEIGHTS
        assert np.array_equal(chosen.weights, mapping.WEIGHTS)


# -- real MediaPipe on rendered frames -----------------------------------------------------------

@pytest.fixture(scope="module")
def walk_frames(tmp_path_factory):
    """16 frames of the MakeHuman body rendered by real Blender (colour only), the DEV clip "bye": standing."""
    import json

    from tracker_fixtures import render_folder
    folder = render_folder(tmp_path_factory, "mono", frames=16, depth=False, every=4)   # skips without bpy
    cv2 = pytest.importorskip("cv2")
    rows = [ln.split() for ln in (folder / "rgb.txt").read_text().splitlines() if ln and not ln.startswith("#")]
    rgb = [np.ascontiguousarray(cv2.imread(str(folder / f), cv2.IMREAD_COLOR)[..., ::-1]) for _, f in rows]
    truth = json.loads((folder / "truth.json").read_text())
    cam = json.loads((folder / "camera.json").read_text())
    return rgb, [float(t) for t, _ in rows], truth, cam


@pytest.mark.blender   # renders its frames in Blender
def test_real_mediapipe_monocular_beats_the_world_landmarks_placed_by_their_2d_fit(walk_frames):
    """The tracker in monocular mode on rendered frames against baseline (a) of the validation on the same
    MediaPipe results: a lower aligned error and bone direction error, lengths held, each solved landmark
    on its pixel's ray, and a floor under the feet where the rendered floor is."""
    pytest.importorskip("mediapipe")
    from kinect_mocap.tracker.pose import PoseTracker
    rgb, times, truth, cam = walk_frames
    hfov = math.degrees(2 * math.atan(cam["width"] / 2 / cam["fx"]))
    ests, base = [], []
    with PoseTracker(None, monocular_hfov_deg=hfov) as tr:
        tr._monocular = mono.MonocularLifter(floor_after=8)      # a floor within this short clip
        for frame, t in zip(rgb, times):
            e = tr.process(frame, None, t)
            ests.append(e)
            base.append(te.baselines(e.mediapipe, None, cam, mapping.WEIGHTS)["world_2d"])   # as validated
        floor = tr.floor
    assert all(e.detected for e in ests)
    pos = np.asarray(truth["positions_mm"], float)
    ours = np.array([e.joints_mm for e in ests])
    iv = np.ones(len(pos), bool)
    f_ours, f_base = te.take_figures(ours, pos, iv), te.take_figures(np.array(base), pos, iv)
    assert f_ours["aligned_mm"] < 0.9 * f_base["aligned_mm"], (f_ours["aligned_mm"], f_base["aligned_mm"])
    assert f_ours["direction_deg"] < 0.9 * f_base["direction_deg"]
    # lengths held: forearms and shins (no mapping offsets there) steadier than the world landmarks' own
    lm = np.array([e.landmarks_mm for e in ests])
    world = np.array([mp_world_to_sensor(e.mediapipe.world_m) for e in ests])
    for a, b in ((13, 15), (14, 16), (25, 27), (26, 28)):
        ours_len, world_len = (np.linalg.norm(x[4:, a] - x[4:, b], axis=1) for x in (lm, world))
        assert np.std(ours_len) < 0.75 * np.std(world_len)        # measured 0.2 (forearms) to 0.6 (shins)
    # on the rays: solved landmarks (before the torso's mapping offsets: elbows, wrists, knees, ankles)
    for e in ests:
        k = np.array([13, 14, 15, 16, 25, 26, 27, 28])
        p = e.landmarks_mm[k]
        proj = np.stack([cam["cx"] + cam["fx"] * p[:, 0] / p[:, 2], cam["cy"] - cam["fy"] * p[:, 1] / p[:, 2]], 1)
        seen = e.mediapipe.visibility[k] > 0.5
        assert np.abs(proj - e.mediapipe.landmarks_px[k])[seen].max() < 6.0
    # the floor: level (the render's camera is) and at the rendered floor's height, within the scale error
    assert floor is not None
    point, normal = floor
    assert math.degrees(math.acos(np.clip(normal[1], -1, 1))) < 8.0
    true_h = np.dot(truth["floor_point_mm"], truth["floor_normal"])
    assert point @ normal == pytest.approx(true_h, abs=0.1 * abs(true_h))
    assert any(e.info["monocular"]["contact"] for e in ests[8:])
    # the monocular NECK row: the bones through NECK (spine, neck, collar bones) point closer to the rendered
    # body's than with mapping.py's fixed fractions on the same landmarks
    assert tr.weights is mono.MONOCULAR_WEIGHTS
    fixed = mapping.map_points(lm, mapping.WEIGHTS)
    assert np.allclose(np.delete(ours, [J.NECK, J.TORSO], 1), np.delete(fixed, [J.NECK, J.TORSO], 1))

    def neck_bones_deg(pred):
        s, r, t = te.similarity_align(pred, pos)
        a = te.apply_similarity(pred, s, r, t)
        errs = []
        for j in (J.HEAD, J.TORSO, J.L_SHOULDER, J.R_SHOULDER):
            u, v = a[:, j] - a[:, J.NECK], pos[:, j] - pos[:, J.NECK]
            cos = np.sum(u * v, 1) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
            errs.append(np.degrees(np.arccos(np.clip(cos, -1, 1))).mean())
        return float(np.mean(errs))
    assert neck_bones_deg(ours) < neck_bones_deg(fixed)


def test_a_group_depth_sigma_keeps_the_upper_arms_at_the_models_depth_where_a_long_held_length_would_tip_them():
    """The world landmarks' upper arms are 12% too long in the image plane (so the held length is too long) but
    their depth is right. On the rays, a too-long bone near the image plane must tip in depth by
    sqrt(L^2 - L2d^2); with its own depth sigma (``depth_sigma_groups={4: 30}``, the upper arms) it stays near
    the model's depth. Off by default (``DEPTH_SIGMA_GROUPS``: not borne out on the held-out clips)."""
    assert mono.DEPTH_SIGMA_GROUPS == {}
    assert mono.EDGE_GROUPS[4] == ((11, 13), (12, 14))

    def run(**kw):
        lifter = mono.MonocularLifter(mapping_offsets=None, floor=False, length_percentile=50.0, **kw)
        err = []
        for i in range(40):
            truth = _camera_view(_body(0.3 * i), (50.0, 2800.0))
            mp = _mediapipe(truth)
            world = mp.world_m.copy()
            for sh, el, wr in ((11, 13, 15), (12, 14, 16)):
                grow = 0.12 * (world[el, :2] - world[sh, :2])
                world[[el, wr], :2] += grow            # the forearm and hand ride along
            mp.world_m = world
            pts, _ = _lift(lifter, mp)
            if i >= 10:
                for sh, el in ((11, 13), (12, 14)):
                    err.append(abs((pts[el, 2] - pts[sh, 2]) - (truth[el, 2] - truth[sh, 2])))
        return np.mean(err)

    held, default = run(depth_sigma_groups={4: 30.0}), run()
    assert held < 0.6 * default, (held, default)
    assert mono.MonocularLifter(depth_sigma_groups={4: 30.0}).settings()["depth_sigma_groups_mm"] == \
        {"11:13-12:14": 30.0}
    assert mono.MonocularLifter().settings()["depth_sigma_groups_mm"] == {}

"""The tracker validation's measurements: similarity alignment, the three naive baselines, the figures
and the bars; and one real run of MediaPipe + tracker + baselines on frames rendered by real Blender."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import shared_path
from kinect_mocap.core import joints
from kinect_mocap.validation import tracker_eval as te

CAM = {"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480, "depth_scale": 5000.0}


def _rotation(axis, deg):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = math.radians(deg)
    return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * k @ k


def test_similarity_alignment_recovers_scale_rotation_and_translation():
    rng = np.random.default_rng(0)
    truth = rng.normal(size=(20, 15, 3)) * 300 + [0, 0, 2500]
    r = _rotation([1, 2, 3], 25)
    pred = (truth - [10, 20, 30]) @ r.T * 0.8
    pred[3, 4] = np.nan
    s, rr, t = te.similarity_align(pred, truth)
    back = te.apply_similarity(pred, s, rr, t)
    assert s == pytest.approx(1 / 0.8, rel=1e-9)
    assert np.nanmax(np.abs(back - truth)) < 1e-6


def _mediapipe_of(landmarks_mm, visibility=None):
    """A MediaPipeResult-like record of a body whose 33 landmarks are ``landmarks_mm`` (sensor mm)."""
    px = np.stack([CAM["cx"] + CAM["fx"] * landmarks_mm[:, 0] / landmarks_mm[:, 2],
                   CAM["cy"] - CAM["fy"] * landmarks_mm[:, 1] / landmarks_mm[:, 2]], axis=1)
    centre = 0.5 * (landmarks_mm[23] + landmarks_mm[24])
    rel = (landmarks_mm - centre) / 1000.0
    world = np.stack([rel[:, 0], -rel[:, 1], rel[:, 2]], axis=1)   # MediaPipe axes: y down
    vis = np.ones(33) if visibility is None else visibility
    return SimpleNamespace(detected=True, landmarks_px=px, world_m=world, visibility=vis)


def test_baselines_are_exact_on_a_perfect_model_and_depth_and_differ_as_designed():
    pytest.importorskip("mediapipe")
    from kinect_mocap.tracker.mapping import WEIGHTS, map_points
    rng = np.random.default_rng(2)
    lms = rng.normal(size=(33, 3)) * [250, 500, 60] + [100, 0, 2600]
    mp = _mediapipe_of(lms)
    truth = map_points(lms, WEIGHTS)
    # A depth image that reads each landmark's own depth around its pixel.
    depth = np.zeros((480, 640), np.uint16)
    for (u, v), z in zip(mp.landmarks_px, lms[:, 2]):
        ui, vi = int(round(u)), int(round(v))
        depth[max(vi - 2, 0):vi + 3, max(ui - 2, 0):ui + 3] = int(round(z))
    out = te.baselines(mp, depth, CAM, WEIGHTS)
    assert np.allclose(out["world_2d"], truth, atol=1e-6)       # the 2D fit finds the true translation
    # (b) reads the depth at the rounded pixel, so it is off by the rounding only (and where windows overlap)
    assert np.nanmedian(np.linalg.norm(out["depth_5x5"] - truth, axis=1)) < 15
    assert np.nanmedian(np.linalg.norm(out["world_on_depth"] - truth, axis=1)) < 15
    # Without depth only (a) exists.
    mono = te.baselines(mp, None, CAM, WEIGHTS)
    assert np.isnan(mono["depth_5x5"]).all() and np.isfinite(mono["world_2d"]).all()
    # A wrong world scale moves (a) along the rays (a depth error) but (c) keeps the depth's placement.
    mp.world_m = mp.world_m * 1.3
    scaled = te.baselines(mp, depth, CAM, WEIGHTS)
    err_a = np.linalg.norm(scaled["world_2d"] - truth, axis=1).mean()
    err_c = np.linalg.norm(scaled["world_on_depth"] - truth, axis=1).mean()
    assert err_a > 300 and err_c < err_a / 3
    # An undetected frame gives NaN for all three.
    none = te.baselines(SimpleNamespace(detected=False), depth, CAM, WEIGHTS)
    assert all(np.isnan(v).all() for v in none.values())


def test_take_figures_and_bars():
    rng = np.random.default_rng(3)
    truth = rng.normal(size=(40, 15, 3)) * 300 + [0, 0, 2500]
    in_view = np.ones(40, bool)
    in_view[:5] = False
    good = truth + rng.normal(size=truth.shape) * 10
    bad = truth * 1.1 + rng.normal(size=truth.shape) * 40 + [0, 0, 200]
    good[10] = np.nan                                    # one missed frame (in view)
    fg = te.take_figures(good, truth, in_view)
    fb = te.take_figures(bad, truth, in_view)
    assert fg["detection"] == pytest.approx(34 / 35)
    assert fg["aligned_mm"] < 25 and fg["absolute_mm"] < 25
    assert fb["absolute_mm"] > 200 > fb["aligned_mm"]    # the alignment removes the scale and offset
    assert fg["p999_mm"] > fg["aligned_mm"]
    methods = {"depth": {"tracker": te.pooled([fg]), "world_2d": te.pooled([fb]), "depth_5x5": te.pooled([fb]),
                         "world_on_depth": te.pooled([fb])},
               "monocular": {"tracker": te.pooled([fb]), "world_2d": te.pooled([fb])}}
    b = te.bars(methods)
    assert b["depth"]["aligned_mm"]["met"] and b["depth"]["absolute_mm"]["met"]
    assert not b["depth"]["detection"]["met"]             # 97 % < 99 %
    assert not b["monocular"]["aligned_mm"]["met"]        # same as (a): ratio 1 > 0.8
    assert b["monocular"]["aligned_mm"]["ratio"] == pytest.approx(1.0)
    assert "| depth | aligned_mm |" in te.bars_table(b)


def test_tracker_and_baselines_on_rendered_frames(blender, tmp_path):
    """Real MediaPipe on real Blender renders: the tracker and the baselines run, and the figures say
    what depth buys (the depth-lifted methods know the distance; (a) has to guess it)."""
    pytest.importorskip("mediapipe")
    from kinect_mocap.blender import render_people
    folder = tmp_path / "take"
    render_people.render_tum(folder, frames=3, every=15, shared_data=shared_path(), seed=1)
    run = te.track_folder(folder)
    truth = run["truth"]["positions_mm"]
    res = run["results"]
    assert run["detected"]["depth"].all() and run["detected"]["monocular"].all()
    # the tracker's detection is its own flag, as in the validation (a track's first frame has no limbs:
    # tracker.plausibility's settling)
    figs = {k: te.take_figures(res["depth"][k], truth, run["truth"]["in_view"],
                               run["detected"]["depth"] if k == "tracker" else None) for k in te.METHODS}
    assert figs["tracker"]["detection"] == 1.0
    assert figs["tracker"]["absolute_mm"] < 150
    assert figs["world_on_depth"]["absolute_mm"] < 200
    assert np.isfinite(res["monocular"]["world_2d"]).all()
    assert run["from_depth"].shape == (3, 15) and run["from_depth"].mean() > 0.5   # a frontal body: depth seen
    assert np.isnan(res["monocular"]["depth_5x5"]).all()
    # the torso of every depth-lifted method is within a body's depth of the truth
    for k in ("tracker", "world_on_depth"):
        assert np.all(np.abs(res["depth"][k][:, joints.TORSO, 2] - truth[:, joints.TORSO, 2]) < 250)


def test_paired_figures_compare_on_the_joint_frames_both_reported():
    rng = np.random.default_rng(4)
    truth = rng.normal(size=(30, 15, 3)) * 300 + [0, 0, 2500]
    tracker = truth + rng.normal(size=truth.shape) * 5
    tracker[:10] += 400.0 * rng.normal(size=(10, 15, 3))  # the tracker is bad on the first ten frames...
    baseline = truth + rng.normal(size=truth.shape) * 20
    baseline[:10] = np.nan                                 # ...which the baseline does not report
    ft, fb = te.paired_figures(tracker, baseline, truth, np.ones(30, bool))
    alone = te.take_figures(tracker, truth, np.ones(30, bool))
    assert ft["coverage"] == fb["coverage"] == pytest.approx(20 / 30)
    assert ft["absolute_mm"] < fb["absolute_mm"] < alone["absolute_mm"]
    pair = {"depth": {b: {"tracker": te.pooled([ft]), "baseline": te.pooled([fb])} for b in te.BASELINES}}
    methods = {"depth": {"tracker": te.pooled([alone]), **{b: te.pooled([fb]) for b in te.BASELINES}}}
    assert te.bars(methods, pair)["depth"]["absolute_mm"]["met"]       # judged on the common frames
    assert not te.bars(methods)["depth"]["absolute_mm"]["met"]         # not against the tracker's bad frames

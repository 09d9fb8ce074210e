"""The monocular lift's limb-direction prior (``tracker.limb_prior``, ``MonocularLifter(limb_prior_weight=...)``):
the body-frame directions and their mirror images, the fit, the shipped constants as the tool writes them, and
the prior's pull on limbs whose world-landmark depth is wrong. Off by default (docs/open_tracker.md: it did not
hold out)."""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from kinect_mocap.tracker import limb_prior as lp
from kinect_mocap.tracker import monocular as mono
from test_tracker_monocular import _body, _camera_view, _lift, _mediapipe

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"


def _mirror(points):
    """The same body performed mirror-wise: left and right landmarks swapped, x negated."""
    swap = np.arange(33)
    for a, b in ((1, 4), (2, 5), (3, 6), (7, 8), (9, 10), (11, 12), (13, 14), (15, 16), (17, 18), (19, 20),
                 (21, 22), (23, 24), (25, 26), (27, 28), (29, 30), (31, 32)):
        swap[a], swap[b] = b, a
    return points[swap] * np.array([-1.0, 1.0, 1.0])


def test_directions_are_unit_vectors_in_the_body_frame_and_mirror_as_mirrored_says():
    rot = np.array([[math.cos(0.7), 0, math.sin(0.7)], [0, 1, 0], [-math.sin(0.7), 0, math.cos(0.7)]])
    p = _body(0.9)
    d = lp.directions(p)
    assert d.shape == (8, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    # the body frame moves with the body: turned and moved, the same directions
    np.testing.assert_allclose(lp.directions(p @ rot.T + [300.0, -50.0, 2500.0]), d, atol=1e-9)
    # at this phase the left upper arm hangs down swung back (away from the camera it faces: +z, out of the
    # back), the right one forward
    assert d[0, 1] < -0.8 and d[0, 2] > 0 > d[4, 2]
    np.testing.assert_allclose(lp.directions(_mirror(p)), lp.mirrored(d), atol=1e-9)
    np.testing.assert_allclose(lp.mirrored(lp.mirrored(d)), d)


def test_the_fit_is_mirror_symmetric_and_its_blocks_keep_only_what_they_name():
    dirs = np.stack([lp.directions(_body(0.3 * i)) for i in range(50)])
    mean, cov = lp.fit(dirs)
    np.testing.assert_allclose(lp.mirrored(mean.reshape(8, 3)).ravel(), mean, atol=1e-12)
    assert np.allclose(cov, cov.T) and np.linalg.eigvalsh(cov).min() > 0
    # z of the left upper arm (2) with its forearm's (5): together; with the left thigh's (8): against
    assert cov[2, 5] > 1e-3 and cov[2, 8] < -1e-3
    _, limb = lp.fit(dirs, blocks="limb")
    assert limb[2, 5] == cov[2, 5] and limb[2, 8] == 0.0
    _, bone = lp.fit(dirs, blocks="bone")
    assert bone[2, 5] == 0.0 and bone[2, 1] == cov[2, 1]
    w = lp.whitener(cov)
    np.testing.assert_allclose(w.T @ w, np.linalg.inv(cov), rtol=1e-6, atol=1e-6)


@pytest.mark.skipif(not (DATA / "bvh" / "bandai_namco").is_dir(), reason="needs ../shared/data")
def test_the_shipped_prior_is_what_the_tool_writes_and_no_held_out_clip_trains_it():
    spec = importlib.util.spec_from_file_location("fit_limb_prior", ROOT / "tools" / "fit_limb_prior.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    from kinect_mocap.validation import tracker_validation as tv
    held = {Path(c).stem for c, *_ in tv.HELD_OUT_CMU + tv.HELD_OUT_BANDAI}
    assert not held & {Path(c).stem for c in tool.TRAIN}
    assert all(c.startswith("bandai_namco/") for c in tool.TRAIN)
    assert tool.OUT.read_text() == tool.render(*tool.fit_on(DATA))


def test_the_prior_is_off_by_default_and_the_shipped_one_loads():
    assert mono.MonocularLifter()._prior is None
    lifter = mono.MonocularLifter(limb_prior_weight=0.5, limb_prior_dof=24.0)
    mean, white = lifter._prior
    assert mean.shape == (24,) and white.shape == (24, 24) and np.isfinite(white).all()
    assert lifter.settings()["limb_prior_weight"] == 0.5


def test_a_prior_learned_on_the_walk_straightens_out_limbs_whose_model_depth_is_noise():
    """World landmarks whose relative depth is 80 mm noise: the rays and held lengths leave each limb's depth
    sign to that noise. A prior fitted on the same walk (its limbs' directions) brings the solved limbs nearer
    the true directions than the lift without it."""
    mean, cov = lp.fit(np.stack([lp.directions(_body(0.05 * i)) for i in range(130)]))

    def run(weight):
        rng = np.random.default_rng(3)
        lifter = mono.MonocularLifter(mapping_offsets=None, floor=False, length_percentile=50.0)
        if weight:
            lifter.limb_prior_weight = weight
            lifter.set_limb_prior(mean, cov)
        err = []
        for i in range(40):
            truth = _camera_view(_body(0.37 * i), (100.0, 2800.0))
            pts, _ = _lift(lifter, _mediapipe(truth, rng, depth_noise=80.0))
            if i >= 10:
                err.append(np.degrees(np.arccos(np.clip(np.sum(lp.directions(pts) * lp.directions(truth), 1),
                                                        -1, 1))).mean())
        return np.mean(err)

    without, with_prior = run(0.0), run(1.0)
    assert with_prior < 0.8 * without, (with_prior, without)

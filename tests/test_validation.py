"""The measuring code itself: each metric on a case with a known answer, the noise model's
statistics and determinism, and the rigid alignment recovering a known transform."""
from __future__ import annotations

import math

import numpy as np
import pytest

from kinect_mocap.core.joints import BONES, JOINT_COUNT, JOINT_INDEX
from kinect_mocap.core.track import JointTrack
from kinect_mocap.validation import metrics
from kinect_mocap.validation.align import apply_rigid, rigid_align
from kinect_mocap.validation.noise import KinectNoise, apply_noise, depth_scale

J = JOINT_INDEX


def _rotation(axis, deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = math.radians(deg)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(a) * k + (1 - math.cos(a)) * k @ k


def _standing(frames=120, seed=3):
    """A plausible 15-joint figure (mm, sensor axes, 2.5 m away) that moves smoothly."""
    base = np.array([
        [0, 1600, 0], [0, 1450, 0], [180, 1420, 0], [-180, 1420, 0], [200, 1150, 0], [-200, 1150, 0],
        [210, 900, 0], [-210, 900, 0], [0, 1200, 0], [100, 950, 0], [-100, 950, 0], [100, 520, 0],
        [-100, 520, 0], [100, 90, 0], [-100, 90, 0]], float)
    t = np.arange(frames) / 30.0
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi, (JOINT_COUNT, 3))
    sway = 40.0 * np.sin(2 * np.pi * 0.7 * t[:, None, None] + phase)
    p = base[None] + sway + np.array([0.0, -800.0, 2500.0])
    return t, p


def _track(positions, t):
    f = len(t)
    return JointTrack(time_s=t, frame_index=np.arange(f), positions_mm=positions,
                      confidence=np.ones((f, JOINT_COUNT)))


# -- alignment ----------------------------------------------------------------------------------

def test_rigid_align_recovers_known_transform():
    _, truth = _standing()
    r_true = _rotation([0.3, 1.0, -0.2], 37.0)
    t_true = np.array([120.0, -40.0, 900.0])
    pred = apply_rigid(truth, r_true.T, -r_true.T @ t_true)   # the inverse: pred -> truth is (R, t)
    r, t = rigid_align(pred, truth)
    assert np.allclose(r, r_true, atol=1e-9) and np.allclose(t, t_true, atol=1e-6)
    assert np.linalg.det(r) == pytest.approx(1.0)
    assert metrics.mean_position_error_mm(pred, truth) < 1e-6
    assert metrics.mean_position_error_mm(pred, truth, align=False) > 100


def test_rigid_align_ignores_nan_and_never_reflects():
    _, truth = _standing()
    mirrored = truth * np.array([-1.0, 1.0, 1.0])
    r, _ = rigid_align(mirrored, truth)
    assert np.linalg.det(r) == pytest.approx(1.0)  # a reflection is not a rigid motion
    pred = truth.copy()
    pred[5:9, 3] = np.nan
    pred[10, :] = 1e6  # a frame of garbage would pull the fit; masked out it does not
    mask = np.ones(pred.shape[:2], bool)
    mask[10] = False
    r, t = rigid_align(pred, truth, mask)
    assert np.allclose(r, np.eye(3), atol=1e-9) and np.allclose(t, 0, atol=1e-6)


# -- position metrics with known answers ---------------------------------------------------------

def test_position_error_and_percentile_known():
    _, truth = _standing(frames=100)
    pred = truth.copy()
    pred[:, :, 0] += 10.0               # every joint 10 mm off ...
    pred[7, 4, 1] += 500.0              # ... one joint-frame very far off
    assert metrics.mean_position_error_mm(pred, truth, align=False) == pytest.approx(
        (10.0 * 1499 + math.hypot(10.0, 500.0)) / 1500)
    assert metrics.percentile_error(pred, truth, 50.0, align=False) == pytest.approx(10.0)
    assert metrics.percentile_error(pred, truth, 100.0, align=False) == pytest.approx(math.hypot(10, 500))
    # a constant shift is removed by the alignment
    shifted = truth + np.array([10.0, 0, 0])
    assert metrics.mean_position_error_mm(shifted, truth) == pytest.approx(0.0, abs=1e-6)
    nan_pred = shifted.copy()
    nan_pred[:50, 0] = np.nan
    assert metrics.coverage(nan_pred) == pytest.approx(1 - 50 / 1500)


def test_bone_direction_error_known_rotation():
    _, truth = _standing(frames=20)
    pred = truth.copy()
    # rotate the left forearm (elbow -> hand) by 30 degrees about the elbow, about an axis
    # perpendicular to it in each frame
    e, h = J["LEFT_ELBOW"], J["LEFT_HAND"]
    for f in range(len(pred)):
        v = pred[f, h] - pred[f, e]
        pred[f, h] = pred[f, e] + _rotation(np.cross(v, [0.0, 0.0, 1.0]), 30.0) @ v
    per_bone = metrics.bone_direction_error_deg(pred, truth, align=False, per_bone=True)
    assert per_bone["LEFT_ELBOW"] == pytest.approx(30.0, abs=1e-9)
    others = [v for k, v in per_bone.items() if k != "LEFT_ELBOW"]
    assert max(others) < 1e-9
    measured = [b.name for b in BONES if b.tail >= 0]
    assert set(per_bone) == set(measured) and "HEAD" not in per_bone
    assert metrics.bone_direction_error_deg(pred, truth, align=False) == pytest.approx(30.0 / len(measured))


def test_small_angles_are_precise():
    a = np.zeros((1, 15, 3))
    a[0, :, 1] = np.arange(15) * 100.0
    b = a.copy()
    b[0, J["RIGHT_HIP"]] = b[0, J["RIGHT_KNEE"]] + (b[0, J["RIGHT_HIP"]] - b[0, J["RIGHT_KNEE"]]) @ \
        _rotation([1, 0, 0], 0.01).T
    e = metrics.bone_direction_errors_deg(b, a, align=False)["RIGHT_HIP"]
    assert e[0] == pytest.approx(0.01, rel=1e-4)


# -- time metrics --------------------------------------------------------------------------------

@pytest.mark.parametrize("shift", [0.0, 3.0, 1.4, -2.25])
def test_lag_recovers_shift(shift):
    t = np.arange(300) / 30.0
    rng = np.random.default_rng(0)
    freqs = rng.uniform(0.3, 1.5, (15, 3))
    phase = rng.uniform(0, 6.28, (15, 3))

    def motion(tt):
        return 200 * np.sin(2 * np.pi * freqs * tt[:, None, None] + phase)

    truth = motion(t)
    pred = motion(t - shift / 30.0)  # pred runs `shift` frames behind
    assert metrics.lag_frames(pred, truth) == pytest.approx(shift, abs=0.1)
    # steady travel (a walk) on top does not hide the shift
    travel = np.zeros((1, 15, 3))
    travel[..., 2] = -40.0  # mm per frame toward the camera
    frames = np.arange(300)[:, None, None]
    walk_truth = truth + travel * frames
    walk_pred = pred + travel * (frames - shift)
    noisy = walk_pred + np.random.default_rng(2).standard_normal(walk_pred.shape) * 15.0
    assert metrics.lag_frames(noisy, walk_truth) == pytest.approx(shift, abs=0.25)


def test_jitter_of_white_noise_and_of_a_line():
    f = 4000
    line = np.zeros((f, 15, 3))
    line[..., 0] = np.arange(f)[:, None] * 5.0  # constant velocity: no second difference
    assert metrics.jitter(line) == pytest.approx(0.0, abs=1e-9)
    rng = np.random.default_rng(1)
    noisy = line + rng.standard_normal(line.shape) * 2.0
    # per axis the second difference of white noise has variance 6 s^2; three axes -> 18 s^2
    assert metrics.jitter(noisy) == pytest.approx(math.sqrt(18) * 2.0, rel=0.03)


def test_bone_length_stability_known():
    t, p = _standing(frames=200)
    # make every bone rigid: use one frame, translated
    rigid = p[:1] + np.arange(200)[:, None, None] * np.array([1.0, 0, 0])
    stab = metrics.bone_length_stability(rigid)
    assert max(v["std_mm"] for v in stab.values()) < 1e-9
    stretched = rigid.copy()
    k, h = J["LEFT_KNEE"], J["LEFT_FOOT"]
    d = stretched[:, h] - stretched[:, k]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    alt = np.where(np.arange(200) % 2 == 0, 10.0, -10.0)   # shin +-10 mm every other frame
    stretched[:, h] += d * alt[:, None]
    s = metrics.bone_length_stability(stretched)["LEFT_KNEE"]
    assert s["std_mm"] == pytest.approx(10.0)
    assert s["mean_mm"] == pytest.approx(np.linalg.norm(p[0, h] - p[0, k]))


def test_dof_violations_known():
    ang = {"LEFT_ELBOW": np.array([[0.0], [100.0], [170.0], [-10.0]]),
           "LEFT_KNEE": np.array([[0.0, 0.0], [5.0, 0.0]]),
           "NO_LIMITS": np.array([[999.0]])}
    limits = {"LEFT_ELBOW": [(0.0, 150.0)], "LEFT_KNEE": [(0.0, 160.0), (0.0, 0.0)]}
    out = metrics.dof_violations(ang, limits)
    assert out["LEFT_ELBOW"] == {"fraction": 0.5, "max_deg": 20.0}
    assert out["LEFT_KNEE"]["fraction"] == 0.0
    assert "NO_LIMITS" not in out and out["_all"]["fraction"] == pytest.approx(2 / 6)


# -- the noise model -----------------------------------------------------------------------------

def _still_track(frames=6000, depth=2500.0):
    p = np.zeros((frames, 15, 3))
    p[..., 2] = depth
    return _track(p, np.arange(frames) / 30.0)


def test_noise_statistics_at_reference_depth():
    truth = _still_track()
    n = KinectNoise(glitch_p=0.0)
    noisy = apply_noise(truth, n, seed=4)
    d = noisy.positions_mm - truth.positions_mm
    std = d.reshape(-1, 3).std(axis=0)
    expect = math.hypot(n.white_mm, n.ar_mm)
    assert std[0] == pytest.approx(expect, rel=0.05) and std[1] == pytest.approx(expect, rel=0.05)
    assert std[2] == pytest.approx(expect * n.depth_factor, rel=0.05)
    # AR(1): the lag-1 autocorrelation is (rho ar^2) / (white^2 + ar^2)
    x = d[:, :, 0]
    r1 = np.mean(x[1:] * x[:-1]) / np.mean(x * x)
    assert r1 == pytest.approx(n.ar_rho * n.ar_mm ** 2 / expect ** 2, abs=0.03)


def test_noise_grows_with_depth():
    near = apply_noise(_still_track(3000, 1500.0), KinectNoise(glitch_p=0.0), seed=1)
    far = apply_noise(_still_track(3000, 4000.0), KinectNoise(glitch_p=0.0), seed=1)
    s_near = np.std(near.positions_mm[..., 0])
    s_far = np.std(far.positions_mm[..., 0])
    ratio = depth_scale(np.array(4000.0), KinectNoise()) / depth_scale(np.array(1500.0), KinectNoise())
    assert s_far / s_near == pytest.approx(ratio, rel=0.01)  # same seed: exactly the scale, up to f.p.
    n = KinectNoise()
    assert depth_scale(np.array(2500.0), n) == pytest.approx(1.0)
    assert depth_scale(np.array(9000.0), n) == depth_scale(np.array(4500.0), n) == pytest.approx(2.0)
    assert depth_scale(np.array(-300.0), n) == depth_scale(np.array(800.0), n)


def test_noise_is_seeded_and_deterministic():
    truth = _still_track(500)
    a = apply_noise(truth, seed=7)
    b = apply_noise(truth, seed=7)
    c = apply_noise(truth, seed=8)
    assert np.array_equal(a.positions_mm, b.positions_mm)
    assert not np.allclose(a.positions_mm, c.positions_mm)
    # changing the glitch rate does not reshuffle the jitter
    d = apply_noise(truth, KinectNoise(glitch_p=0.0), seed=7)
    calm = ~a.meta["noise"]["glitch"]
    assert np.allclose(a.positions_mm[calm], d.positions_mm[calm])
    assert truth.positions_mm[..., 2].max() == 2500.0  # the input is untouched


def test_glitch_rate_size_and_duration():
    truth = _still_track(20000)
    n = KinectNoise(white_mm=0.0, ar_mm=0.0, glitch_p=0.004, glitch_mm=(150.0, 400.0), glitch_frames=(1, 5))
    noisy = apply_noise(truth, n, seed=2)
    g = noisy.meta["noise"]["glitch"]
    starts = g & ~np.vstack([np.zeros((1, 15), bool), g[:-1]])
    # overlapping spans merge, so the start rate is slightly under p: p (1 - p)^(mean span - 1)
    assert starts.mean() == pytest.approx(0.004, rel=0.12)
    d = np.linalg.norm(noisy.positions_mm - truth.positions_mm, axis=-1)
    assert np.all(d[~g] == 0)
    assert d[g].min() >= 150.0 - 1e-9 and d[g].max() <= 400.0 + 1e-9
    assert g.mean() == pytest.approx(1 - (1 - 0.004) ** 3, rel=0.12)  # mean span 3 frames


def test_confidence_drops_and_lost_tracking():
    truth = _still_track(20000)
    n = KinectNoise(confidence_drop_p=0.01, lost_tracking_p=0.002, lost_tracking_frames=(5, 30),
                    dropout_p=0.01)
    noisy = apply_noise(truth, n, seed=5)
    meta = noisy.meta["noise"]
    missing = meta["missing"]
    assert np.all(np.isnan(noisy.positions_mm[missing])) and np.all(noisy.confidence[missing] == 0)
    assert np.all(noisy.confidence[meta["inferred"]] == 0.5)
    assert set(np.unique(noisy.confidence)) == {0.0, 0.5, 1.0}
    assert np.all(missing[meta["lost"]])
    assert meta["lost"].mean() == pytest.approx(1 - (1 - 0.002) ** 17.5, rel=0.3)
    held = apply_noise(truth, n.with_options(zero_confidence="hold"), seed=5)
    assert np.isfinite(held.positions_mm[100:]).all()
    assert np.array_equal(held.confidence, noisy.confidence)


def test_noise_rejects_bad_parameters():
    with pytest.raises(ValueError, match="ar_rho"):
        KinectNoise(ar_rho=1.0)
    with pytest.raises(ValueError, match="glitch_frames"):
        KinectNoise(glitch_frames=(3, 1))


def test_bench_report_rows_and_ratios(tmp_path):
    """The bench harness's table (no timing here: benchmarks never run in the tests)."""
    from bench import Report
    from bench.__main__ import render
    r = Report(module="bench_x")
    r.add("throughput", 300.0, "frames/s", "baseline", 100.0)
    r.add("cost", 2.0, "ms", "budget", 33.3, better="lower")
    r({"name": "dict row", "value": 5.0, "unit": "x", "baseline": "theirs", "ratio": 4.0})
    r.skip("missing", "module absent")
    assert [row.ratio for row in r.rows[:3]] == [3.0, pytest.approx(2.0 / 33.3), 4.0]
    assert r.rows[3].ratio is None and "not measured: module absent" in r.rows[3].note
    text = render(r)
    assert "| x | throughput | 300 frames/s | baseline | 100 frames/s | 3× (higher is better) |" in text


def test_validation_run_writes_a_report(tmp_path, shared_data):
    """The harness end to end on one short real clip (no Blender stage, no Kinect recordings)."""
    shared_data("bvh", "bandai_namco", "dataset-1_run_normal_001.bvh")
    from kinect_mocap.validation.__main__ import main
    out = tmp_path / "validate"
    assert main(["--out", str(out), "--clips", "dataset-1_run_normal_001.bvh", "--filters", "none", "one_euro",
                 "--no-blender", "--no-kinect", "--noise-glitch-p", "0.01"]) == 0
    text = (out / "report.md").read_text()
    assert "| raw (noisy input) |" in text and "| one_euro |" in text
    import json
    res = json.loads((out / "results.json").read_text())
    assert res["config"]["noise"]["glitch_p"] == 0.01
    st = res["clips"][0]["stages"]
    assert st["filter:one_euro"]["jitter"] < st["raw"]["jitter"]
    assert (out / "trace.png").stat().st_size > 0
    # Issue 8's tables: clean truth per limits preset, the noise sweep, the cross-dataset split.
    for title in ("## Joint limits: clean truth through the solver", "## Noise sweep",
                  "## Cross-dataset split"):
        assert title in text
    clean = res["limits"]["clean"][0]
    assert clean["anatomical"]["vs_off_deg"] < 0.3 and clean["anatomical"]["position_mm"] < 3.0
    assert clean["thesis"]["direction_deg"] > clean["anatomical"]["direction_deg"]
    levels = sorted(r["level"] for r in res["limits"]["sweep"])
    assert levels == [1.0, 1.5, 2.0]
    raw = {r["level"]: r["raw"]["position_mm"] for r in res["limits"]["sweep"]}
    assert raw[1.0] < raw[1.5] < raw[2.0]


def test_noise_scaling_and_the_held_out_choice():
    from kinect_mocap.validation.limits_tables import BAKE_GRID, LIVE_GRID, scaled_noise, split_summary
    from kinect_mocap.validation.noise import KinectNoise
    n = scaled_noise(KinectNoise(), 2.0)
    assert n.white_mm == 2 * KinectNoise().white_mm and n.ar_mm == 2 * KinectNoise().ar_mm
    assert n.glitch_mm == KinectNoise().glitch_mm
    raw = {"direction_deg": 10.0, "p999_mm": 100.0}

    def row(part, best):  # each part's score is lowest at its own ``best`` grid value
        def fig(v, grid):
            return {"direction_deg": 5.0 + abs(grid.index(v) - best), "p999_mm": 30.0, "lag_frames": 0.5}
        return {"part": part, "raw": raw,
                "live": {v: fig(v, LIVE_GRID[1]) for v in LIVE_GRID[1]},
                "bake": {v: fig(v, BAKE_GRID[1]) for v in BAKE_GRID[1]}}
    s = split_summary([row("bandai", 0), row("bandai", 0), row("cmu", 0), row("kinect_like", 2)])
    held = s["live"]["parts"]
    # Held out, each part gets the value the other two prefer, never its own best unless they agree.
    assert held["kinect_like"]["chosen"] == LIVE_GRID[1][0] and held["kinect_like"]["best_here"] == LIVE_GRID[1][2]
    assert held["bandai"]["tuned_on"] == ["cmu", "kinect_like"]
    assert held["bandai"]["score_chosen"] <= held["bandai"]["score_default"]


def test_the_clean_tables_bar_is_not_met_by_a_figure_that_could_not_be_measured():
    """A clip whose default-preset p99.9 is NaN (or missing) misses the bar, in the headline and in its row."""
    from kinect_mocap.validation.limits_tables import render
    ok = {"position_mm": 1.0, "direction_deg": 0.2, "p999_mm": 9.0, "vs_off_deg": 0.1}
    clips = [{"clip": "fine", "anatomical": dict(ok), "off": dict(ok)},
             {"clip": "unmeasured", "anatomical": dict(ok, p999_mm=float("nan")), "off": dict(ok)},
             {"clip": "no_off", "anatomical": {k: v for k, v in ok.items() if k != "vs_off_deg"}}]
    lines = render({"limits": {"clean": clips}})
    headline = next(line for line in lines if line.startswith("Bar met on every clip"))
    assert "✗" in headline and "unmeasured (p999_mm)" in headline and "no_off (vs_off_deg)" in headline, headline
    rows = {line.split(" | ")[0].strip("| "): line for line in lines if line.startswith("| ")}
    assert rows["fine"].rstrip(" |").endswith("✓") and rows["unmeasured"].rstrip(" |").endswith("✗")
    assert rows["no_off"].rstrip(" |").endswith("✗")


def test_the_limits_vs_off_verdicts_are_not_met_by_an_unmeasured_figure():
    """One clip's anatomical jitter is NaN: neither the means' verdict nor the per-clip one may say ✓."""
    from kinect_mocap.validation.limits_tables import NOISE_LEVELS, render

    def fig(scale=1.0):
        return {"position_mm": 10.0 * scale, "direction_deg": 2.0 * scale, "p999_mm": 50.0 * scale,
                "jitter": 3.0 * scale, "lag_frames": 0.5}

    rows = []
    for level in NOISE_LEVELS:
        for clip in ("a.bvh", "b.bvh"):
            lim = dict(fig(), jitter=float("nan")) if clip == "b.bvh" else fig()
            rows.append({"clip": clip, "part": "bandai", "level": level, "raw": fig(2.0), "live_filter": fig(),
                         "solve:none:anatomical": lim, "solve:none:off": fig(),
                         "solve:bake:anatomical": fig(0.99), "solve:bake:off": fig()})
    text = "\n".join(render({"limits": {"sweep": rows}}))
    assert "(means over clips): ✗" in text and "Per clip: ✗" in text and "b.bvh" in text, text

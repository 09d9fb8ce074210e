"""ADWIN2 (core/filters/adwin.py) against river.drift.ADWIN, its memory bound, and its two cut tests."""
from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import shared_path
from kinect_mocap.core.filters.adwin import Adwin

river_drift = pytest.importorskip("river.drift")
from river.drift.adwin_c import AdaptiveWindowing  # noqa: E402  (river's helper, no window reset)


def _streams() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(20070426)
    abrupt = np.concatenate([rng.normal(0, 1, 800), rng.normal(2.5, 1, 700), rng.normal(-1, 0.5, 900)])
    gradual = rng.normal(0, 1, 2500) + np.linspace(0.0, 6.0, 2500)
    noise = rng.normal(10.0, 3.0, 2500)
    bernoulli = (rng.random(2400) < np.where(np.arange(2400) < 1200, 0.2, 0.6)).astype(float)
    return {"abrupt": abrupt, "gradual": gradual, "noise": noise, "bernoulli": bernoulli}


def _msrc12_hand_x_mm() -> np.ndarray:
    """A real Kinect joint coordinate: MSRC-12's HAND_RIGHT x (column 1 + 11*4), tracked rows, mm."""
    path = shared_path("kinect", "msrc12", "P2_2_3_p05.csv")
    rows = np.loadtxt(path)
    rows = rows[np.any(rows[:, 1:] != 0, axis=1)]
    return rows[:, 1 + 11 * 4] * 1000.0


def _detections(detector_update, values) -> list[int]:
    return [i for i, x in enumerate(values) if detector_update(x)]


def _river_detections(values, clock: int) -> tuple[list[int], list[int]]:
    r = river_drift.ADWIN(clock=clock)
    found, widths = [], []
    for i, x in enumerate(values):
        r.update(x)
        if r.drift_detected:
            found.append(i)
        widths.append(int(r.width))
    return found, widths


@pytest.mark.parametrize("name", ["abrupt", "gradual", "noise", "bernoulli"])
def test_same_change_points_as_river(name):
    values = _streams()[name]
    ours = Adwin(bound="variance", clock=1, reset_on_drift=True)
    found, widths = [], []
    for i, x in enumerate(values):
        if ours.update(x):
            found.append(i)
        widths.append(ours.width)
    theirs, their_widths = _river_detections(values, clock=1)
    assert found == theirs
    assert widths == their_widths
    if name in ("abrupt", "gradual", "bernoulli"):
        assert found, "a stream with a real change must produce detections"
    # river's own default clock, too
    ours32 = Adwin(bound="variance", clock=32, reset_on_drift=True)
    assert _detections(ours32.update, values) == _river_detections(values, clock=32)[0]


def test_same_change_points_as_river_on_a_real_kinect_coordinate():
    values = _msrc12_hand_x_mm()
    assert len(values) > 500
    ours = Adwin(bound="variance", clock=1, reset_on_drift=True)
    found = _detections(ours.update, values)
    assert found == _river_detections(values, clock=1)[0]
    assert len(found) >= 3  # a gesture recording moves the hand: the window is cut


@pytest.mark.parametrize("name", ["abrupt", "gradual"])
def test_keeping_the_newer_part_matches_river_internal_window(name):
    """The paper's behaviour (no reset after a change) is river's AdaptiveWindowing helper."""
    values = _streams()[name]
    ours = Adwin(bound="variance", clock=1)
    helper = AdaptiveWindowing(clock=1)
    for x in values:
        assert ours.update(x) == helper.update(x)
        assert ours.width == int(helper.get_width())
        assert ours.total == pytest.approx(helper.get_total(), rel=0, abs=0)
    assert ours.n_detections == helper.get_n_detections() > 0


def test_reset_on_drift_drops_the_window_where_the_paper_keeps_the_newer_part():
    values = _streams()["abrupt"]
    keep, drop = Adwin(clock=1), Adwin(clock=1, reset_on_drift=True)
    for x in values:
        changed = keep.update(x)
        drop.update(x)
        if changed:
            break
    else:
        pytest.fail("no change detected")
    assert keep.width == drop.width > 1       # the detecting update itself leaves the newer part
    x_next = values[len(values) // 2]
    keep.update(x_next)
    drop.update(x_next)
    assert keep.width > 1                     # the paper: the newer part survives
    assert drop.width == 1                    # river: the window starts over


@pytest.mark.parametrize("max_buckets", [2, 3, 5])
def test_bucket_count_is_logarithmic_in_the_width(max_buckets):
    adwin = Adwin(max_buckets=max_buckets, clock=64)
    m = max_buckets
    for i in range(20000):
        adwin.update(float(i % 7 == 0))
        w = adwin.width
        rows_bound = math.log2((w + m - 1) / m) + 1
        assert adwin.n_buckets <= m * rows_bound + 1e-9
    assert adwin.width == 20000       # a stationary stream: nothing cut
    assert adwin.n_buckets < 80       # not 20000 values


def test_statistics_of_the_window():
    rng = np.random.default_rng(3)
    values = rng.normal(5.0, 2.0, 3000)
    adwin = Adwin(clock=1)
    for x in values:
        adwin.update(x)
    assert adwin.n_detections == 0 and adwin.width == len(values)
    assert adwin.estimation == pytest.approx(values.mean(), rel=1e-12)
    assert adwin.total == pytest.approx(values.sum(), rel=1e-12)
    assert adwin.variance == pytest.approx(values.var(), rel=1e-9)


def test_non_finite_values_never_enter_the_window():
    adwin = Adwin(clock=1)
    for x in (1.0, 2.0, 3.0):
        adwin.update(x)
    before = (adwin.width, adwin.total, adwin.variance)
    for bad in (float("nan"), float("inf"), -float("inf")):
        assert adwin.update(bad) is False
    assert (adwin.width, adwin.total, adwin.variance) == before
    assert adwin.estimation == pytest.approx(2.0)


def _first_detection(adwin: Adwin, values) -> int | None:
    for i, x in enumerate(values):
        if adwin.update(x):
            return i
    return None


def test_hoeffding_bound_detection_delay_follows_the_thesis_formula():
    """A clean step 0 -> 1 after n0 zeros: the Hoeffding test can fire only once some cut with k ones
    in W1 satisfies sqrt(1/(2m) ln(4 n / delta)) < 1, and must fire soon after (bucket granularity)."""
    n0, delta = 1000, 0.002
    values = np.concatenate([np.zeros(n0), np.ones(400)])
    k_detect = _first_detection(Adwin(delta=delta, bound="hoeffding", clock=1), values) - n0 + 1

    def eps(n_old, n_new):
        return math.sqrt(0.5 * (1.0 / n_old + 1.0 / n_new) * math.log(4.0 * (n_old + n_new) / delta))

    k_min = next(k for k in range(1, 400) if eps(n0, k) < 1.0)
    assert k_min <= k_detect <= 2 * k_min + 2
    # Scale invariance: the same step in a range of 10 with value_range=10 fires at the same sample.
    assert _first_detection(Adwin(delta=delta, bound="hoeffding", value_range=10.0, clock=1),
                            values * 10.0) - n0 + 1 == k_detect
    # Without the range, a step of 10 looks like a step of 10 "units of [0, 1]": much earlier.
    assert _first_detection(Adwin(delta=delta, bound="hoeffding", clock=1), values * 10.0) - n0 + 1 < k_detect


def test_variance_bound_sees_a_small_shift_the_hoeffding_bound_cannot():
    """A 0.05 shift in values of spread 0.01 inside [0, 1]: the variance bound adapts to the spread,
    the Hoeffding bound assumes the full unit range and stays blind."""
    rng = np.random.default_rng(11)
    values = np.concatenate([0.5 + rng.normal(0, 0.01, 1000), 0.55 + rng.normal(0, 0.01, 1000)])
    k_var = _first_detection(Adwin(bound="variance", clock=1), values)
    assert k_var is not None and 1000 <= k_var < 1400
    assert _first_detection(Adwin(bound="hoeffding", clock=1), values) is None


@pytest.mark.parametrize("kwargs", [dict(delta=0.0), dict(delta=1.5), dict(bound="chernoff"),
                                    dict(value_range=-1.0), dict(clock=0), dict(max_buckets=1)])
def test_bad_parameters_are_refused(kwargs):
    with pytest.raises(ValueError, match="Adwin"):
        Adwin(**kwargs)


def test_a_level_shift_to_a_constant_never_rounds_the_variance_below_zero():
    """A window emptied of its noisy part leaves a constant: its variance must stay >= 0 (a
    negative m2 from rounding made the variance bound take the square root of a negative)."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        base = rng.uniform(-3000, 3000)
        adwin = Adwin(delta=0.002)
        for x in np.concatenate([base + rng.normal(0, 5, 200), np.full(300, base + 400.123456789)]):
            adwin.update(float(x))
            assert adwin.variance >= 0.0
        assert adwin.estimation == pytest.approx(base + 400.123456789)

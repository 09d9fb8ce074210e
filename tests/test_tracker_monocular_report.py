"""The validation report's per-bone table (what the monocular bars are made of, bone by bone)."""
from __future__ import annotations

import numpy as np

from kinect_mocap.validation import tracker_eval as te


def test_the_report_lists_each_bones_direction_error_for_the_tracker_and_baseline_a():
    rng = np.random.default_rng(0)
    truth = rng.normal(size=(30, 15, 3)) * 300 + [0, 0, 2500]
    good = truth + rng.normal(size=truth.shape) * 5
    bad = truth + rng.normal(size=truth.shape) * 60
    iv = np.ones(30, bool)
    methods = {"monocular": {"tracker": te.pooled([te.take_figures(good, truth, iv)]),
                             "world_2d": te.pooled([te.take_figures(bad, truth, iv)])}}
    table = te.per_bone_table(methods).splitlines()
    assert table[0].startswith("| bone | depth tracker | depth world_2d | monocular tracker | monocular world_2d |")
    rows = {r.split("|")[1].strip(): r.split("|")[2:-1] for r in table[2:]}
    assert set(rows) == set(methods["monocular"]["tracker"]["per_bone_deg"])
    for cells in rows.values():
        depth_t, depth_a, mono_t, mono_a = (c.strip() for c in cells)
        assert depth_t == depth_a == "–"                        # no depth run given
        assert float(mono_t) < float(mono_a)                    # the better method has the smaller angle

"""Tune the embedding's penalty weights on the TUNE half of the caricature DEV set, then report the
HELD_OUT half with the chosen weights (never looked at while choosing).

``python tools/tune_embedding.py [SHARED_DATA]``: a small grid over the weights that decide where
limbs go (short chains, bone orientation, mirror symmetry), each discretization computed once. Prints
the mean joint error (% of height) of every setting on TUNE, the best, and HELD_OUT with the default
and with the best weights.
"""
from __future__ import annotations

import itertools
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "addon")]

from blender_test_scenes.caricatures import HELD_OUT, TUNE, caricature, load_base  # noqa: E402
from kinect_mocap.rig.embed import DEFAULT_WEIGHTS  # noqa: E402
from kinect_mocap.rig.pipeline import discretize, embed_discretized  # noqa: E402

GRID = {"short": (0.5, 1.0, 2.0), "orient_bone": (0.5, 1.0, 2.0), "mirror": (1.0, 2.0, 3.0)}


def prepare(base, cs):
    out = []
    for c in cs:
        v, t, j = caricature(*base, c)
        out.append((c.name, discretize(v, t, up_axis="auto", forward="auto"), j, float(np.ptp(v[:, 1]))))
    return out


def score(prepared, weights):
    errs = []
    for _, disc, truth, height in prepared:
        res = embed_discretized(disc, weights=weights)
        errs.append(np.linalg.norm(res.joint_positions - truth, axis=1).mean() / height * 100)
    return float(np.mean(errs)), errs


def main():
    shared = Path(sys.argv[1]) if len(sys.argv) > 1 else REPO.parent / "shared" / "data"
    base = load_base(shared)
    tune = prepare(base, TUNE)
    t0 = time.process_time()
    results = []
    for values in itertools.product(*GRID.values()):
        w = dict(zip(GRID, values))
        m, errs = score(tune, w)
        results.append((m, w, errs))
        print(f"TUNE {w}: mean {m:.2f}%  " + " ".join(f"{e:.1f}" for e in errs), flush=True)
    results.sort(key=lambda r: r[0])
    best = results[0]
    default = {k: DEFAULT_WEIGHTS[k] for k in GRID}
    print(f"best on TUNE: {best[1]} mean {best[0]:.2f}% (default {default}: "
          f"{next(r[0] for r in results if r[1] == default):.2f}%); {time.process_time() - t0:.0f} s CPU")
    held = prepare(base, HELD_OUT)
    for label, w in (("default", default), ("best", best[1])):
        m, errs = score(held, w)
        print(f"HELD_OUT {label} {w}: mean {m:.2f}%  " +
              " ".join(f"{c.name} {e:.1f}" for c, e in zip(HELD_OUT, errs)))


if __name__ == "__main__":
    main()

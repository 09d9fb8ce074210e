"""How separate small pieces (eyes, buttons) are best weighted: the ``attach.SMALL_PIECE_MODES``
(five) compared on the multi-piece test characters (``blender_test_scenes/multipiece.py``: the capsule
figure with two eyes half sunk into its head; with four buttons and a belt buckle on its front).

Each character is embedded once and attached once per mode (the body's own weights are the same in
every mode: the heat system is solved per piece), then posed with linear blend skinning: the head
nodded and tilted, the neck bent, the trunk bent forward and twisted, the left arm raised, the
left leg lifted (30-60 degrees, each bone subtree turned about its joint). Per small piece:

* **drift**: how far each vertex moves off the skin it sat on, | d(p', body') - d(p, body) |, the
  distance to the nearest vertex of the posed body against the rest one (a piece that sinks into
  the head or lifts off the chest);
* **stretch**: the RMS distance of the posed piece from the best rigid placement of its rest shape
  (an eye pulled out of round, a button smeared).

Both in % of the character's height, mean over pieces and poses, and the worst. No timing.
``python -m bench --only pieces``; ``python -m bench.bench_pieces`` prints the table.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

POSES = (
    # (name, bone whose subtree turns, axis in the canonical frame (x left, y back, z up), degrees)
    ("head nod", "HEAD", (1, 0, 0), 30.0),
    ("head tilt", "HEAD", (0, 1, 0), 30.0),
    ("neck bend", "NECK", (1, 0, 0), 30.0),
    ("trunk bend", "TORSO", (1, 0, 0), 30.0),
    ("trunk twist", "TORSO", (0, 0, 1), 30.0),
    ("left arm raised", "LEFT_SHOULDER", (0, 1, 0), -60.0),
    ("left leg lifted", "LEFT_HIP", (1, 0, 0), 45.0),
)


def _rotation(axis, degrees):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    t = np.radians(degrees)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


def _subtree(bone: str) -> list[int]:
    from kinect_mocap.core import joints as J
    names = [b.name for b in J.BONES]
    out = {names.index(bone)}
    changed = True
    while changed:
        changed = False
        for i, b in enumerate(J.BONES):
            if i not in out and b.parent is not None and names.index(b.parent) in out:
                out.add(i)
                changed = True
    return sorted(out)


def pose(vertices, weights: np.ndarray, heads, bone: str, axis, degrees) -> np.ndarray:
    """Linear blend skinning with one bone subtree turned about its head."""
    Rm = _rotation(axis, degrees)
    c = heads[_subtree(bone)[0]]
    moved = (vertices - c) @ Rm.T + c
    share = weights[:, _subtree(bone)].sum(1)
    return vertices + share[:, None] * (moved - vertices)


def _rigid_residual(a, b) -> float:
    """RMS distance of b from the best rigid placement of a (Kabsch)."""
    ac, bc = a - a.mean(0), b - b.mean(0)
    U, _, Vt = np.linalg.svd(ac.T @ bc)
    d = np.sign(np.linalg.det(U @ Vt))
    Rm = U @ np.diag([1, 1, d]) @ Vt
    return float(np.sqrt(((ac @ Rm - bc) ** 2).sum(1).mean()))


def measure(build, modes=None) -> dict:
    """{mode: {"drift": (mean, worst), "stretch": (mean, worst)}} in % of the height, and
    ``"pieces"``: how many small pieces were measured."""
    from scipy.spatial import cKDTree
    from kinect_mocap.rig import attach
    from kinect_mocap.rig.pipeline import embed_skeleton
    v, f, _, ranges = build()
    res = embed_skeleton(v, f, up_axis="auto", forward="auto")
    height = float(np.ptp(v[:, 2]))
    small = attach.small_piece_labels(v, f)
    body = np.flatnonzero(~small)
    pieces = [np.arange(lo, hi) for lo, hi in ranges if small[lo:hi].all()]
    d_rest = cKDTree(v[body]).query(v[small])[0]
    out = {"pieces": len(pieces)}
    for mode in modes or attach.SMALL_PIECE_MODES:
        w = attach.attach(v, f, res.bone_heads, res.bone_tails, res.bone_names, small_pieces=mode).dense()
        drift, stretch = [], []
        for _, bone, axis, deg in POSES:
            p = pose(v, w, res.bone_heads, bone, axis, deg)
            d_posed = cKDTree(p[body]).query(p[small])[0]
            per_vertex = np.zeros(len(v))
            per_vertex[small] = np.abs(d_posed - d_rest)
            for idx in pieces:
                drift.append(per_vertex[idx].mean() / height * 100)
                stretch.append(_rigid_residual(v[idx], p[idx]) / height * 100)
        out[mode] = {"drift": (float(np.mean(drift)), float(np.max(drift))),
                     "stretch": (float(np.mean(stretch)), float(np.max(stretch)))}
    return out


def run(report) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from blender_test_scenes import multipiece as M
    from kinect_mocap.rig import attach
    from kinect_mocap.rig.attach import DEFAULT_SMALL_PIECES
    for label, build in (("eyes", M.with_eyes), ("buttons", M.with_buttons)):
        m = measure(build)
        base = m["heat"]
        for mode in attach.SMALL_PIECE_MODES:
            r = m[mode]
            total = r["drift"][0] + r["stretch"][0]
            report.add(f"small pieces, {label}: {mode} (drift + stretch)", total, "% height",
                       "heat on the piece's own surface" if mode != "heat" else None,
                       base["drift"][0] + base["stretch"][0] if mode != "heat" else None, "lower",
                       f"{m['pieces']} pieces x {len(POSES)} poses; drift mean {r['drift'][0]:.3f} worst "
                       f"{r['drift'][1]:.3f}, stretch mean {r['stretch'][0]:.3f} worst {r['stretch'][1]:.3f}"
                       + ("; the default" if mode == DEFAULT_SMALL_PIECES else ""))


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench import Report
    rep = Report(module="bench_pieces")
    run(rep)
    for r in rep.rows:
        print(f"{r.name}: {r.value:.4g} {r.unit}  {r.note}")

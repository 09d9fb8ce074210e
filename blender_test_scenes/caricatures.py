"""The DEV caricature set: the MakeHuman body warped into cartoon proportions, truth warped alike.

Each variant scales the head (about the neck base), the legs (below the hip joints), the arms (about
the shoulders, along the arm) and the torso's width, and may add ears (two ellipsoids on the head,
out and up) and a tail (a tapered tube from the lower back), as separate pieces overlapping the body.
The ground-truth capture joints go through the same map, so every variant has its truth.

Coordinates are MakeHuman's OBJ axes: Y up, facing +Z, the character's left at +X.

The set is split once: ``TUNE`` (weights and thresholds were chosen looking at these) and ``HELD_OUT``
(reported separately, never tuned on). ``python blender_test_scenes/caricatures.py OUTDIR`` writes
every variant as an OBJ with its truth joints as JSON.
"""
from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Caricature:
    name: str
    head: float = 1.0
    legs: float = 1.0
    arms: float = 1.0
    width: float = 1.0
    ears: float = 0.0          # ear length over the (scaled) head height; 0 = no ears
    tail: float = 0.0          # tail length over the height; 0 = no tail


# Variants spread over the ranges (head 1.5-2.5, legs 0.5-1.3, arms 0.6-1.3, width
# 0.7-1.6); every extreme appears in both halves.
TUNE = (
    Caricature("bighead", head=2.0),
    Caricature("chibi", head=2.5, legs=0.5, arms=0.6, width=1.3),
    Caricature("longlimbs", head=1.5, legs=1.3, arms=1.3, width=0.7),
    Caricature("mouse", head=2.0, legs=0.7, arms=0.8, width=1.2, ears=0.6),
    Caricature("wide_tail", head=1.6, legs=0.8, width=1.6, tail=0.35),
    Caricature("thin", head=1.8, legs=1.1, arms=1.1, width=0.7),
)
HELD_OUT = (
    Caricature("toddler", head=2.2, legs=0.6, arms=0.7, width=1.1),
    Caricature("bunny", head=1.8, legs=0.9, arms=0.9, ears=0.9),
    Caricature("giant_head_short", head=2.5, legs=0.55, arms=0.65, width=1.5),
    Caricature("lanky", head=1.5, legs=1.25, arms=1.25, width=0.8),
    Caricature("fox", head=1.7, legs=0.8, arms=0.8, width=1.0, ears=0.5, tail=0.4),
    Caricature("stout", head=2.0, legs=0.5, arms=1.0, width=1.6),
)


def _ramp(x, a, b):
    """0 below a, 1 above b, smooth between (a > b reverses it)."""
    t = np.clip((np.asarray(x, float) - a) / (b - a), 0.0, 1.0)
    return t * t * (3 - 2 * t)


class Landmarks:
    """Where the warps pivot, from the game_engine truth bones (OBJ axes)."""

    def __init__(self, bones: dict):
        head = lambda b: np.asarray(bones[b]["head"], float)   # noqa: E731
        self.neck = head("neck_01")
        self.skull = head("head")
        self.shoulder = head("upperarm_l")
        self.hand = head("hand_l")
        self.hip = head("thigh_l")
        self.fingertip = np.asarray(bones["middle_01_l"]["tail"], float)


def warp_points(p, lm: Landmarks, c: Caricature, height: float) -> np.ndarray:
    p = np.asarray(p, float).copy()
    # arms: scaled about the shoulder along the arm, blended off near the torso
    if c.arms != 1.0:
        for side in (1.0, -1.0):
            s = lm.shoulder * np.array([side, 1, 1])
            axis = (lm.fingertip - lm.shoulder) * np.array([side, 1, 1])
            length = np.linalg.norm(axis)
            axis = axis / length
            rel = p - s
            t = rel @ axis / length
            radial = np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=1)
            w = _ramp(t, 0.0, 0.15) * _ramp(radial, 0.07 * height, 0.05 * height) * (side * p[:, 0] > 0)
            p += (w * (c.arms - 1.0))[:, None] * rel
    # torso width: the trunk scaled sideways, what is beyond the shoulders shifted with it
    if c.width != 1.0:
        sx = lm.shoulder[0]
        ax = np.abs(p[:, 0])
        p[:, 0] = np.sign(p[:, 0]) * np.where(ax <= sx, ax * c.width, ax + (c.width - 1.0) * sx)
    # legs: everything below the hip joints stretched or squashed toward them
    if c.legs != 1.0:
        hy = lm.hip[1]
        below = p[:, 1] < hy
        p[below, 1] = hy - (hy - p[below, 1]) * c.legs
    # head: scaled about the neck base, blended in over the neck, off over the shoulders
    if c.head != 1.0:
        n = lm.neck
        w = _ramp(p[:, 1], n[1] - 0.02 * height, n[1] + 0.035 * height) \
            * _ramp(np.abs(p[:, 0]), 0.075 * height * c.width, 0.05 * height * c.width)
        p = n + (p - n) * (1.0 + w * (c.head - 1.0))[:, None]
    return p


def _ellipsoid(centre, axes, rotation, n_u=16, n_v=10):
    """A closed UV ellipsoid: (vertices, triangles)."""
    u = np.linspace(0, 2 * np.pi, n_u, endpoint=False)
    v = np.linspace(0, np.pi, n_v + 1)[1:-1]
    uu, vv = np.meshgrid(u, v, indexing="ij")
    ring = np.stack([np.cos(uu) * np.sin(vv), np.sin(uu) * np.sin(vv), np.cos(vv)], -1).reshape(-1, 3)
    pts = np.concatenate([ring, [[0, 0, 1], [0, 0, -1]]]) * axes
    verts = pts @ rotation.T + centre
    m = n_v - 1
    idx = lambda i, j: (i % n_u) * m + j   # noqa: E731
    tris = []
    for i in range(n_u):
        for j in range(m - 1):
            tris += [(idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)), (idx(i, j), idx(i + 1, j + 1), idx(i, j + 1))]
        tris += [(n_u * m, idx(i + 1, 0), idx(i, 0)), (n_u * m + 1, idx(i, m - 1), idx(i + 1, m - 1))]
    return verts, np.asarray(tris, np.int64)


def _rotation_to(direction):
    """A rotation taking +Z to ``direction``."""
    z = np.asarray(direction, float) / np.linalg.norm(direction)
    x = np.cross([0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], 1)


def _tube(a, b, r_a, r_b, n_ring=12, n_len=10):
    """A closed tapered tube from a to b (caps as fans): (vertices, triangles)."""
    R = _rotation_to(b - a)
    t = np.linspace(0, 1, n_len)
    ang = np.linspace(0, 2 * np.pi, n_ring, endpoint=False)
    r = r_a + (r_b - r_a) * t
    ring = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], 1)
    pts = (r[:, None, None] * ring[None]).reshape(-1, 3)
    pts[:, 2] = np.repeat(t, n_ring) * np.linalg.norm(b - a)
    verts = np.concatenate([pts, [[0, 0, 0], [0, 0, np.linalg.norm(b - a)]]]) @ R.T + a
    idx = lambda i, j: i * n_ring + j % n_ring   # noqa: E731
    tris = []
    for i in range(n_len - 1):
        for j in range(n_ring):
            tris += [(idx(i, j), idx(i, j + 1), idx(i + 1, j + 1)), (idx(i, j), idx(i + 1, j + 1), idx(i + 1, j))]
    c0, c1 = n_len * n_ring, n_len * n_ring + 1
    for j in range(n_ring):
        tris += [(c0, idx(0, j + 1), idx(0, j)), (c1, idx(n_len - 1, j), idx(n_len - 1, j + 1))]
    return verts, np.asarray(tris, np.int64)


def caricature(vertices, triangles, truth_joints, bones: dict, c: Caricature):
    """(vertices, triangles, truth joints (15,3)) of one variant; extra lobes appended as pieces."""
    v = np.asarray(vertices, float)
    height = float(np.ptp(v[:, 1]))
    lm = Landmarks(bones)
    out_v = warp_points(v, lm, c, height)
    out_j = warp_points(truth_joints, lm, c, height)
    tris = [np.asarray(triangles, np.int64)]
    pieces = [out_v]
    n = len(out_v)
    if c.ears > 0 or c.tail > 0:
        top = out_v[:, 1].max()
        head_h = top - warp_points(lm.neck[None], lm, c, height)[0, 1]
        skull = warp_points(lm.skull[None], lm, c, height)[0]
    if c.ears > 0:
        length = c.ears * head_h
        for side in (1.0, -1.0):
            d = np.array([0.55 * side, 1.0, 0.0])
            base = np.array([0.28 * side * head_h, top - 0.2 * head_h, skull[2]])
            centre = base + d / np.linalg.norm(d) * 0.45 * length
            ev, et = _ellipsoid(centre, np.array([0.17 * length, 0.11 * length, 0.5 * length]), _rotation_to(d))
            pieces.append(ev)
            tris.append(et + n)
            n += len(ev)
    if c.tail > 0:
        length = c.tail * float(np.ptp(out_v[:, 1]))
        a = np.array([0.0, lm.hip[1] + 0.03 * height, out_v[:, 2].min() + 0.06 * height])
        b = a + np.array([0.0, -0.35, -1.0]) / np.linalg.norm([0, 0.35, 1.0]) * length
        tv, tt = _tube(a, b, 0.035 * height, 0.012 * height)
        pieces.append(tv)
        tris.append(tt + n)
    return np.concatenate(pieces), np.concatenate(tris), out_j


def load_base(shared_data: Path):
    """(vertices, triangles, truth joints (15,3), bones) of the MakeHuman body from ../shared."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "addon"))
    from kinect_mocap.rig.accuracy import capture_joints_from_heads, read_obj
    from kinect_mocap.rig.distance import triangulate
    root = Path(shared_data) / "meshes" / "makehuman_mpfb2" / "derived"
    v, faces = read_obj(root / "base_body_only.obj")
    bones = json.loads((root / "gt_bones_game_engine.json").read_text())
    truth = capture_joints_from_heads(lambda b: bones[b]["head"])
    return v, triangulate(faces), truth, bones


def write_obj(path, vertices, triangles):
    with open(path, "w") as fh:
        fh.write("".join(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in vertices))
        fh.write("".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in triangles))


if __name__ == "__main__":
    out = Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    shared = Path(sys.argv[2]) if len(sys.argv) > 2 else Path(__file__).resolve().parents[2] / "shared" / "data"
    base = load_base(shared)
    for c in TUNE + HELD_OUT:
        v, t, j = caricature(*base, c)
        write_obj(out / f"{c.name}.obj", v, t)
        (out / f"{c.name}.json").write_text(json.dumps({"joints": j.tolist()}))
        print(out / f"{c.name}.obj")

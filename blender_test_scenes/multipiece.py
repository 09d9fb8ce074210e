"""Characters as people actually have them, built from the capsule figure (no third-party asset):
separate eyes, buttons, a jacket shell, an open neck hole with a separate head, inner faces; and things that
are not bipeds (a tetrahedron, an open cube).

Every builder returns ``(vertices (V,3), triangles (T,3), joints (15,3))`` in Blender axes (Z up,
facing -Y, metres), the joints being the figure's own truth; ``pieces`` lists the vertex ranges of
the separate pieces where the tests need them.
"""
from __future__ import annotations

import numpy as np

from .capsule_figure import CAPSULES, _inside, posed_joints, smooth, voxel_surface


def _tris(quads):
    q = np.asarray(quads, np.int64)
    return np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])


def _with_feet(capsules, joints_xyz):
    """Feet pointing forward (-Y), so the figure has a front: toes appended as joints 15 and 16."""
    toes = joints_xyz[[13, 14]] + [0.0, -0.13, -0.04]
    return capsules + [(13, 15, 0.05), (14, 16, 0.05)], np.vstack([joints_xyz, toes])


def _figure(capsules, joints_xyz, voxel=0.03):
    capsules, joints_xyz = _with_feet(list(capsules), joints_xyz)
    lo = np.array([-0.9137, -0.2071, -0.0123])
    hi = np.array([0.9, 0.2, 1.85])
    n = np.ceil((hi - lo) / voxel).astype(int)
    centres = lo + (np.indices(n).reshape(3, -1).T + 0.5) * voxel
    import blender_test_scenes.capsule_figure as cf
    saved = cf.CAPSULES
    try:
        cf.CAPSULES = capsules
        occupied = _inside(centres, joints_xyz).reshape(n)
    finally:
        cf.CAPSULES = saved
    v, q = voxel_surface(occupied, lo, voxel)
    return smooth(v, q, iterations=3), _tris(q)


def uv_sphere(centre, radius, n_u=12, n_v=8):
    u = np.linspace(0, 2 * np.pi, n_u, endpoint=False)
    t = np.linspace(0, np.pi, n_v + 1)[1:-1]
    uu, tt = np.meshgrid(u, t, indexing="ij")
    ring = np.stack([np.cos(uu) * np.sin(tt), np.sin(uu) * np.sin(tt), np.cos(tt)], -1).reshape(-1, 3)
    v = np.concatenate([ring, [[0, 0, 1], [0, 0, -1]]]) * radius + centre
    m = n_v - 1
    idx = lambda i, j: (i % n_u) * m + j   # noqa: E731
    f = []
    for i in range(n_u):
        for j in range(m - 1):
            f += [(idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)), (idx(i, j), idx(i + 1, j + 1), idx(i, j + 1))]
        f += [(n_u * m, idx(i + 1, 0), idx(i, 0)), (n_u * m + 1, idx(i, m - 1), idx(i + 1, m - 1))]
    return v, np.asarray(f, np.int64)


def open_tube(z0, z1, rx, ry, n=24, rings=8):
    """An uncapped elliptic tube around the Z axis (a single-sided shell)."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    z = np.linspace(z0, z1, rings)
    v = np.array([[rx * np.cos(t), ry * np.sin(t), h] for h in z for t in a])
    f = []
    for r in range(rings - 1):
        for k in range(n):
            a0, a1 = r * n + k, r * n + (k + 1) % n
            f += [(a0, a1, a1 + n), (a0, a1 + n, a0 + n)]
    return v, np.asarray(f, np.int64)


def join(*parts):
    vs, fs, off, ranges = [], [], 0, []
    for v, f in parts:
        vs.append(v)
        fs.append(np.asarray(f, np.int64) + off)
        ranges.append((off, off + len(v)))
        off += len(v)
    return np.concatenate(vs), np.concatenate(fs), ranges


def body(arm_drop_deg: float = 0.0):
    j = posed_joints(arm_drop_deg)
    v, f = _figure(CAPSULES, j)
    return v, f, j


def with_eyes():
    """The figure and two eye balls half sunk into the front of its head, separate pieces."""
    v, f, j = body()
    head = j[0]
    eyes = [uv_sphere(head + [s * 0.045, -0.10, 0.02], 0.03) for s in (1, -1)]
    vv, ff, ranges = join((v, f), *eyes)
    return vv, ff, j, ranges


def with_buttons():
    """The figure with a row of buttons down the front of its trunk (and a belt buckle), small
    closed spheres half sunk into it, each a separate piece."""
    v, f, j = body()
    studs = [uv_sphere(np.array([0.0, -0.142, z]), 0.022, 10, 6) for z in (1.02, 1.14, 1.26, 1.38)]
    buckle = uv_sphere(np.array([0.0, -0.142, 0.92]), 0.03, 10, 6)
    vv, ff, ranges = join((v, f), *studs, buckle)
    return vv, ff, j, ranges


def with_jacket():
    """The figure wearing a jacket: an open, single-sided tube around the trunk (a separate piece
    that crosses nothing and closes nothing)."""
    v, f, j = body()
    jacket = open_tube(1.02, 1.40, 0.19, 0.19)
    vv, ff, ranges = join((v, f), jacket)
    return vv, ff, j, ranges


def with_open_neck():
    """A body whose neck ends in an open hole, and a separate closed head over it."""
    j = posed_joints(0.0)
    no_head = [c for c in CAPSULES if c != (0, 0, 0.12)]
    v, f = _figure(no_head, j)
    top = v[f].mean(1)[:, 2] > 1.66                    # the neck stub's cap: cut away
    f = f[~top]
    used = np.unique(f)
    remap = np.full(len(v), -1)
    remap[used] = np.arange(len(used))
    v, f = v[used], remap[f]
    head = uv_sphere(j[0], 0.125, 16, 12)
    vv, ff, ranges = join((v, f), head)
    return vv, ff, j, ranges


def with_inner_faces():
    """The figure with internal faces: a grid across the trunk at the waist and one through the chest
    (as left behind by a boolean or a modelling error)."""
    v, f, j = body()
    grids = []
    for z in (1.05, 1.30):
        xs = np.linspace(-0.12, 0.12, 7)
        ys = np.linspace(-0.1, 0.1, 6)
        gv = np.array([[x, y, z] for y in ys for x in xs])
        gf = []
        for a in range(len(ys) - 1):
            for b in range(len(xs) - 1):
                k = a * len(xs) + b
                gf += [(k, k + 1, k + len(xs) + 1), (k, k + len(xs) + 1, k + len(xs))]
        grids.append((gv, np.asarray(gf)))
    vv, ff, ranges = join((v, f), *grids)
    return vv, ff, j, ranges


def tetrahedron():
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, 0.9, 0], [0.5, 0.3, 0.8]], float)
    return v, np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])


def open_cube():
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    quads = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4]])   # no +X face
    return v, _tris(quads)


def rotated(v, up: str, forward: str, scale: float = 1.0):
    """The Blender-axes character re-expressed with another up and forward (and scale): returns the
    vertices in the new axes. ``up``/``forward`` are signed axis names like '+Y', '-X'."""
    def axis(s):
        e = np.zeros(3)
        e["XYZ".index(s[-1])] = -1.0 if s.startswith("-") else 1.0
        return e
    up_v, fw_v = axis(up), axis(forward)
    left = np.cross(up_v, fw_v)
    # canonical (left, back, up) = (x, y, z) in Blender axes
    M = np.stack([left, -fw_v, up_v], 1)
    return (np.asarray(v, float) @ M.T) * scale

"""Pinocchio discretization and skeleton embedding (pure numpy/scipy): each step on meshes made here
(sphere, box, capsule, a capsule-union figure), then the real characters (slow)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import shared_path
from kinect_mocap.core import joints as J
from kinect_mocap.rig.distance import Normalization, ParityInside, build_distance_field
from kinect_mocap.rig.graph import build_graph, components
from kinect_mocap.rig.medial import medial_points
from kinect_mocap.rig.pipeline import (RigCancelled, RigError, canonical_rotation, embed_skeleton,
                                       simplify_by_clustering)
from kinect_mocap.rig.skeleton import SKELETON
from kinect_mocap.rig.spheres import pack_spheres


# ------------------------------------------------------------------------------------------ meshes made here

def icosphere(level=3, radius=1.0):
    t = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t],
                  [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
                  [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    v /= np.linalg.norm(v, axis=1)[:, None]
    for _ in range(level):
        e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), 1)
        u, inv = np.unique(e, axis=0, return_inverse=True)
        mid = v[u].mean(1)
        mid /= np.linalg.norm(mid, axis=1)[:, None]
        m = inv.ravel().reshape(3, -1).T + len(v)
        v = np.vstack([v, mid])
        a, b, c = f.T
        ab, bc, ca = m.T
        f = np.concatenate([np.stack(x, 1) for x in ((a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca))])
    return v * radius, f


def box_mesh(size):
    sx, sy, sz = np.asarray(size) / 2
    v = np.array([[x, y, z] for z in (-sz, sz) for y in (-sy, sy) for x in (-sx, sx)])
    quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    return v, np.array(quads)


def surface_nets(values, origin, spacing):
    """A closed quad mesh of the zero level set of a sampled field (naive surface nets): a vertex per
    sign-changing cell at the mean of its edge crossings, a quad per sign-changing grid edge."""
    inside = values < 0
    nx, ny, nz = values.shape
    corners = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)])
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if np.abs(corners[a] - corners[b]).sum() == 1]
    cells = np.stack(np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), np.arange(nz - 1), indexing="ij"),
                     -1).reshape(-1, 3)
    cv = np.stack([values[cells[:, 0] + c[0], cells[:, 1] + c[1], cells[:, 2] + c[2]] for c in corners], 1)
    active = (cv < 0).any(1) & ~(cv < 0).all(1)
    cells, cv = cells[active], cv[active]
    acc = np.zeros((len(cells), 3))
    cnt = np.zeros(len(cells))
    for a, b in edges:
        va, vb = cv[:, a], cv[:, b]
        s = (va < 0) != (vb < 0)
        t = np.where(s, va / np.where(s, va - vb, 1), 0)
        p = corners[a] + (corners[b] - corners[a]) * t[:, None]
        acc[s] += p[s]
        cnt[s] += 1
    verts = origin + (cells + acc / cnt[:, None]) * spacing
    index = -np.ones((nx - 1, ny - 1, nz - 1), np.int64)
    index[tuple(cells.T)] = np.arange(len(cells))
    quads = []
    for axis in range(3):
        o1, o2 = [k for k in range(3) if k != axis]
        sl = [slice(None)] * 3
        a = inside[tuple(sl)]
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        change = a[tuple(lo)] != a[tuple(hi)]
        pos = np.argwhere(change)
        # the four cells around the edge need the edge away from the grid border
        ok = (pos[:, o1] >= 1) & (pos[:, o2] >= 1) & (pos[:, o1] < values.shape[o1] - 1) & \
             (pos[:, o2] < values.shape[o2] - 1)
        pos = pos[ok]
        flip = inside[tuple(pos.T)]
        ring = []
        for d1, d2 in ((0, 0), (-1, 0), (-1, -1), (0, -1)):
            c = pos.copy()
            c[:, o1] += d1
            c[:, o2] += d2
            ring.append(index[tuple(c.T)])
        q = np.stack(ring, 1)
        # orientation: outward normals (the inside test does not need it, the flipped test does)
        right_handed = (o1, o2) == ((axis + 1) % 3, (axis + 2) % 3)
        q = np.where((flip != right_handed)[:, None], q, q[:, ::-1])
        quads.append(q)
    return verts, np.concatenate(quads)


def _capsule_sdf(p, a, b, r):
    a, b = np.asarray(a, float), np.asarray(b, float)
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0, 1)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1) - r


# an upright figure facing -Y (Blender), left at +X, 1.8 tall: torso, head, arms 30 degrees down, legs, feet
FIGURE = [
    ((0, 0, 1.00), (0, 0, 1.26), 0.16),                    # torso
    ((0, 0, 1.66), (0, 0, 1.68), 0.11),                    # head
    ((0, 0, 1.36), (0, 0, 1.58), 0.055),                   # neck
    ((0.14, 0, 1.36), (0.80, 0, 1.00), 0.045),             # left arm
    ((-0.14, 0, 1.36), (-0.80, 0, 1.00), 0.045),           # right arm
    ((0.09, 0, 0.95), (0.11, 0, 0.12), 0.065),             # left leg
    ((-0.09, 0, 0.95), (-0.11, 0, 0.12), 0.065),           # right leg
    ((0.11, 0.02, 0.07), (0.11, -0.16, 0.05), 0.05),       # left foot
    ((-0.11, 0.02, 0.07), (-0.11, -0.16, 0.05), 0.05),     # right foot
]
LEFT_ARM_END = np.array([0.80, 0, 1.00])


def figure_mesh(spacing=0.02):
    lo, hi = np.array([-0.95, -0.3, -0.06]), np.array([0.95, 0.2, 1.86])
    axes = [np.arange(lo[k], hi[k] + spacing, spacing) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    d = np.min([_capsule_sdf(grid, a, b, r) for a, b, r in FIGURE], axis=0)
    return surface_nets(d, lo, spacing)


@pytest.fixture(scope="module")
def figure():
    return figure_mesh()


@pytest.fixture(scope="module")
def figure_rig(figure):
    v, f = figure
    return embed_skeleton(v, f, max_depth=7)


# ------------------------------------------------------------------------------------------ distance field

def test_sphere_field_matches_the_analytic_distance_and_sign():
    v, f = icosphere(3)
    df = build_distance_field(v, f, tau=0.01, max_depth=5)
    rng = np.random.default_rng(1)
    p = rng.uniform(-1.3, 1.3, (4000, 3))
    truth = np.linalg.norm(p, axis=1) - 1.0
    unit = df.normalization.to_unit(p)
    exact = df.exact(unit) / df.normalization.scale
    chord = 1 - np.cos(np.radians(8))  # a level-3 icosphere sits inside the sphere by at most this
    assert np.abs(exact - truth).max() < chord
    clear = np.abs(truth) > 2 * chord
    assert np.all(np.sign(exact[clear]) == np.sign(truth[clear]))
    # interpolated field: inside the mesh every cell was refined to tau
    inside = truth < -0.1
    interp = df.evaluate(unit[inside]) / df.normalization.scale
    assert np.abs(interp - truth[inside]).max() < 3 * df.tau / df.normalization.scale + chord
    assert np.all(interp < 0)
    # and the sign holds outside too (outside cells are coarse but keep their sign)
    out = truth > 0.1
    assert np.all(df.evaluate(unit[out]) > 0)


def test_box_field_matches_the_analytic_box_distance():
    size = np.array([2.0, 1.0, 0.6])
    v, f = box_mesh(size)
    df = build_distance_field(v, f, tau=0.005, max_depth=6)
    p = np.random.default_rng(2).uniform(-1.2, 1.2, (3000, 3)) * [1, 0.7, 0.5]
    q = np.abs(p) - size / 2
    truth = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)
    unit = df.normalization.to_unit(p)
    exact = df.exact(unit) / df.normalization.scale
    assert np.abs(exact - truth).max() < 1e-9
    inside = truth < -0.02
    interp = df.evaluate(unit[inside]) / df.normalization.scale
    # a box's field is piecewise linear: trilinear cells reproduce it except across the medial planes
    assert np.abs(interp - truth[inside]).max() < 3 * df.tau / df.normalization.scale


def test_flipped_normals_give_the_same_field():
    v, f = icosphere(2)
    a = build_distance_field(v, f, tau=0.01, max_depth=5)
    rng = np.random.default_rng(3)
    flip = rng.random(len(f)) < 0.5  # half the faces flipped: inconsistent orientation
    f2 = np.where(flip[:, None], f[:, ::-1], f)
    b = build_distance_field(v, f2, tau=0.01, max_depth=5)
    pts = rng.uniform(0, 1, (2000, 3))
    assert a.leaf_count == b.leaf_count
    assert np.allclose(a.leaf_values, b.leaf_values, atol=1e-12)
    assert np.allclose(a.evaluate(pts), b.evaluate(pts))


def test_a_small_hole_does_not_flip_the_inside():
    v, f = icosphere(3)
    top = np.argsort(-v[f].mean(1)[:, 2])[:3]  # three faces at the top pole removed
    holed = np.delete(f, top, axis=0)
    norm = Normalization.fit(v)
    inside = ParityInside(norm.to_unit(v)[holed])
    rng = np.random.default_rng(4)
    p = rng.uniform(-1.2, 1.2, (4000, 3))
    r = np.linalg.norm(p, axis=1)
    clear = np.abs(r - 1) > 0.05
    got = inside.inside(norm.to_unit(p[clear]))
    assert np.mean(got == (r[clear] < 1)) > 0.995


def test_bad_faces_are_named():
    v, f = icosphere(1)
    with pytest.raises(ValueError, match="out of range"):
        build_distance_field(v, f + 1000)


# ------------------------------------------------------------------------------------------ medial surface

def test_capsule_medial_points_lie_near_its_axis():
    # a diagonal axis: no octree face is parallel to it, as in a real character's limbs
    a, b, r = np.array([-0.35, -0.3, -0.35]), np.array([0.35, 0.3, 0.35]), 0.2
    spacing = 0.03
    lo = np.array([-0.6, -0.55, -0.6])
    axes = [np.arange(lo[k], -lo[k] + spacing, spacing) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    v, f = surface_nets(_capsule_sdf(grid, a, b, r), lo, spacing)
    df = build_distance_field(v, f, tau=0.005, max_depth=6)
    pts, _ = medial_points(df)
    assert len(pts) > 20
    p = df.normalization.from_unit(pts)
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0, 1)
    off_axis = np.linalg.norm(p - (a + t[:, None] * ab), axis=1)
    # the medial axis is the segment; the mesh's facets add ridges too shallow for 120 degrees
    assert np.median(off_axis) < 0.1 * r
    assert np.quantile(off_axis, 0.9) < 0.3 * r
    # and they cover the axis from end to end
    assert np.histogram(t, bins=5, range=(0, 1))[0].min() > 0


def test_box_medial_points_are_equidistant_from_two_faces():
    size = np.array([1.6, 0.8, 0.5])
    v, f = box_mesh(size)
    df = build_distance_field(v, f, tau=0.004, max_depth=7)
    pts, vals = medial_points(df)
    assert len(pts) > 20
    p = df.normalization.from_unit(pts)
    face_d = np.sort(np.concatenate([size / 2 - p, p + size / 2], axis=1), axis=1)
    gap = (face_d[:, 1] - face_d[:, 0]) * df.normalization.scale  # in unit-cube units
    assert np.quantile(gap, 0.95) < 2 * df.tau
    assert np.all(vals < -2 * df.tau)  # none within 2 tau of the surface


# ------------------------------------------------------------------------------------------ spheres, graph

def test_sphere_packing_invariants():
    rng = np.random.default_rng(5)
    pts = rng.uniform(0, 1, (3000, 3))
    radii = rng.uniform(0.01, 0.08, 3000)
    sp = pack_spheres(pts, radii)
    assert np.all(np.diff(sp.radii) <= 0)                        # largest first
    d = np.linalg.norm(sp.centers[:, None] - sp.centers[None], axis=2)
    earlier = np.tril(np.ones_like(d, bool), -1)                 # [i, j] with j < i: j placed before i
    assert np.all(d[earlier] >= np.broadcast_to(sp.radii[None, :], d.shape)[earlier] * (1 - 1e-9))
    # and every input point is inside some chosen sphere or is a centre
    dist = np.linalg.norm(pts[:, None] - sp.centers[None], axis=2)
    assert np.all((dist <= sp.radii[None] + 1e-12).any(1))


def test_figure_graph_is_connected(figure_rig):
    from kinect_mocap.rig.volume import medial_points as voxel_medial_points
    df = figure_rig.distance_field          # the repaired volume's field (rig.volume)
    pts, radii = voxel_medial_points(df)
    sp = pack_spheres(pts, radii)
    assert np.all(sp.radii <= -df.evaluate(sp.centers) + 1e-9)       # spheres inside the character
    g = build_graph(df, sp.centers, sp.radii)
    assert components(g).max() == 0
    assert np.all(np.isfinite(g.distances))
    assert len(g.centers) >= 7


# ------------------------------------------------------------------------------------------ skeleton

def test_embedding_skeleton_follows_the_capture_bones():
    sk = SKELETON
    assert sk.names[:J.JOINT_COUNT] == J.JOINTS
    red = sk.reduced
    assert [sk.names[j] for j in red.joints] == ["NECK", "PELVIS", "HEAD_TOP", "LEFT_HAND_TIP",
                                                 "RIGHT_HAND_TIP", "LEFT_TOE", "RIGHT_TOE"]
    # every degree-two joint (knees, elbows, hips, ...) is inside exactly one chain
    inner = np.concatenate([c[1:-1] for c in red.chains[1:]])
    assert sorted(inner.tolist()) == sorted(j for j in range(sk.size) if sk.degree()[j] == 2)
    assert len(sk.bone_segments()) == J.BONE_COUNT
    for (h, t), bone in zip(sk.bone_segments(), J.BONES):
        d = sk.rest[t] - sk.rest[h]
        if bone.head >= 0 and bone.tail >= 0 and bone.name.endswith(("HIP", "KNEE")):
            assert np.dot(d, bone.rest_direction) > 0.9 * np.linalg.norm(d)
    for j, m in enumerate(sk.mirror):
        assert np.allclose(sk.rest[m], sk.rest[j] * [-1, 1, 1])
    assert sk.foot[[sk.index("LEFT_TOE"), sk.index("RIGHT_TOE")]].all()


def test_canonical_rotation_puts_left_at_up_cross_forward():
    assert np.allclose(canonical_rotation("Z", "-Y"), np.eye(3))
    r = canonical_rotation("Y", "+Z")                # an OBJ facing +Z: left is +X
    assert np.allclose(r @ [1, 0, 0], [1, 0, 0]) and np.allclose(r @ [0, 1, 0], [0, 0, 1])
    with pytest.raises(RigError, match="different axes"):
        canonical_rotation("Z", "-Z")


# ------------------------------------------------------------------------------------------ embedding

def test_figure_embeds_hands_at_arm_ends_and_feet_at_the_bottom(figure_rig):
    res = figure_rig
    p = res.joint_positions
    sk = SKELETON
    tip = res.skeleton_joints[sk.index("LEFT_HAND_TIP")]
    assert np.linalg.norm(tip - LEFT_ARM_END) < 0.1
    rtip = res.skeleton_joints[sk.index("RIGHT_HAND_TIP")]
    assert np.linalg.norm(rtip - LEFT_ARM_END * [-1, 1, 1]) < 0.1
    assert p[J.L_HAND, 0] > 0.45 and p[J.R_HAND, 0] < -0.45     # hands out on their own side
    assert p[J.L_ELBOW, 0] > 0.25 and p[J.R_ELBOW, 0] < -0.25
    assert p[J.L_FOOT, 2] < 0.2 and p[J.R_FOOT, 2] < 0.2         # feet at the bottom
    assert p[J.L_FOOT, 0] > 0 > p[J.R_FOOT, 0]
    assert 0.35 < p[J.L_KNEE, 2] < 0.75
    assert p[J.HEAD, 2] > p[J.NECK, 2] > p[J.TORSO, 2] > res.pelvis[2]
    assert res.diagnostics["facing_check"] == "ok"
    assert set(res.stage_times) == {"discretization", "embedding", "refinement"}
    # bones: heads/tails for joints.BONES, the pelvis at the hips' mid-point
    assert res.bone_heads.shape == res.bone_tails.shape == (J.BONE_COUNT, 3)
    assert np.allclose(res.pelvis, 0.5 * (p[J.L_HIP] + p[J.R_HIP]))
    assert np.allclose(res.bone_heads[J.BONE_INDEX["LEFT_ELBOW"]], p[J.L_ELBOW])


@pytest.mark.slow
def test_embedding_is_invariant_to_scale_and_axes(figure, figure_rig):
    v, f = figure
    # the same figure in centimetres as a Y-up file facing +Z
    v2 = np.stack([v[:, 0], v[:, 2], -v[:, 1]], 1) * 100
    res = embed_skeleton(v2, f, up_axis="Y", forward="+Z", max_depth=7)
    back = np.stack([res.joint_positions[:, 0], -res.joint_positions[:, 2], res.joint_positions[:, 1]], 1) / 100
    # joints sit at sphere centres of a differently aligned octree: the same embedding within a few cm
    diff = np.linalg.norm(back - figure_rig.joint_positions, axis=1)
    assert diff.max() < 0.1 and diff.mean() < 0.05, diff


@pytest.mark.slow
def test_facing_the_wrong_way_swaps_sides_consistently(figure):
    v, f = figure
    res = embed_skeleton(v, f, forward="+Y", max_depth=7)
    p = res.joint_positions
    assert p[J.L_HAND, 0] < 0 < p[J.R_HAND, 0]                  # the character's left is now -X
    assert "backwards" in res.diagnostics["facing_check"]


def test_failures_are_clear_and_cancellable(figure):
    plane_v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    with pytest.raises(RigError, match="bad mesh input|no volume|no interior"):
        embed_skeleton(plane_v, [[0, 1, 2], [0, 2, 3], [0, 2, 1], [0, 3, 2]], max_depth=5)
    with pytest.raises(RigError, match="out of range"):
        embed_skeleton(plane_v, [[0, 1, 9], [0, 2, 3], [1, 2, 3], [0, 1, 3]])
    # two boxes: the second is a big loose part, an error naming where it is
    bv, bf = box_mesh([1.0, 0.6, 2.0])
    both_v = np.vstack([bv, bv + [4.0, 0, 0]])
    both_f = np.vstack([bf, bf + len(bv)])
    with pytest.raises(RigError, match=r"disconnected.*\(4|disconnected.*\(-?0"):
        embed_skeleton(both_v, both_f, tau=0.01, max_depth=5)
    calls = []
    with pytest.raises(RigCancelled, match="medial"):
        embed_skeleton(both_v, both_f, tau=0.01, max_depth=5, progress=lambda x, m: calls.append(m),
                       cancel=lambda: len(calls) >= 2)
    assert calls[0].startswith("discretization")


def test_simplified_copy_stays_on_the_surface():
    v, f = icosphere(5)                                   # 20480 triangles
    sv, sf, cell = simplify_by_clustering(v, f, max_faces=3000)
    assert len(sf) <= 1.2 * 3000 and len(sf) > 500
    assert sf.max() < len(sv)
    assert np.all(np.abs(np.linalg.norm(sv, axis=1) - 1) < cell)     # no vertex leaves the surface
    assert np.all((sf[:, 0] != sf[:, 1]) & (sf[:, 1] != sf[:, 2]) & (sf[:, 0] != sf[:, 2]))


def test_figure_with_holes_still_rigs(figure):
    v, f = figure
    rng = np.random.default_rng(7)
    holed = np.delete(f, rng.choice(len(f), 25, replace=False), axis=0)   # 25 quads missing
    res = embed_skeleton(v, holed)
    p = res.joint_positions
    assert p[J.L_HAND, 0] > 0.45 and p[J.R_HAND, 0] < -0.45
    assert p[J.L_FOOT, 2] < 0.25 and p[J.R_FOOT, 2] < 0.25
    assert p[J.HEAD, 2] > p[J.NECK, 2] > p[J.TORSO, 2] > res.pelvis[2]


# ------------------------------------------------------------------------------------------ real characters

def _load_obj(path):
    verts, faces = [], []
    for line in open(path, encoding="utf-8"):
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            faces.append([int(t.split("/")[0]) - 1 for t in line.split()[1:]])
    return np.array(verts), faces


@pytest.mark.slow
def test_pinocchio_demo_character_rigs_correctly():
    v, f = _load_obj(shared_path("meshes", "pinocchio", "test.obj"))   # Y up, facing +Z
    res = embed_skeleton(v, f, up_axis="Y", forward="+Z")
    p, sk = res.joint_positions, SKELETON
    height = v[:, 1].max() - v[:, 1].min()
    bottom = v[:, 1].min()
    # hands at the ends of the arms: the vertices farthest out on each side
    for tip_name, sign in (("LEFT_HAND_TIP", 1), ("RIGHT_HAND_TIP", -1)):
        end = v[np.argmax(sign * v[:, 0])]
        assert np.linalg.norm(res.skeleton_joints[sk.index(tip_name)] - end) < 0.15 * height
    assert p[J.L_HAND, 0] > p[J.L_ELBOW, 0] > p[J.L_SHOULDER, 0] > 0
    assert p[J.R_HAND, 0] < p[J.R_ELBOW, 0] < p[J.R_SHOULDER, 0] < 0
    for toe in ("LEFT_TOE", "RIGHT_TOE"):
        assert res.skeleton_joints[sk.index(toe), 1] - bottom < 0.1 * height
    for foot in (J.L_FOOT, J.R_FOOT):  # its boots are big: the ankles sit in their upper part
        assert p[foot, 1] - bottom < 0.25 * height
    assert p[J.L_FOOT, 0] > 0 > p[J.R_FOOT, 0]
    assert p[J.HEAD, 1] > p[J.NECK, 1] > p[J.TORSO, 1] > res.pelvis[1] > p[J.L_KNEE, 1]


@pytest.mark.slow
def test_makehuman_joints_against_ground_truth():
    v, f = _load_obj(shared_path("meshes", "makehuman_mpfb2", "derived", "base_body_only.obj"))
    bones = json.loads(shared_path("meshes", "makehuman_mpfb2", "derived",
                                   "gt_bones_game_engine.json").read_text())
    from kinect_mocap.rig.accuracy import capture_joints_from_heads
    gt = capture_joints_from_heads(lambda bone: bones[bone]["head"])
    res = embed_skeleton(v, f, up_axis="Y", forward="+Z")
    height = v[:, 1].max() - v[:, 1].min()
    err = np.linalg.norm(res.joint_positions - gt, axis=1) / height
    assert err.mean() < 0.04, err    # measured 2.5% (Pinocchio's own knees/elbows slide along limbs)
    assert err.max() < 0.08, err     # measured 4.3%
    # left is left: every left joint nearer its own ground truth than the mirrored one
    for j in range(J.JOINT_COUNT):
        m = J.MIRROR_JOINT[j]
        if m != j:
            assert np.linalg.norm(res.joint_positions[j] - gt[j]) < np.linalg.norm(res.joint_positions[j] - gt[m])

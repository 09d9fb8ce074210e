"""Skin attachment (rig/attach.py and its helpers) on a self-made capsule figure and on MakeHuman."""
from __future__ import annotations

import time

import numpy as np
import pytest

from blender_test_scenes.capsule_figure import capsule_figure
from kinect_mocap.rig import accuracy, attach, laplacian, mesh, visibility


@pytest.fixture(scope="module")
def figure():
    v, quads, joints_xyz = capsule_figure()
    names, heads, tails = attach.capture_bones(joints_xyz)
    return v, quads, names, heads, tails


@pytest.fixture(scope="module")
def figure_weights(figure):
    v, quads, names, heads, tails = figure
    return attach.attach(v, quads, heads, tails, names)


def _bone(names, name):
    return names.index(name)


# --- mesh utilities -------------------------------------------------------------------------
def test_triangulate_mixed_polygons_and_flat_layout():
    tris, poly = mesh.triangulate([[0, 1, 2, 3], [3, 2, 4], [0, 1, 5, 6, 7]])
    assert tris.tolist() == [[0, 1, 2], [0, 2, 3], [3, 2, 4], [0, 1, 5], [0, 5, 6], [0, 6, 7]]
    assert poly.tolist() == [0, 0, 1, 2, 2, 2]
    flat, _ = mesh.triangulate((np.array([0, 1, 2, 3, 3, 2, 4]), np.array([0, 4])))
    assert flat.tolist() == tris[:3].tolist()
    with pytest.raises(mesh.MeshError, match="face 1 has 2 corners"):
        mesh.triangulate([[0, 1, 2], [1, 2]])


def test_weld_keeps_order_and_joins_seams():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0], [1, 1, 0]], float)
    welded, faces = mesh.weld(v, [[0, 1, 2], [3, 4, 2]])
    assert welded.tolist() == [0, 1, 2, 1, 3]
    assert faces.tolist() == [[0, 1, 2], [1, 3, 2]]
    assert mesh.first_original(welded).tolist() == [0, 1, 2, 4]


def test_islands_boundary_and_non_manifold_edges():
    faces = np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4], [5, 6, 7]])
    n, labels = mesh.islands(9, faces)
    assert n == 3 and labels[0] == labels[4] and labels[5] != labels[0] and labels[8] not in labels[:8]
    report = mesh.edge_report(faces)
    assert report.non_manifold.tolist() == [[0, 1]]
    assert len(report.boundary) == 9


def test_unit_cube_transform_round_trip():
    v = np.random.default_rng(1).normal(size=(50, 3)) * 300 + 7
    t = mesh.unit_cube_transform(v)
    u = t.apply(v)
    assert np.isclose(np.ptp(u, 0).max(), 1) and u.min() >= -1e-12 and u.max() <= 1 + 1e-12
    assert np.allclose(t.invert(u), v)


# --- Laplacian -------------------------------------------------------------------------------
def test_cotangent_laplacian_is_symmetric_psd_with_true_areas(figure):
    v, quads, *_ = figure
    tris, _ = mesh.triangulate(quads)
    lap = laplacian.cotangent_laplacian(v, tris)
    L = lap.stiffness
    assert abs(L - L.T).max() < 1e-9
    assert np.abs(np.asarray(L.sum(1))).max() < 1e-9
    x = np.random.default_rng(0).normal(size=len(v))
    assert x @ (L @ x) >= -1e-9
    assert np.isclose(lap.areas.sum(), mesh.triangle_areas(v, tris).sum())
    # linear precision: a linear function has zero Laplacian at a flat patch's interior vertices
    g = np.stack(np.meshgrid(np.arange(6.0), np.arange(6.0), indexing="ij"), -1).reshape(-1, 2)
    g[(g % 5 != 0).all(1)] += np.random.default_rng(2).uniform(-0.3, 0.3, (16, 2))
    flat = np.column_stack([g, np.zeros(len(g))])
    ids = np.arange(36).reshape(6, 6)
    quads_flat = np.stack([ids[:-1, :-1], ids[1:, :-1], ids[1:, 1:], ids[:-1, 1:]], -1).reshape(-1, 4)
    lf = laplacian.cotangent_laplacian(flat, mesh.triangulate(quads_flat)[0]).stiffness
    interior = (g % 5 != 0).all(1)
    assert np.abs((lf @ (2 * flat[:, 0] - flat[:, 1]))[interior]).max() < 1e-9


def test_laplacian_survives_degenerate_triangles():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [1, 1, 1]], float)
    f = np.array([[0, 1, 2], [0, 1, 3], [1, 4, 2]])   # the second is a zero-area sliver
    lap = laplacian.cotangent_laplacian(v, f)
    assert np.isfinite(lap.stiffness.data).all() and lap.used_faces.tolist() == [True, False, True]


# --- visibility ------------------------------------------------------------------------------
def test_segment_visibility_ignores_orientation(figure):
    v, quads, names, heads, tails = figure
    tris, _ = mesh.triangulate(quads)
    left_hand = heads[_bone(names, "LEFT_ELBOW")] + [0.1, 0, 0]
    starts = np.array([left_hand, left_hand, [0, -0.5, 1.2]])
    ends = np.array([left_hand + [0.01, 0, 0], [0.1, 0, 0.95], [0, 0, 1.2]])
    for faces in (tris, tris[:, ::-1]):
        blocked = visibility.SegmentTester(v, faces).blocked(starts, ends)
        # inside the forearm; from the forearm through the air to the hip; from outside into the chest
        assert blocked.tolist() == [False, True, True]


def test_thin_folds_do_not_block_but_gaps_do():
    # two parallel squares 1 mm apart (the slit between two toes) and one 5 cm further on
    sq = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    v = np.vstack([sq + [0, 0, 0.1], sq + [0, 0, 0.101], sq + [0, 0, 0.151]])
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7], [8, 9, 10], [8, 10, 11]])
    start = [0.1, 0.2, 0.0]

    def crossings(tester, end):
        return next(k for k in range(5) if not tester.blocked([start], [end], allowed_crossings=k)[0])

    for tol, expected in ((0.0, [2, 3]), (0.003, [0, 1])):
        tester = visibility.SegmentTester(v, f, fold_tolerance=tol)
        assert [crossings(tester, [0.1, 0.2, z]) for z in (0.12, 0.2)] == expected, tol
    # a crossing right at the start is a crease the vertex sits in, not a wall
    crease = [0.1, 0.2, 0.1005]
    for tol, expected in ((0.0, [1, 2]), (0.003, [0, 1])):
        tester = visibility.SegmentTester(v, f, fold_tolerance=tol)
        got = [next(k for k in range(5) if not tester.blocked([crease], [[0.1, 0.2, z]], allowed_crossings=k)[0])
               for z in (0.12, 0.2)]
        assert got == expected, tol


# --- attachment --------------------------------------------------------------------------------
def test_capsule_weights_are_a_partition_of_unity(figure, figure_weights):
    v, *_ = figure
    w = figure_weights.dense()
    assert w.shape == (len(v), 18)
    assert (w >= 0).all() and (w <= 1).all()
    assert np.allclose(w.sum(1), 1, atol=1e-5)
    assert (w.max(1) > 0).all()


def test_capsule_limbs_follow_their_bones(figure, figure_weights):
    v, _, names, *_ = figure
    w = figure_weights.dense()
    dom = w.argmax(1)
    forearm_l = (v[:, 0] > 0.55) & (v[:, 0] < 0.68)
    forearm_r = (v[:, 0] < -0.55) & (v[:, 0] > -0.68)
    shin_l = (v[:, 0] > 0.03) & (v[:, 2] > 0.2) & (v[:, 2] < 0.42)
    head = v[:, 2] > 1.62
    assert (dom[forearm_l] == _bone(names, "LEFT_ELBOW")).mean() > 0.95
    assert (dom[forearm_r] == _bone(names, "RIGHT_ELBOW")).mean() > 0.95
    assert (dom[shin_l] == _bone(names, "LEFT_KNEE")).mean() > 0.95
    assert (np.isin(dom[head], [_bone(names, "HEAD"), _bone(names, "NECK")])).all()
    # no arm vertex is pulled by the torso side it faces
    arm_l = v[:, 0] > 0.3
    assert w[arm_l][:, [_bone(names, n) for n in ("LEFT_SHOULDER", "LEFT_ELBOW", "LEFT_HAND")]].sum(1).min() > 0.9


@pytest.mark.parametrize("scale", [0.01, 100.0])
def test_weights_do_not_depend_on_scale(figure, figure_weights, scale):
    v, quads, names, heads, tails = figure
    shift = np.array([3.0, -2.0, 5.0])
    w = attach.attach(v * scale + shift, quads, heads * scale + shift, tails * scale + shift, names)
    assert np.abs(w.dense() - figure_weights.dense()).max() < 1e-4


def test_flipped_normals_give_the_same_weights(figure, figure_weights):
    v, quads, names, heads, tails = figure
    # reversed winding, same diagonals (a fan from the same first corner)
    w = attach.attach(v, quads[:, [0, 3, 2, 1]], heads, tails, names)
    assert np.abs(w.dense() - figure_weights.dense()).max() < 1e-6
    # and half the faces flipped: an inconsistently wound mesh
    mixed = quads.copy()
    mixed[::2] = mixed[::2][:, [0, 3, 2, 1]]
    w = attach.attach(v, mixed, heads, tails, names)
    assert (w.dense().argmax(1) == figure_weights.dense().argmax(1)).mean() > 0.9


def test_split_seams_give_the_same_weights(figure, figure_weights):
    v, quads, names, heads, tails = figure
    # every face gets its own copy of its corners, the way a glTF export splits UV seams
    split_v = v[quads.ravel()]
    split_f = np.arange(len(split_v)).reshape(-1, 4)
    w = attach.attach(split_v, split_f, heads, tails, names).dense()
    assert np.abs(w - figure_weights.dense()[quads.ravel()]).max() < 1e-5


def _box(centre, size):
    c = np.asarray(centre, float)
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * size / 2
    quads = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]])
    return corners + c, quads


def test_loose_islands_outside_the_body_get_weights(figure, figure_weights):
    v, quads, names, heads, tails = figure
    # a prop in a glass case floating before the chest: the prop's every segment to a bone
    # crosses the case and the skin (no visible bone at all); the case sees through the skin only
    prop_v, prop_q = _box([0.0, -0.45, 1.32], 0.06)
    case_v, case_q = _box([0.0, -0.45, 1.32], 0.14)
    allv = np.vstack([v, prop_v, case_v, [[0.0, 0.5, 2.5]]])   # and one loose vertex
    allq = np.vstack([quads, prop_q + len(v), case_q + len(v) + 8])
    w = attach.attach(allv, allq, heads, tails, names)
    d = w.dense()
    assert (d.max(1) > 0).all() and np.allclose(d.sum(1), 1, atol=1e-5)
    assert w.stats["islands_without_visible_bone"] >= 2          # the prop and the loose vertex
    assert (d[len(v):len(v) + 8].argmax(1) == _bone(names, "TORSO")).all()      # prop, by distance
    assert d[-1].argmax() == _bone(names, "HEAD")
    # the body is not disturbed by the props
    assert np.abs(d[:len(v)] - figure_weights.dense()).max() < 1e-4


def test_mesh_with_a_hole_is_rigged(figure, figure_weights):
    v, quads, names, heads, tails = figure
    top = v[quads].mean(1)[:, 2] > 1.76       # cut the top of the skull open
    w = attach.attach(v, quads[~top], heads, tails, names)
    assert w.stats["boundary_edges"] > 0
    d = w.dense()
    assert (d.max(1) > 0).all() and np.allclose(d.sum(1), 1, atol=1e-5)
    dom = d.argmax(1)
    forearm = (v[:, 0] > 0.55) & (v[:, 0] < 0.68)
    assert (dom[forearm] == _bone(names, "LEFT_ELBOW")).mean() > 0.95


def test_non_manifold_fin_is_rigged(figure):
    v, quads, names, heads, tails = figure
    # a fin sharing one edge of the chest with the chest's two faces: three faces on that edge
    tris, _ = mesh.triangulate(quads)
    chest = np.flatnonzero((v[:, 1] < -0.1) & (np.abs(v[:, 2] - 1.2) < 0.03) & (np.abs(v[:, 0]) < 0.05))
    a, b = chest[:2]
    extra = np.vstack([v, (v[a] + v[b]) / 2 + [0, -0.1, 0]])
    faces = np.vstack([tris, [[a, b, len(v)]]])
    w = attach.attach(extra, faces, heads, tails, names)
    assert w.stats["non_manifold_edges"] >= 1
    assert np.allclose(w.dense().sum(1), 1, atol=1e-5)


def test_mesh_without_interior_is_refused_clearly(figure):
    _, _, names, heads, tails = figure
    plane_v = np.array([[-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], float)
    with pytest.raises(mesh.MeshError, match="no interior.*one plane"):
        attach.attach(plane_v, [[0, 1, 2, 3]], heads, tails, names)
    line = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], float)
    with pytest.raises(mesh.MeshError, match="degenerate"):
        attach.attach(line, [[0, 1, 2]], heads, tails, names)
    with pytest.raises(mesh.MeshError, match="no faces"):
        attach.attach(line, np.zeros((0, 3), int), heads, tails, names)


def test_simplified_copy_transfers_to_every_vertex(figure, figure_weights):
    v, quads, names, heads, tails = figure
    w = attach.attach(v, quads, heads, tails, names, simplify_to=800)
    assert w.stats["simplified_to"] <= 1100
    d = w.dense()
    assert d.shape == (len(v), 18) and np.allclose(d.sum(1), 1, atol=1e-5)
    agree = (d.argmax(1) == figure_weights.dense().argmax(1)).mean()
    assert agree > 0.85


def test_cancel_stops_the_solve(figure):
    v, quads, names, heads, tails = figure
    with pytest.raises(attach.Cancelled):
        attach.attach(v, quads, heads, tails, names, cancel=lambda: True)


# --- ground truth ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def makehuman():
    from conftest import shared_path
    return accuracy.load_makehuman(shared_path("meshes", "makehuman_mpfb2"))


def test_makehuman_ground_truth_reads_as_documented(makehuman):
    gt = makehuman
    assert gt.vertices.shape == (accuracy.BODY_VERTICES, 3)
    assert len(gt.bone_names) == 53 and np.isclose(gt.height, 16.6589, atol=1e-3)
    assert np.allclose(gt.weights.sum(1), 1)
    assert not gt.deforming()[gt.bone_names.index("Root")]
    j = accuracy.capture_joints_from_truth(gt)
    assert j[0, 1] > j[1, 1] > j[8, 1] > j[11, 1] > j[13, 1]     # head > neck > torso > knee > foot
    assert j[2, 0] > 0 > j[3, 0]                                # left shoulder at +X in OBJ space


def test_weight_metrics_on_known_cases():
    truth = np.array([[1, 0], [0.5, 0.5], [0, 1]], float)
    same = accuracy.weight_errors(truth, truth)
    assert same["mean_l1"] == 0 and same["dominant_agreement"] == 1 and same["precision"] == 1
    swapped = accuracy.weight_errors(truth[:, ::-1], truth)
    assert np.isclose(swapped["mean_l1"], 4 / 3) and np.isclose(swapped["dominant_agreement"], 1 / 3)
    empty = accuracy.weight_errors(np.zeros_like(truth), truth)
    assert empty["unweighted_vertices"] == 3 and empty["recall"] == 0
    je = accuracy.joint_errors(np.zeros((15, 3)), np.eye(15, 3), height=2.0)
    assert np.isclose(je["max_percent"], 50) and np.isclose(je["mean_percent"], 3 * 50 / 15)


@pytest.mark.slow
def test_makehuman_attachment_matches_ground_truth_closely(makehuman):
    gt = makehuman
    dm = gt.deforming()
    names = [n for n, d in zip(gt.bone_names, dm) if d]
    t0 = time.perf_counter()
    w = attach.attach(gt.vertices, gt.faces, gt.heads[dm], gt.tails[dm], names)
    assert time.perf_counter() - t0 < 60     # a sanity bound, not a benchmark
    e = accuracy.weight_errors(w.dense(), gt.weights[:, dm])
    assert e["unweighted_vertices"] == 0
    # Blender 5.0.1's Automatic Weights on this mesh and skeleton: L1 0.482, dominant 0.807
    # (compared in the same run in tests/test_rig_blender.py and bench/bench_rig.py)
    assert e["mean_l1"] < 0.5 and e["dominant_agreement"] > 0.8

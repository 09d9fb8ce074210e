"""Skin attachment by heat equilibrium (Baran & Popović 2007, §4).

For every bone i solve  −Δwᵢ + H wᵢ = H pᵢ  on the surface, Δ the cotangent Laplace–Beltrami
operator, H_jj = k·c / d_j² where d_j is the distance from vertex j to its nearest bone, k the number
of bones (nearly) that near, pᵢⱼ = 1/k when bone i is one of them, and H_jj = 0 when the segment
from the vertex to that bone leaves the character (Pinocchio's visibility). Multiplying by the
Voronoi areas M gives the symmetric system (L + M H) wᵢ = M H pᵢ, the same for every bone: it is
factorised once and back-substituted per bone, and Σᵢ wᵢ = 1 at every vertex by construction.

Choices, each measured on the MakeHuman ground truth (bench/bench_rig.py):
* distance is side-aware, as in Blender: divided by (1 + cos)/2 of the angle between the vertex's
  outward normal and the direction from the bone, so the bone the skin wraps wins over an equally
  near one across a gap. Normals are made outward from topology and signed volume, never taken
  from the file, so flipped or mixed windings change nothing;
* visibility counts crossings of the surface (orientation-free), allows one (a bone end poking
  through the skin) and ignores folds thinner than Pinocchio's tau (eyelids, lips, slits between
  toes), which the paper's distance-field test does not resolve either;
* c = 4, the sharpness Blender's bone heat has in effect.

Beyond the paper, so every vertex of any mesh gets weights:
* the system is block diagonal over connected components; a component that sees no bone at all
  (a prop floating outside the body) is attached to its nearest bones by distance, ignoring
  visibility, so no block is singular;
* a vertex in no usable face is bound to its nearest bone(s) directly;
* a separate small piece (an eye, a button: ``SMALL_PIECE``) takes, as one, the mean weights of the
  body's skin under it, so it moves rigidly with the skin it sits on (measured best of five ways,
  ``SMALL_PIECE_MODES``, by bench/bench_pieces.py);
* positions are normalised into the unit cube and duplicate (seam) vertices welded first, so the
  result does not depend on units, scale, normal orientation or how an exporter split the mesh.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components

from . import mesh as meshlib
from .laplacian import cotangent_laplacian
from .visibility import SegmentTester

# c in −Δw + c/d² w = ...: the paper's 1 diffuses more than artists do; 4 is what Blender's bone
# heat effectively uses (its Laplacian is a quarter of the Laplace–Beltrami operator) and is
# measured closer to the MakeHuman artist weights (see bench/bench_rig.py).
DEFAULT_C = 4.0
TIE = 1e-4                 # bones within this relative distance of the nearest count as equidistant
CANDIDATE_BONES = 8        # nearest bones tried, in order, when looking for a visible one
MIN_DISTANCE = 1e-6        # in unit-cube units: a vertex lying on a bone
SOLVE_FLOOR = 1e-5               # solved weights below this are zero (far below any pruning)
SINGLE_PRECISION_ABOVE = 30_000   # vertices beyond which the heat system is factored in float32
VERTEX_CHUNK = 8192
# One crossing is a bone end poking through the skin (artist rigs do it at toes and skull);
# two are a gap of air between the vertex and the bone.
ALLOWED_CROSSINGS = 1
# Folds of the surface thinner than Pinocchio's tau (its distance field's accuracy, in unit-cube
# units) do not hide a bone: eyelids, lips, the slits between toes and fingers.
FOLD_TOLERANCE = 0.003
BLENDER_PRUNE = "blender"  # Blender's ramp: < 0.025 dropped, 0.025..0.05 ramped to 0..0.05
# Separate small pieces (eyes, buttons, teeth: a connected piece spanning less than this fraction of
# the character's largest extent, never the biggest piece) and how they are weighted:
#   "heat"     heat diffusion on the piece's own surface, sources its visible nearest bones;
#   "nearest"  each vertex bound to its nearest bone(s) by distance;
#   "rigid"    the whole piece bound to the bone(s) nearest its centre (it moves rigidly);
#   "body"     each vertex takes the weights of the nearest vertex of the big pieces, i.e. the heat
#              solution of the body's surface where the piece sits (the repaired volume's surface
#              there): the piece follows the skin it is stuck on;
#   "body_rigid" the whole piece takes, as one, the mean of those weights over its vertices.
# Measured by bench/bench_pieces.py (docs/rigging.md): posed with the skeleton, how far each piece's
# vertices drift from the skin they sat on and how much the piece is stretched.
SMALL_PIECE = 0.1
SMALL_PIECE_MODES = ("heat", "nearest", "rigid", "body", "body_rigid")
DEFAULT_SMALL_PIECES = "body_rigid"


class Cancelled(Exception):
    """The caller's ``cancel()`` returned True."""


@dataclass
class Weights:
    names: tuple[str, ...]
    matrix: sp.csr_matrix                 # (V, B) float32, rows sum to 1
    stats: dict = field(default_factory=dict)

    def dense(self) -> np.ndarray:
        return np.asarray(self.matrix.todense(), dtype=np.float32)

    def dominant(self) -> np.ndarray:
        return np.asarray(self.matrix.argmax(axis=1)).ravel()


def closest_on_segments(points, heads, tails):
    """Closest points (N,B,3) and distances (N,B) from points (N,3) to segments (B,3)->(B,3)."""
    d = tails - heads
    dd = np.maximum((d * d).sum(1), 1e-300)
    t = np.einsum("nbk,bk->nb", points[:, None, :] - heads[None], d) / dd
    t = np.clip(t, 0.0, 1.0)
    closest = heads[None] + t[..., None] * d[None]
    return closest, np.linalg.norm(points[:, None, :] - closest, axis=2)


def _closest_pairs(points, heads, tails):
    """Row-wise closest point of points[i] on segment (heads[i], tails[i])."""
    d = tails - heads
    dd = np.maximum((d * d).sum(1), 1e-300)
    t = np.clip(((points - heads) * d).sum(1) / dd, 0.0, 1.0)
    return heads + t[:, None] * d


def outward_normals(vertices, faces, labels) -> np.ndarray:
    """Unit vertex normals pointing out of each island whatever the faces' winding: faces are first
    wound consistently across manifold edges, then an island whose signed volume is negative has
    its normals flipped; an island enclosing (almost) no volume, a
    sheet, gets zero normals so no bone is favoured by side."""
    v = np.asarray(vertices, float)
    f = meshlib.orient_faces(faces)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    fn = np.cross(b - a, c - a)
    n_isl = int(labels.max()) + 1 if len(labels) else 0
    face_isl = labels[f[:, 0]]
    centre = np.stack([np.bincount(labels, weights=v[:, k], minlength=n_isl) for k in range(3)], 1)
    centre /= np.maximum(np.bincount(labels, minlength=n_isl), 1)[:, None]
    rel = a - centre[face_isl]
    vol = np.bincount(face_isl, weights=(fn * rel).sum(1) / 6.0, minlength=n_isl)
    area = np.bincount(face_isl, weights=0.5 * np.linalg.norm(fn, axis=1), minlength=n_isl)
    sign = np.where(np.abs(vol) > 1e-3 * np.maximum(area, 1e-300) ** 1.5, np.sign(vol), 0.0)
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    vn *= sign[labels][:, None]
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return np.divide(vn, norm, out=np.zeros_like(vn), where=norm > 0)


def _nearest_bones(points, normals, heads, tails, n_keep):
    """Per point, the ``n_keep`` nearest bones (indices, distances), ascending; chunked.

    The distance is Blender's side-aware one: divided by (1 + cos)/2 of the angle between the
    outward normal and the direction from the bone, so a bone behind the surface (the one the skin
    wraps) wins over an equally near bone in front of it (an arm seen through the side of the
    chest). With zero normals (a sheet) it is the Euclidean distance up to a constant.
    """
    n = len(points)
    idx = np.empty((n, n_keep), np.int64)
    dist = np.empty((n, n_keep))
    # Everything as (N,B) matrix products: p·d, p·a, n·d, n·a (BLAS), no (N,B,3) temporaries.
    seg = tails - heads
    seg2 = np.maximum((seg * seg).sum(1), 1e-300)
    a_seg = (heads * seg).sum(1)
    a_a = (heads * heads).sum(1)
    for s in range(0, n, VERTEX_CHUNK):
        p = points[s:s + VERTEX_CHUNK]
        nrm = normals[s:s + VERTEX_CHUNK]
        p_seg = p @ seg.T
        p_a = p @ heads.T
        t = np.clip((p_seg - a_seg) / seg2, 0.0, 1.0)
        # |p - a - t·seg|² expanded
        rel2 = (p * p).sum(1)[:, None] - 2 * p_a + a_a
        d2 = rel2 - 2 * t * (p_seg - a_seg) + t * t * seg2
        d = np.sqrt(np.maximum(d2, 0.0))
        # n·(p - a - t·seg) / |…|
        n_side = (nrm * p).sum(1)[:, None] - nrm @ heads.T - t * (nrm @ seg.T)
        cos = n_side / np.maximum(d, 1e-300)
        d = d / (0.5 * (np.clip(cos, -1.0, 1.0) + 1.001))
        if n_keep < d.shape[1]:
            part = np.argpartition(d, n_keep - 1, axis=1)[:, :n_keep]
        else:
            part = np.broadcast_to(np.arange(d.shape[1]), d.shape).copy()
        pd = np.take_along_axis(d, part, 1)
        order = np.argsort(pd, axis=1, kind="stable")
        idx[s:s + VERTEX_CHUNK] = np.take_along_axis(part, order, 1)
        dist[s:s + VERTEX_CHUNK] = np.take_along_axis(pd, order, 1)
    return idx, dist


def _heat_sources(points, heads, tails, cand_idx, cand_d, tester, check, search_visible):
    """Which candidate bones are heat sources: (V,R) bool mask and the source distance.

    The sources of a vertex are its nearest bone and those (nearly) as near, each kept only if
    visible. With ``search_visible`` a vertex whose nearest bones are all hidden takes the nearest
    visible one further down its list (the paper's wording); without, it gets no source and its
    weights come from diffusion alone (Pinocchio's and Blender's code) — measured closer to artist
    weights. Rank by rank only the vertices that still need an answer are segment-tested.
    """
    n, r_max = cand_idx.shape
    source = np.zeros((n, r_max), bool)
    dmin = np.full(n, np.inf)
    nearest = cand_d[:, 0]
    vertex_ids = np.arange(n)
    for r in range(r_max):
        found = np.isfinite(dmin)
        reference = np.where(found | (not search_visible), np.where(found, dmin, nearest), np.inf)
        want = cand_d[:, r] <= reference * (1 + TIE) + 1e-12
        if search_visible:
            want |= ~found
        test = np.flatnonzero(want)
        if len(test) == 0:
            break
        check()
        bones = cand_idx[test, r]
        ends = _closest_pairs(points[test], heads[bones], tails[bones])
        visible = ~tester.blocked(points[test], ends, vertex_ids[test],
                                  allowed_crossings=ALLOWED_CROSSINGS)
        hit = test[visible]
        source[hit, r] = True
        newly = hit[~np.isfinite(dmin[hit])]
        dmin[newly] = cand_d[newly, r]
    return source, dmin


def _prune(w: np.ndarray, prune) -> np.ndarray:
    if prune == BLENDER_PRUNE:
        ramp = (w - 0.025) / 0.025 * 0.05
        w = np.where(w < 0.025, 0.0, np.where(w < 0.05, ramp, w))
    elif prune:
        w = np.where(w < float(prune), 0.0, w)
    return w


def attach(vertices, faces, bone_heads, bone_tails, bone_names, *, c: float = DEFAULT_C,
           prune=0.01, simplify_to: int | None = None, search_visible: bool = False,
           small_pieces: str = DEFAULT_SMALL_PIECES,
           progress: Callable[[float, str], None] | None = None,
           cancel: Callable[[], bool] | None = None) -> Weights:
    """Heat-equilibrium skin weights of every vertex for every bone.

    ``faces`` are triangles (T,3) or polygons (see :func:`mesh.triangulate`); ``prune`` drops weights
    below it and renormalises (``"blender"`` for Blender's ramp, 0/None to keep all); with
    ``simplify_to`` a mesh with more (welded) vertices is attached on a clustered copy of about that
    many vertices and the weights transferred; ``small_pieces`` says how separate small pieces are
    weighted (``SMALL_PIECE_MODES``). Raises :class:`mesh.MeshError` naming the problem for
    a mesh with no interior, :class:`Cancelled` when ``cancel()`` turns true.
    """
    t_start = time.perf_counter()
    stats: dict = {}
    report = progress or (lambda f, m: None)
    if small_pieces not in SMALL_PIECE_MODES:
        raise ValueError(f"small_pieces: expected one of {', '.join(SMALL_PIECE_MODES)}, got {small_pieces!r}")

    def check():
        if cancel is not None and cancel():
            raise Cancelled("skin attachment cancelled")

    names = tuple(str(n) for n in bone_names)
    verts = np.asarray(vertices, float)
    heads = np.asarray(bone_heads, float).reshape(-1, 3)
    tails = np.asarray(bone_tails, float).reshape(-1, 3)
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise meshlib.MeshError(f"vertices must be (V,3), got shape {verts.shape}")
    if len(heads) == 0 or len(heads) != len(tails) or len(heads) != len(names):
        raise ValueError(f"need as many bone heads, tails and names (got {len(heads)}, {len(tails)}, "
                         f"{len(names)}) and at least one bone")
    if not (np.isfinite(heads).all() and np.isfinite(tails).all()):
        bad = int(np.flatnonzero(~(np.isfinite(heads).all(1) & np.isfinite(tails).all(1)))[0])
        raise ValueError(f"bone {names[bad]!r} has a non-finite head or tail")
    tris, _ = meshlib.triangulate(faces)
    if len(tris) and (tris.min() < 0 or tris.max() >= len(verts)):
        raise meshlib.MeshError(f"a face refers to vertex {int(tris.max())} but the mesh has "
                                f"{len(verts)} vertices")
    if len(tris) == 0:
        raise meshlib.MeshError(f"mesh has no faces ({len(verts)} loose vertices): no surface to "
                                "attach a skin to")

    # --- normalise, weld ---------------------------------------------------------------------
    unit = meshlib.unit_cube_transform(verts)
    v_unit = unit.apply(verts)
    h_unit, t_unit = unit.apply(heads), unit.apply(tails)
    welded_of, wfaces = meshlib.weld(v_unit, tris)
    wfaces = meshlib.drop_degenerate_faces(wfaces)
    rep = meshlib.first_original(welded_of)
    wv = v_unit[rep]
    n = len(wv)
    _check_has_interior(wv, wfaces)
    stats["vertices"] = len(verts)
    stats["welded_vertices"] = n
    stats["triangles"] = len(tris)

    if simplify_to is not None and n > simplify_to:
        _, labels = meshlib.islands(n, wfaces)
        sv, sf, cluster = meshlib.cluster_simplify(wv, wfaces, labels, simplify_to)
        report(0.05, f"attaching on a simplified copy ({len(sv)} of {n} vertices)")
        inner = attach(sv, sf, h_unit, t_unit, names, c=c, prune=prune, simplify_to=None,
                       small_pieces=small_pieces, progress=lambda f, m: report(0.05 + 0.9 * f, m), cancel=cancel)
        m = inner.matrix[cluster][welded_of].tocsr()
        stats.update({f"simplified_{k}": v for k, v in inner.stats.items()})
        stats["simplified_to"] = len(sv)
        stats["seconds"] = time.perf_counter() - t_start
        return Weights(names, m.astype(np.float32), stats)

    # --- operator and heat sources -----------------------------------------------------------
    report(0.0, "cotangent Laplacian")
    t0 = time.perf_counter()
    lap = cotangent_laplacian(wv, wfaces)
    used = wfaces[lap.used_faces]
    edges = meshlib.edge_report(wfaces)
    stats["boundary_edges"] = len(edges.boundary)
    stats["non_manifold_edges"] = len(edges.non_manifold)
    stats["sliver_faces"] = int((~lap.used_faces).sum())
    stats["t_laplacian"] = time.perf_counter() - t0
    check()

    report(0.15, "visibility of bones")
    t0 = time.perf_counter()
    n_comp, comp = connected_components(meshlib.adjacency(n, used), directed=False)
    normals = outward_normals(wv, used, comp)
    n_keep = min(len(names), CANDIDATE_BONES if search_visible else 4)
    cand_idx, cand_d = _nearest_bones(wv, normals, h_unit, t_unit, n_keep)
    stats["t_nearest_bones"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    tester = SegmentTester(wv, wfaces, fold_tolerance=FOLD_TOLERANCE)
    source, dmin = _heat_sources(wv, h_unit, t_unit, cand_idx, cand_d, tester, check,
                                 search_visible)
    stats["t_visibility"] = time.perf_counter() - t0

    # --- components that see no bone: attach by distance ------------------------------------
    has_source = np.bincount(comp, weights=np.isfinite(dmin).astype(float), minlength=n_comp) > 0
    in_face = np.zeros(n, bool)
    in_face[used.ravel()] = True
    blind = ~has_source[comp] | ~in_face
    if blind.any():
        source[blind] = cand_d[blind] <= cand_d[blind, :1] * (1 + TIE) + 1e-12
        dmin[blind] = cand_d[blind, 0]
    stats["islands"] = int(n_comp)
    stats["islands_without_visible_bone"] = int(len(np.unique(comp[blind])))
    stats["vertices_without_visible_bone"] = int((~np.isfinite(dmin)).sum())

    k = source.sum(1)
    d = np.maximum(np.where(np.isfinite(dmin), dmin, 1.0), MIN_DISTANCE)
    heat = np.where(k > 0, k * c / d ** 2, 0.0)
    mean_area = lap.areas[in_face].mean() if in_face.any() else 1.0
    area = np.where(in_face, np.maximum(lap.areas, 1e-6 * mean_area), mean_area)
    mh = area * heat

    # --- factorise once, back-substitute per bone --------------------------------------------
    report(0.35, "factorising the heat system")
    t0 = time.perf_counter()
    system = (lap.stiffness + sp.diags(mh)).tocsc()
    # SPD by construction: symmetric ordering and no pivoting (4x faster than SuperLU's default);
    # single precision on big meshes halves the triangular solves' memory traffic (weights need
    # ~1e-5 relative accuracy, measured 1.4e-5 on a 53k-vertex body).
    if n > SINGLE_PRECISION_ABOVE:
        system = system.astype(np.float32)
    try:
        lu = spla.splu(system, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options=dict(SymmetricMode=True, Equil=False))
    except RuntimeError as exc:  # singular despite the per-component fix: name it, do not guess
        raise meshlib.MeshError(f"heat system is singular ({exc}); the mesh has a part the "
                                "solver cannot handle") from exc
    stats["t_factorise"] = time.perf_counter() - t0
    check()

    rows = np.repeat(np.arange(n), n_keep)[source.ravel()]
    bones = cand_idx.ravel()[source.ravel()]
    vals = (mh / np.maximum(k, 1))[rows]
    rhs = sp.csc_matrix((vals, (rows, bones)), shape=(n, len(names)))

    t0 = time.perf_counter()
    n_bones = len(names)
    # Columns are kept sparse as they are solved (entries above SOLVE_FLOOR), so memory grows with
    # the weights a skin really has, not with vertices x bones.
    rows_out, cols_out, vals_out = [], [], []
    dtype = system.dtype
    for j in range(n_bones):
        # one right-hand side at a time: SuperLU's multi-RHS solve is slower than the loop
        check()
        if j % 4 == 0:
            report(0.4 + 0.55 * j / n_bones, f"solving bone {j + 1} of {n_bones}")
        col = rhs[:, j]
        if col.nnz == 0:
            continue
        x = lu.solve(np.asarray(col.toarray(), dtype).ravel())
        keep = np.flatnonzero(x > SOLVE_FLOOR)
        rows_out.append(keep)
        cols_out.append(np.full(len(keep), j, np.int64))
        vals_out.append(np.minimum(x[keep], 1.0).astype(np.float32))
    stats["t_solve"] = time.perf_counter() - t0

    raw = sp.csr_matrix((np.concatenate(vals_out), (np.concatenate(rows_out), np.concatenate(cols_out))),
                        shape=(n, n_bones), dtype=np.float32)
    raw = _normalise_rows(raw)
    pruned = raw.copy()
    pruned.data = _prune(pruned.data, prune).astype(np.float32)
    pruned.eliminate_zeros()
    matrix = _normalise_rows(pruned, fallback=raw)
    if small_pieces != "heat":
        matrix = _reweight_small_pieces(matrix, wv, wfaces, h_unit, t_unit, small_pieces, stats)
    matrix = matrix[welded_of].tocsr()
    stats["seconds"] = time.perf_counter() - t_start
    report(1.0, "skin attached")
    return Weights(names, matrix, stats)


def small_piece_labels(vertices, faces) -> np.ndarray:
    """Per vertex, True when it belongs to a separate small piece (``SMALL_PIECE``)."""
    v = np.asarray(vertices, float)
    n_isl, labels = meshlib.islands(len(v), faces)
    size = np.bincount(labels, minlength=n_isl)
    lo = np.full((n_isl, 3), np.inf)
    hi = np.full((n_isl, 3), -np.inf)
    np.minimum.at(lo, labels, v)
    np.maximum.at(hi, labels, v)
    extent = np.where(size > 0, (hi - lo).max(1), np.inf)
    small = extent < SMALL_PIECE * float(np.ptp(v, axis=0).max())
    small[int(np.argmax(size))] = False
    return small[labels]


def reweight_small_pieces_across(meshes, weights, bone_heads, bone_tails,
                                 mode: str = DEFAULT_SMALL_PIECES) -> list:
    """The small-piece rule over a character made of several mesh objects (eyes as objects of their
    own), which :func:`attach` weights one at a time: ``meshes`` are (vertices, triangles) in one
    space, ``weights`` their :class:`Weights`; returns new ``Weights``, the pieces small against the
    whole character re-weighted by ``mode`` from the big pieces of all of them."""
    if mode not in SMALL_PIECE_MODES:
        raise ValueError(f"small_pieces: expected one of {', '.join(SMALL_PIECE_MODES)}, got {mode!r}")
    if mode == "heat" or len(meshes) < 2:
        return list(weights)
    sizes = [len(np.asarray(v)) for v, _ in meshes]
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    v = np.concatenate([np.asarray(m[0], float) for m in meshes])
    tris = np.concatenate([meshlib.triangulate(m[1])[0] + o for m, o in zip(meshes, offsets)])
    unit = meshlib.unit_cube_transform(v)
    vu = unit.apply(v)
    welded_of, wfaces = meshlib.weld(vu, tris)
    rep = meshlib.first_original(welded_of)
    stacked = sp.vstack([w.matrix for w in weights]).tocsr()
    stats: dict = {}
    new = _reweight_small_pieces(stacked[rep], vu[rep], wfaces, unit.apply(np.asarray(bone_heads, float)),
                                 unit.apply(np.asarray(bone_tails, float)), mode, stats)
    new = new[welded_of].tocsr()
    small = small_piece_labels(vu[rep], wfaces)[welded_of]
    out = []
    for k, w in enumerate(weights):
        lo, hi = offsets[k], offsets[k + 1]
        st = dict(w.stats, small_piece_vertices=int(small[lo:hi].sum()), small_pieces=mode)
        out.append(Weights(w.names, new[lo:hi].astype(np.float32), st))
    return out


def _reweight_small_pieces(matrix, v, faces, heads, tails, mode, stats):
    small = small_piece_labels(v, faces)
    stats["small_piece_vertices"] = int(small.sum())
    stats["small_pieces"] = mode
    if not small.any() or small.all():
        return matrix
    idx = np.flatnonzero(small)
    n_b = len(heads)
    if mode in ("body", "body_rigid"):
        from scipy.spatial import cKDTree
        big = np.flatnonzero(~small)
        _, near = cKDTree(v[big]).query(v[idx])
        rows = matrix[big[near]]
        if mode == "body_rigid":
            _, labels = meshlib.islands(len(v), faces)
            piece = np.unique(labels[idx], return_inverse=True)[1].ravel()
            count = np.bincount(piece).astype(np.float32)
            member = sp.csr_matrix((1.0 / count[piece], (piece, np.arange(len(idx)))),
                                   shape=(len(count), len(idx)), dtype=np.float32)
            rows = (member @ rows)[piece]
    else:
        if mode == "rigid":
            n_isl, labels = meshlib.islands(len(v), faces)
            centre = np.stack([np.bincount(labels, weights=v[:, k], minlength=n_isl) for k in range(3)], 1)
            centre /= np.maximum(np.bincount(labels, minlength=n_isl), 1)[:, None]
            points = centre[labels[idx]]
        else:
            points = v[idx]
        _, d = closest_on_segments(points, heads, tails)
        near = d <= d.min(1, keepdims=True) * (1 + TIE) + 1e-12
        rows = sp.csr_matrix(near / near.sum(1, keepdims=True), dtype=np.float32)
    keep = sp.diags((~small).astype(np.float32)) @ matrix
    put = sp.csr_matrix((np.ones(len(idx), np.float32), (idx, np.arange(len(idx)))), shape=(len(v), len(idx)))
    return (keep + put @ rows).tocsr().astype(np.float32)


def _normalise_rows(m: sp.csr_matrix, fallback: sp.csr_matrix | None = None) -> sp.csr_matrix:
    """Rows scaled to sum 1; a row left empty (pruned to nothing) keeps its strongest bone of
    ``fallback`` at weight 1 rather than no influence at all."""
    m = m.tocsr(copy=True)
    s = np.asarray(m.sum(axis=1)).ravel()
    empty = np.flatnonzero(s <= 0)
    if len(empty):
        src = fallback if fallback is not None else m
        best = np.asarray(src[empty].argmax(axis=1)).ravel()
        m = (m + sp.csr_matrix((np.ones(len(empty), np.float32), (empty, best)), shape=m.shape)).tocsr()
        s = np.asarray(m.sum(axis=1)).ravel()
    m.data = (m.data / np.repeat(s, np.diff(m.indptr))).astype(np.float32)
    return m


def check_mesh(vertices, faces) -> None:
    """Fail fast, with the reason, on a mesh no skin can be attached to (no faces, no area, flat):
    cheap enough to run before the minutes-long embedding."""
    verts = np.asarray(vertices, float)
    tris, _ = meshlib.triangulate(faces)
    if len(tris) == 0:
        raise meshlib.MeshError(f"mesh has no faces ({len(verts)} loose vertices)")
    if tris.min() < 0 or tris.max() >= len(verts):
        raise meshlib.MeshError(f"a face refers to vertex {int(tris.max())} but the mesh has "
                                f"{len(verts)} vertices")
    unit = meshlib.unit_cube_transform(verts)
    _check_has_interior(unit.apply(verts), meshlib.drop_degenerate_faces(tris))


def _check_has_interior(v, f):
    area = meshlib.triangle_areas(v, f)
    if len(f) == 0 or area.sum() <= 1e-12:
        raise meshlib.MeshError(f"mesh is degenerate: its {len(f)} faces have no area, so it has no "
                                "surface or interior to attach a skin to")
    thin = meshlib.flatness(v)
    if thin < 1e-6:
        raise meshlib.MeshError("mesh has no interior: all its vertices lie in one plane (thickness "
                                f"{thin:.1e} of its width), so no bone can be inside it; give it "
                                "thickness (Solidify) or rig it as part of a closed body")


def capture_bones(joint_positions) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """Names, heads and tails of the capture armature's bones (``joints.BONES``) from the 15 joint
    positions (Blender axes): heads and tails at the joints, the PELVIS head mid-hips, a leaf bone
    (HEAD, hands, feet) continuing along its rest direction for half its parent's length."""
    from ..core import joints as J
    p = np.asarray(joint_positions, float).reshape(J.JOINT_COUNT, 3)
    heads, tails = [], []
    for b in J.BONES:
        heads.append(J.pelvis_point(p) if b.head == J.PELVIS_HEAD else p[b.head])
        tails.append(None if b.tail == J.LEAF else p[b.tail])
    for i, b in enumerate(J.BONES):
        if tails[i] is None:
            parent = J.BONE_INDEX[b.parent]
            length = 0.5 * float(np.linalg.norm(tails[parent] - heads[parent]))
            tails[i] = heads[i] + np.asarray(b.rest_direction, float) * max(length, 1e-3)
    return tuple(b.name for b in J.BONES), np.array(heads), np.array(tails)

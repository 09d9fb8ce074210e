"""Pure triangle-mesh utilities the rigging steps share (numpy + scipy, no bpy).

Every tolerance here is relative to the mesh's own size, so a character in millimetres and the same
character in kilometres are treated alike.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components


class MeshError(ValueError):
    """A mesh the rigger cannot handle; the message names the part and why."""


def triangulate(polygons) -> tuple[np.ndarray, np.ndarray]:
    """Fan-triangulate polygons -> (triangles (T,3) int64, polygon index of each triangle (T,)).

    ``polygons`` is a (F,k) array, or a sequence of vertex-index sequences of any length >= 3, or a
    pair ``(loop_vertices, loop_starts)`` in Blender's flat layout. Fans are exact for the convex
    quads and n-gons characters are made of; Blender's own triangulation is used by the bpy layer.
    """
    if isinstance(polygons, tuple) and len(polygons) == 2 and np.ndim(polygons[0]) == 1:
        loops = np.asarray(polygons[0], np.int64)
        starts = np.asarray(polygons[1], np.int64)
        sizes = np.diff(np.append(starts, len(loops)))
    else:
        arr = None
        try:
            arr = np.asarray(polygons, dtype=np.int64)
        except (ValueError, TypeError):
            arr = None
        if arr is not None and arr.ndim == 2:
            if arr.shape[1] < 3:
                raise MeshError(f"faces have {arr.shape[1]} corners, a face needs at least 3")
            if arr.shape[1] == 3:
                return arr.copy(), np.arange(len(arr))
            loops = arr.ravel()
            sizes = np.full(len(arr), arr.shape[1], np.int64)
            starts = np.arange(len(arr), dtype=np.int64) * arr.shape[1]
        else:
            seqs = [np.asarray(p, np.int64) for p in polygons]
            sizes = np.array([len(p) for p in seqs], np.int64)
            loops = np.concatenate(seqs) if seqs else np.zeros(0, np.int64)
            starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]) if seqs else np.zeros(0, np.int64)
    bad = np.flatnonzero(sizes < 3)
    if len(bad):
        raise MeshError(f"face {int(bad[0])} has {int(sizes[bad[0]])} corners, a face needs at least 3")
    n_tri = sizes - 2
    poly = np.repeat(np.arange(len(sizes)), n_tri)
    # k-th triangle of a fan: corners 0, k+1, k+2 of its polygon
    k = np.arange(n_tri.sum()) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri)
    base = starts[poly]
    tris = np.stack([loops[base], loops[base + k + 1], loops[base + k + 2]], axis=1)
    return tris, poly


@dataclass(frozen=True)
class UnitTransform:
    """``normalised = (original - offset) * scale``; the mesh fits in the unit cube, centred."""
    offset: np.ndarray
    scale: float

    def apply(self, points) -> np.ndarray:
        return (np.asarray(points, float) - self.offset) * self.scale

    def invert(self, points) -> np.ndarray:
        return np.asarray(points, float) / self.scale + self.offset


def unit_cube_transform(vertices) -> UnitTransform:
    """The transform that puts the bounding box in the unit cube: longest side 1, centre at 0.5."""
    v = np.asarray(vertices, float)
    if len(v) == 0 or not np.isfinite(v).all():
        raise MeshError("mesh has no vertices or non-finite vertex coordinates")
    lo, hi = v.min(0), v.max(0)
    extent = float((hi - lo).max())
    if extent <= 0:
        raise MeshError("mesh has no extent: all vertices at one point")
    scale = 1.0 / extent
    return UnitTransform(offset=0.5 * (lo + hi) - 0.5 / scale, scale=scale)


def weld(vertices, faces, tolerance: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices closer than ``tolerance`` × the bounding-box diagonal (UV/normal seams split
    vertices in glTF/FBX, which would cut the heat flow at every seam).

    Returns ``(welded_of_original (V,), welded faces (T,3))``. Welded ids are numbered in order of
    first appearance, so the representative of every group is its lowest original index and
    ``vertices[first_original[w]]`` is welded vertex ``w``'s position.
    """
    v = np.asarray(vertices, float)
    diag = float(np.linalg.norm(v.max(0) - v.min(0))) if len(v) else 0.0
    q = max(diag * tolerance, np.finfo(float).tiny)
    # A KD-tree pair search, not quantisation: rounding splits pairs that straddle a cell edge.
    from scipy.spatial import cKDTree
    pairs = cKDTree(v).query_pairs(q, output_type="ndarray") if len(v) else np.zeros((0, 2), int)
    n = len(v)
    if len(pairs):
        g = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
        _, label = connected_components(g, directed=False)
    else:
        label = np.arange(n)
    # renumber labels by first appearance
    _, first = np.unique(label, return_index=True)
    order = np.argsort(first)
    remap = np.empty(len(first), np.int64)
    remap[order] = np.arange(len(first))
    _, inverse = np.unique(label, return_inverse=True)
    welded = remap[inverse]
    f = welded[np.asarray(faces, np.int64)]
    return welded, f


def first_original(welded_of_original: np.ndarray) -> np.ndarray:
    """For each welded vertex, the lowest original index mapped to it."""
    n = int(welded_of_original.max()) + 1 if len(welded_of_original) else 0
    out = np.full(n, np.iinfo(np.int64).max, np.int64)
    np.minimum.at(out, welded_of_original, np.arange(len(welded_of_original)))
    return out


def drop_degenerate_faces(faces) -> np.ndarray:
    """Faces whose three corners are distinct (welding can collapse a sliver to an edge)."""
    f = np.asarray(faces, np.int64)
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])
    return f[keep]


def adjacency(n_vertices: int, faces) -> sp.csr_matrix:
    f = np.asarray(faces, np.int64)
    i = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    j = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    a = sp.coo_matrix((np.ones(len(i), np.int8), (i, j)), shape=(n_vertices, n_vertices)).tocsr()
    return a + a.T


def islands(n_vertices: int, faces) -> tuple[int, np.ndarray]:
    """Connected components through faces: ``(count, label per vertex)``; a vertex in no face is
    its own island."""
    return connected_components(adjacency(n_vertices, faces), directed=False)


@dataclass(frozen=True)
class EdgeReport:
    edges: np.ndarray          # (E,2) unique undirected edges, sorted pairs
    face_count: np.ndarray     # (E,) faces using each edge
    boundary: np.ndarray       # (Eb,2) edges with one face
    non_manifold: np.ndarray   # (En,2) edges with three or more faces


def edge_report(faces) -> EdgeReport:
    f = np.asarray(faces, np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e.sort(axis=1)
    edges, counts = np.unique(e, axis=0, return_counts=True)
    return EdgeReport(edges, counts, edges[counts == 1], edges[counts >= 3])


def triangle_areas(vertices, faces) -> np.ndarray:
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    return 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)


def flatness(vertices) -> float:
    """Thinnest principal extent over the widest (0 for points in one plane or on one line)."""
    v = np.asarray(vertices, float)
    if len(v) < 4:
        return 0.0
    s = np.linalg.svd(v - v.mean(0), compute_uv=False)
    return float(s[-1] / s[0]) if s[0] > 0 else 0.0


def cluster_simplify(vertices, faces, labels, target_vertices: int):
    """Vertex-clustering decimation for huge meshes: vertices sharing a grid cell *and* an island
    merge (islands never fuse, so a hand keeps its fingers apart as far as the grid allows).

    Returns ``(simple_vertices, simple_faces, cluster_of_vertex)``; a full-mesh vertex takes the
    weights of its cluster, which is how attachment on the copy is transferred back.
    """
    v = np.asarray(vertices, float)
    n = len(v)
    if target_vertices >= n:
        return v, np.asarray(faces, np.int64), np.arange(n)
    lo = v.min(0)
    extent = float((v.max(0) - lo).max())
    # The occupied cells of a surface grow with the square of the resolution.
    res = max(8, int(np.sqrt(target_vertices / 6.0) * 2))
    while True:
        cell = np.floor((v - lo) / extent * res).clip(0, res - 1).astype(np.int64)
        key = ((cell[:, 0] * (res + 1) + cell[:, 1]) * (res + 1) + cell[:, 2]) * (int(labels.max()) + 1) \
            + labels
        uniq, cluster = np.unique(key, return_inverse=True)
        if len(uniq) <= target_vertices * 1.3 or res <= 8:
            break
        res = int(res * 0.85)
    counts = np.bincount(cluster)
    simple = np.stack([np.bincount(cluster, weights=v[:, k]) for k in range(3)], 1) / counts[:, None]
    f = cluster[np.asarray(faces, np.int64)]
    f = drop_degenerate_faces(f)
    return simple, f, cluster


def orient_faces(faces) -> np.ndarray:
    """The faces rewound so that every manifold edge is traversed in opposite directions by its two
    faces (a consistent orientation per edge-connected patch; which of the two is decided later,
    by the patch's signed volume). Non-manifold edges do not propagate orientation."""
    f = np.asarray(faces, np.int64)
    n_f = len(f)
    if n_f == 0:
        return f.copy()
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    face_of = np.tile(np.arange(n_f), 3)
    key = np.sort(directed, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    k = key[order]
    same_next = (k[1:] == k[:-1]).all(1)
    # runs of identical undirected edges; manifold = runs of exactly two
    start = np.flatnonzero(np.concatenate([[True], ~same_next]))
    length = np.diff(np.append(start, len(k)))
    pair = start[length == 2]
    a, b = order[pair], order[pair + 1]
    fa, fb = face_of[a], face_of[b]
    # consistent when the two faces run the edge in opposite directions
    consistent = directed[a, 0] == directed[b, 1]
    sign_edge = np.where(consistent, 1, -1)
    # One breadth-first search for all patches: a virtual face n_f is joined to the first face
    # of every patch (its relation +1), so each patch keeps the winding of that face.
    n_patch, patch = connected_components(
        sp.coo_matrix((np.ones(len(fa)), (fa, fb)), shape=(n_f, n_f)), directed=False)
    _, first_face = np.unique(patch, return_index=True)
    va = np.concatenate([fa, np.full(n_patch, n_f)])
    vb = np.concatenate([fb, first_face])
    vs = np.concatenate([sign_edge, np.ones(n_patch, np.int64)])
    g = sp.coo_matrix((np.ones(len(va)), (va, vb)), shape=(n_f + 1, n_f + 1)).tocsr()
    lookup_key = np.concatenate([va * (n_f + 1) + vb, vb * (n_f + 1) + va])
    lookup_val = np.concatenate([vs, vs])
    srt = np.argsort(lookup_key)
    lookup_key, lookup_val = lookup_key[srt], lookup_val[srt]
    from scipy.sparse.csgraph import breadth_first_order
    order_f, pred = breadth_first_order(g, n_f, directed=False, return_predecessors=True)
    child = order_f[1:]
    parent = pred[child]
    rel = lookup_val[np.searchsorted(lookup_key, child * (n_f + 1) + parent)]
    # The winding of a face relative to its patch's first face is the product of the relations
    # along its tree path: pointer jumping multiplies them in O(log depth) vectorised rounds.
    jump = np.full(n_f + 1, n_f, np.int64)
    jump[child] = parent
    flip = np.ones(n_f + 1, np.int64)
    flip[child] = rel
    while (jump != n_f).any():
        flip = flip * flip[jump]
        jump = jump[jump]
    flip = flip[:n_f]
    out = f.copy()
    out[flip < 0] = out[flip < 0][:, [0, 2, 1]]
    return out

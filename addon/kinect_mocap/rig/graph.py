"""Discretization, step 4: the graph the skeleton is embedded into.

Vertices are the sphere centres. Two centres are joined when their spheres intersect, and also when the
edge is in the Gabriel graph of the centres and the segment between them stays inside the character at a
depth of at least half the smaller radius. All-pairs shortest paths are precomputed (Dijkstra).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import connected_components, shortest_path
from scipy.spatial import Delaunay, QhullError, cKDTree

from .distance import DistanceField


@dataclass
class SphereGraph:
    centers: np.ndarray        # (N,3) unit-cube coordinates
    radii: np.ndarray          # (N,)
    adjacency: csr_matrix      # symmetric, edge weight = Euclidean length
    distances: np.ndarray      # (N,N) shortest path lengths
    predecessors: np.ndarray   # (N,N) int32, -9999 where none

    @property
    def edges(self) -> np.ndarray:
        a = self.adjacency.tocoo()
        m = a.row < a.col
        return np.stack([a.row[m], a.col[m]], 1)

    def path(self, source: int, target: int) -> np.ndarray:
        """Vertices of the shortest path from source to target, both included."""
        out = [target]
        pred = self.predecessors[source]
        while out[-1] != source:
            p = pred[out[-1]]
            if p < 0:
                raise ValueError(f"no path from vertex {source} to {target}")
            out.append(p)
        return np.asarray(out[::-1])


def _gabriel_edges(centers: np.ndarray) -> np.ndarray:
    """Delaunay edges whose diametral ball holds no other centre (the Gabriel graph)."""
    if len(centers) < 5:
        i, j = np.triu_indices(len(centers), 1)
        cand = np.stack([i, j], 1)
    else:
        try:
            tri = Delaunay(centers)
        except QhullError:  # all centres coplanar/collinear: every pair is a candidate
            i, j = np.triu_indices(len(centers), 1)
            cand = np.stack([i, j], 1)
        else:
            s = tri.simplices
            cand = np.concatenate([s[:, [a, b]] for a in range(4) for b in range(a + 1, 4)])
            cand = np.unique(np.sort(cand, 1), axis=0)
    if not len(cand):
        return cand
    mid = 0.5 * (centers[cand[:, 0]] + centers[cand[:, 1]])
    half = 0.5 * np.linalg.norm(centers[cand[:, 0]] - centers[cand[:, 1]], axis=1)
    tree = cKDTree(centers)
    k = min(3, len(centers))
    dist, idx = tree.query(mid, k=k)
    dist, idx = dist.reshape(len(mid), k), idx.reshape(len(mid), k)
    other = (idx != cand[:, :1]) & (idx != cand[:, 1:2])
    nearest_other = np.where(other, dist, np.inf).min(1)
    return cand[nearest_other >= half * (1 - 1e-9)]


def build_graph(field: DistanceField, centers: np.ndarray, radii: np.ndarray,
                samples_per_unit: float | None = None) -> SphereGraph:
    centers = np.asarray(centers, float)
    radii = np.asarray(radii, float)
    n = len(centers)
    tree = cKDTree(centers)
    # spheres that intersect
    rmax = radii.max() if n else 0.0
    pairs = tree.query_pairs(2 * rmax, output_type="ndarray") if n else np.empty((0, 2), np.int64)
    if len(pairs):
        d = np.linalg.norm(centers[pairs[:, 0]] - centers[pairs[:, 1]], axis=1)
        pairs = pairs[d < radii[pairs[:, 0]] + radii[pairs[:, 1]]]
    # Gabriel edges whose segment stays at least half the smaller radius deep
    gab = _gabriel_edges(centers) if n >= 2 else np.empty((0, 2), np.int64)
    if len(gab):
        a, b = centers[gab[:, 0]], centers[gab[:, 1]]
        length = np.linalg.norm(b - a, axis=1)
        step = field.tau if samples_per_unit is None else 1.0 / samples_per_unit
        n_s = np.clip(np.ceil(length / step).astype(np.int64) + 1, 2, 200)
        seg = np.repeat(np.arange(len(gab)), n_s)
        t = (np.arange(len(seg)) - np.repeat(np.cumsum(n_s) - n_s, n_s)) / np.repeat(n_s - 1, n_s)
        pts = a[seg] + (b - a)[seg] * t[:, None]
        depth = -field.evaluate(pts)
        need = 0.5 * np.minimum(radii[gab[:, 0]], radii[gab[:, 1]])
        ok = np.ones(len(gab), bool)
        np.logical_and.at(ok, seg, depth >= need[seg])
        gab = gab[ok]
    edges = np.concatenate([pairs.reshape(-1, 2), gab.reshape(-1, 2)]).astype(np.int64)
    if len(edges):
        edges = np.unique(np.sort(edges, 1), axis=0)
    w = np.linalg.norm(centers[edges[:, 0]] - centers[edges[:, 1]], axis=1) if len(edges) else np.empty(0)
    w = np.maximum(w, 1e-12)
    adj = coo_matrix((np.concatenate([w, w]), (np.concatenate([edges[:, 0], edges[:, 1]]),
                                               np.concatenate([edges[:, 1], edges[:, 0]]))),
                     shape=(n, n)).tocsr()
    dist, pred = shortest_path(adj, method="D", directed=False, return_predecessors=True)
    return SphereGraph(centers, radii, adj, dist, pred.astype(np.int32))


def components(graph: SphereGraph) -> np.ndarray:
    """Connected-component label per vertex."""
    return connected_components(graph.adjacency, directed=False)[1]


def restrict(graph: SphereGraph, keep: np.ndarray) -> SphereGraph:
    """The subgraph on the vertices ``keep`` (a connected component), shortest paths recomputed."""
    keep = np.asarray(keep)
    adj = graph.adjacency[keep][:, keep].tocsr()
    dist, pred = shortest_path(adj, method="D", directed=False, return_predecessors=True)
    return SphereGraph(graph.centers[keep], graph.radii[keep], adj, dist, pred.astype(np.int32))

"""Cotangent Laplacian and mixed Voronoi areas (Meyer, Desbrun, Schröder, Barr 2003).

``stiffness`` is the symmetric positive semi-definite matrix L with L_ij = -(cot α_ij + cot β_ij)/2
and zero row sums (the Dirichlet energy of piecewise-linear functions, so PSD for *any* non-degenerate
triangle, obtuse ones included). The discrete Laplace-Beltrami operator is Δ = -M⁻¹ L with M the
diagonal of mixed Voronoi areas; solving with M·(−Δ) = L keeps the heat system symmetric.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

# A triangle is a sliver when twice its area is below this fraction of its squared longest edge:
# its cotangents are then unbounded, and its energy contribution is negligible anyway.
SLIVER = 1e-10


@dataclass(frozen=True)
class Laplacian:
    stiffness: sp.csr_matrix   # (V,V) symmetric PSD, row sums zero
    areas: np.ndarray          # (V,) mixed Voronoi area per vertex (0 for a vertex in no usable face)
    used_faces: np.ndarray     # (T,) bool: faces that entered the operator (slivers dropped)


def cotangent_laplacian(vertices, faces) -> Laplacian:
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    n = len(v)
    if len(f) == 0:
        return Laplacian(sp.csr_matrix((n, n)), np.zeros(n), np.zeros(0, bool))
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    # edge opposite corner k
    e0, e1, e2 = p2 - p1, p0 - p2, p1 - p0
    l0, l1, l2 = (e0 * e0).sum(1), (e1 * e1).sum(1), (e2 * e2).sum(1)
    double_area = np.linalg.norm(np.cross(e1, e2), axis=1)
    longest = np.maximum(np.maximum(l0, l1), l2)
    used = (double_area > SLIVER * longest) & np.isfinite(double_area)
    da = np.where(used, double_area, 1.0)
    # cot at corner k = <a,b> / |a×b| for the two edges leaving that corner
    cot0 = -(e1 * e2).sum(1) / da
    cot1 = -(e2 * e0).sum(1) / da
    cot2 = -(e0 * e1).sum(1) / da
    cot0, cot1, cot2 = (np.where(used, c, 0.0) for c in (cot0, cot1, cot2))

    # edge (1,2) is opposite corner 0, etc.
    i = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    j = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
    w = 0.5 * np.concatenate([cot0, cot1, cot2])
    off = sp.coo_matrix((-w, (i, j)), shape=(n, n))
    off = (off + off.T).tocsr()
    diag = -np.asarray(off.sum(axis=1)).ravel()
    stiffness = (off + sp.diags(diag)).tocsr()

    # Mixed Voronoi areas: the circumcentric share for non-obtuse triangles, else area/2 at the
    # obtuse corner and area/4 at the other two (Meyer et al., Fig. 4).
    area = 0.5 * np.where(used, double_area, 0.0)
    vor0 = (l1 * cot1 + l2 * cot2) / 8.0
    vor1 = (l2 * cot2 + l0 * cot0) / 8.0
    vor2 = (l0 * cot0 + l1 * cot1) / 8.0
    dots = np.stack([-(e1 * e2).sum(1), -(e2 * e0).sum(1), -(e0 * e1).sum(1)], 1)
    obtuse = dots < 0
    any_obtuse = obtuse.any(1)
    corner_area = np.where(any_obtuse[:, None],
                           np.where(obtuse, area[:, None] / 2, area[:, None] / 4),
                           np.stack([vor0, vor1, vor2], 1))
    corner_area[~used] = 0.0
    areas = np.bincount(f.ravel(), weights=corner_area.ravel(), minlength=n)
    return Laplacian(stiffness, areas, used)

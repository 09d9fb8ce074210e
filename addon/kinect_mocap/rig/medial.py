"""Discretization, step 2: the approximate medial surface of the character.

Inside an octree cell the interpolated distance field is smooth, so its ridges (the medial surface) can
only show where cells meet: each leaf face is sampled on a grid of spacing ``tau`` and a sample is kept
when the field's gradients in the two cells sharing it differ by at least 120 degrees. Samples within
``2 tau`` of the surface (and outside it) are dropped, as in the paper.
"""
from __future__ import annotations

import numpy as np

from .distance import DistanceField

COS_120 = -0.5


def _face_samples(origin, size, axis, tau):
    """Grid samples (spacing about tau) on the lower face of each cell normal to ``axis``."""
    n_side = np.maximum(1, np.rint(size / tau).astype(np.int64))
    pts, owner = [], []
    for n in np.unique(n_side):
        cells = np.flatnonzero(n_side == n)
        t = (np.arange(n) + 0.5) / n
        u, v = np.meshgrid(t, t, indexing="ij")
        uv = np.stack([u.ravel(), v.ravel()], 1)                     # (n*n, 2)
        other = [k for k in range(3) if k != axis]
        local = np.zeros((len(uv), 3))
        local[:, other] = uv
        p = origin[cells, None, :] + local[None] * size[cells, None, None]
        pts.append(p.reshape(-1, 3))
        owner.append(np.repeat(cells, len(uv)))
    if not pts:
        return np.empty((0, 3)), np.empty(0, np.int64)
    return np.concatenate(pts), np.concatenate(owner)


def medial_points(field: DistanceField, tau: float | None = None, min_angle_cos: float = COS_120,
                  surface_gap: float | None = None, chunk: int = 400000):
    """Approximate medial surface samples (M,3) in unit-cube coordinates and their field values (M,).

    ``surface_gap`` (default ``2 tau``) is how deep inside a sample must be to be kept."""
    tau = field.tau if tau is None else tau
    gap = 2 * tau if surface_gap is None else surface_gap
    # a trilinear cell never goes below its lowest corner, so only cells reaching deeper than the gap matter
    cells = np.flatnonzero(field.leaf_values.min(1) < -gap)
    origin, size = field.leaf_origin[cells], field.leaf_size[cells]
    out_p, out_v = [], []
    for axis in range(3):
        pts, owner = _face_samples(origin, size, axis, tau)
        inner = pts[:, axis] > 0  # the cube's own boundary has no neighbour cell
        pts, owner = pts[inner], cells[owner[inner]]
        for s in range(0, len(pts), chunk):
            p, own = pts[s:s + chunk], owner[s:s + chunk]
            val = field.evaluate(p, own)
            deep = val < -gap
            p, own, val = p[deep], own[deep], val[deep]
            if not len(p):
                continue
            step = np.zeros(3)
            step[axis] = 1e-9
            other = field.locate(p - step)
            g1 = field.gradient(p, own)
            g2 = field.gradient(p, other)
            n1, n2 = np.linalg.norm(g1, axis=1), np.linalg.norm(g2, axis=1)
            ok = (n1 > 1e-9) & (n2 > 1e-9)
            cos = np.einsum("ij,ij->i", g1, g2) / np.where(ok, n1 * n2, 1.0)
            keep = ok & (cos <= min_angle_cos) & (other != own)
            out_p.append(p[keep]), out_v.append(val[keep])
    if not out_p:
        return np.empty((0, 3)), np.empty(0)
    return np.concatenate(out_p), np.concatenate(out_v)

"""Discretization, step 2: the approximate medial surface of the character.

Inside an octree cell the interpolated distance field is smooth, so its ridges (the medial surface) can
only show where cells meet: each leaf face is sampled on a grid of spacing ``tau`` and a sample is kept
when the field's gradients in the two cells sharing it differ by at least 120 degrees. Samples within
``2 tau`` of the surface (and outside it) are dropped, as in the paper.

Trilinear cells smear a ridge: when a limb's axis runs parallel to the octree axes, its position inside
the cells is the same along the whole limb, and if the smeared gradients come out at, say, 117 degrees
the limb has no medial point at all (a disconnected graph). So samples that fail the interpolated test
narrowly (gradients over ~75 degrees apart) are tested again with the exact field's gradient at the two
adjacent cells' mid-planes: the ridge lies between the mid-planes of some pair of cells whatever the
alignment. One addition: the centres of
cells deeper than all their neighbours, so a ball-shaped part (a head), whose medial axis is one point,
is not missed when no cell face passes near that point.
"""
from __future__ import annotations

import numpy as np

from .distance import DistanceField

COS_120 = -0.5
# face samples whose interpolated gradients are at least this far apart (about 75 degrees) get the
# exact check
PREFILTER_COS = 0.25


def _cos(g1, g2):
    n1, n2 = np.linalg.norm(g1, axis=1), np.linalg.norm(g2, axis=1)
    ok = (n1 > 1e-12) & (n2 > 1e-12)
    return np.where(ok, np.einsum("ij,ij->i", g1, g2) / np.where(ok, n1 * n2, 1.0), 1.0)


def _exact_direction(field: DistanceField, points):
    """Unit vector from the nearest surface point to each point (the exact field's gradient up to sign,
    the same sign on both sides of an interior face)."""
    from .distance import closest_points_on_triangles
    bvh = field.exact.bvh
    _, tri = bvh.nearest(points)
    cp = closest_points_on_triangles(points, bvh.a[tri], bvh.b[tri], bvh.c[tri])
    return points - cp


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
                  surface_gap: float | None = None, chunk: int = 400000, cell_centres: bool = True,
                  exact_check: bool = True):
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
            cos = _cos(g1, g2)
            keep = (cos <= min_angle_cos) & (other != own)
            if exact_check:
                # near-misses of the interpolated test are checked with the exact field half a cell to
                # each side (see module doc)
                maybe = np.flatnonzero(~keep & (cos <= PREFILTER_COS) & (other != own))
                if len(maybe):
                    off = np.zeros((len(maybe), 3))
                    off[:, axis] = 1.0
                    a = p[maybe] + off * (0.5 * field.leaf_size[own[maybe], None])
                    b = p[maybe] - off * (0.5 * field.leaf_size[other[maybe], None])
                    keep[maybe] = _cos(_exact_direction(field, a), _exact_direction(field, b)) <= min_angle_cos
            out_p.append(p[keep]), out_v.append(val[keep])
    if cell_centres and len(cells):
        p, v = _apex_cells(field, cells, min_angle_cos, gap)
        out_p.append(p), out_v.append(v)
    if not out_p:
        return np.empty((0, 3)), np.empty(0)
    return np.concatenate(out_p), np.concatenate(out_v)


def _apex_cells(field: DistanceField, cells, min_angle_cos, gap):
    """Centres of cells deeper than all their face neighbours: local maxima of the depth.

    A part shaped like a ball has a single medial point, its centre, where the field is a cone: the
    interpolated gradients only turn gradually across it, so the face test often misses it and the ball
    gets no sphere (a head lost from the graph). The deepest point of a region is on the medial surface
    by definition, so those are added."""
    centre = field.leaf_origin[cells] + 0.5 * field.leaf_size[cells, None]
    val = field.evaluate(centre, cells)
    lowest_nbr = np.full(len(cells), np.inf)
    for axis in range(3):
        for sign in (-1.0, 1.0):
            q = centre.copy()
            q[:, axis] += sign * (0.5 * field.leaf_size[cells] + 1e-9)
            inside_cube = (q[:, axis] > 0) & (q[:, axis] < 1)
            nb = field.locate(q)
            nb_centre = field.leaf_origin[nb] + 0.5 * field.leaf_size[nb, None]
            nb_val = np.where(inside_cube, field.evaluate(nb_centre, nb), np.inf)
            lowest_nbr = np.minimum(lowest_nbr, nb_val)
    hit = (val < lowest_nbr) & (val < -gap)
    return centre[hit], val[hit]

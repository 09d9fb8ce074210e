"""Discretization on a voxel grid: one repaired volume for a character of any number of pieces.

Real characters are not one closed surface: game characters come as separate body, eyes, teeth and
clothes, with open neck holes, inner faces, non-manifold edges and self-intersections. A per-surface
distance field with a ray-parity sign falls apart on them; a volume does not. The volume is the union
of two inside tests, each robust where the other is weak:

* **ray-parity vote, piece by piece.** Along each grid axis, every piece's crossings of every voxel
  column are paired in depth order; a voxel between a pair is inside that piece along that axis. A
  voxel inside along at least two of the three axes is inside. A hole (an open neck) breaks the parity
  only of the columns that pass through it, along one axis, so the vote outvotes it. Pieces are tested
  separately and joined by union, so eyes sunk into a head or a jacket over a body do not cancel.
* **enclosure.** Whatever the surfaces (all pieces together) seal off from the outside of the grid is
  inside: inner faces and self-intersections, which fool parity, only divide an enclosed region.

The signed distance is the Euclidean distance transform of that volume (``scipy.ndimage``), so the
field, the medial surface and the sphere radii all describe the repaired volume, not the raw surfaces.
The medial surface comes from the feature transform: two neighbouring voxels whose nearest boundary
points lie in directions at least ``MEDIAL_ANGLE_DEG`` apart straddle a ridge of the field.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from .distance import Normalization
from .mesh import islands

MEDIAL_ANGLE_DEG = 100.0
# the best mirror axis must be this many times more symmetric than the next to be taken without trying
# the other (see guess_orientation)
AMBIGUOUS_MIRROR_RATIO = 3.0
# columns are offset from the voxel centres by this fraction of a voxel so no column runs exactly
# through a vertex or along an edge of a mesh built on round coordinates
_COLUMN_JITTER = np.array([1.37e-4, 2.71e-4, 1.83e-4])


@dataclass
class VoxelField:
    """Signed distance of the repaired volume, in unit-cube coordinates (negative inside).

    The same interface the refinement and the graph use on the octree field: ``evaluate``,
    ``gradient``, ``locate``, ``tau``, ``normalization``."""
    normalization: Normalization
    tau: float
    origin: np.ndarray          # unit-cube position of voxel (0,0,0)'s centre
    h: float                    # voxel size in unit-cube units
    inside: np.ndarray          # (nx,ny,nz) bool, the repaired volume
    values: np.ndarray          # (nx,ny,nz) float32 signed distance at voxel centres
    diagnostics: dict

    @property
    def leaf_count(self) -> int:
        return int(self.inside.size)

    def locate(self, points):
        return None

    def _grid(self, points):
        points = np.atleast_2d(np.asarray(points, float))
        return ((points - self.origin) / self.h).T

    def evaluate(self, points, leaf=None) -> np.ndarray:
        points = np.atleast_2d(np.asarray(points, float))
        g = self._grid(points)
        shape = np.array(self.values.shape)[:, None] - 1
        clamped = np.clip(g, 0, shape)
        val = ndimage.map_coordinates(self.values, clamped, order=1, mode="nearest")
        return val + np.linalg.norm((g - clamped).T, axis=1) * self.h

    def gradient(self, points, leaf=None) -> np.ndarray:
        points = np.atleast_2d(np.asarray(points, float))
        out = np.empty((len(points), 3))
        e = 0.5 * self.h
        for k in range(3):
            step = np.zeros(3)
            step[k] = e
            out[:, k] = (self.evaluate(points + step) - self.evaluate(points - step)) / (2 * e)
        return out

    def evaluate_mesh(self, points_mesh) -> np.ndarray:
        return self.evaluate(self.normalization.to_unit(points_mesh)) / self.normalization.scale

    @property
    def volume(self) -> float:
        return float(self.inside.sum()) * self.h ** 3


def _surface_samples(v, tris, spacing):
    """Points on every triangle, no two neighbours farther apart than ``spacing``."""
    a, b, c = v[tris[:, 0]], v[tris[:, 1]], v[tris[:, 2]]
    longest = np.max([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1),
                      np.linalg.norm(a - c, axis=1)], axis=0)
    n_sub = np.maximum(1, np.ceil(longest / spacing).astype(np.int64))
    out = [a, b, c]
    for n in np.unique(n_sub):
        if n == 1:
            sel = n_sub == 1
            out.append((a[sel] + b[sel] + c[sel]) / 3.0)
            continue
        sel = np.flatnonzero(n_sub == n)
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        m = (i + j) <= n
        u, w = i[m] / n, j[m] / n
        pts = (a[sel, None] * (1 - u - w)[None, :, None] + b[sel, None] * u[None, :, None]
               + c[sel, None] * w[None, :, None])
        out.append(pts.reshape(-1, 3))
    return np.concatenate(out)


def _column_crossings(v, tris, piece, axis, origin, h, shape):
    """Every crossing of a triangle with a voxel column along ``axis``: (piece, column key, depth in
    voxel units), columns through the voxel centres (jittered)."""
    u_ax, w_ax = [k for k in range(3) if k != axis]
    g = (v - origin) / h
    g_u = g[:, u_ax] - _COLUMN_JITTER[u_ax]
    g_w = g[:, w_ax] - _COLUMN_JITTER[w_ax]
    tu, tw, td = g_u[tris], g_w[tris], g[:, axis][tris]
    u0 = np.ceil(tu.min(1)).astype(np.int64)
    u1 = np.floor(tu.max(1)).astype(np.int64)
    w0 = np.ceil(tw.min(1)).astype(np.int64)
    w1 = np.floor(tw.max(1)).astype(np.int64)
    nu, nw = np.maximum(u1 - u0 + 1, 0), np.maximum(w1 - w0 + 1, 0)
    count = nu * nw
    has = np.flatnonzero(count > 0)
    if not len(has):
        return np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0)
    rep = np.repeat(has, count[has])
    local = np.arange(len(rep)) - np.repeat(np.cumsum(count[has]) - count[has], count[has])
    cu = u0[rep] + local // nw[rep]
    cw = w0[rep] + local % nw[rep]
    # barycentric coordinates of the column in the triangle's projection
    x0, x1, x2 = tu[rep, 0], tu[rep, 1], tu[rep, 2]
    y0, y1, y2 = tw[rep, 0], tw[rep, 1], tw[rep, 2]
    det = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    ok = np.abs(det) > 1e-15
    det = np.where(ok, det, 1.0)
    l1 = ((cu - x0) * (y2 - y0) - (x2 - x0) * (cw - y0)) / det
    l2 = ((x1 - x0) * (cw - y0) - (cu - x0) * (y1 - y0)) / det
    hit = ok & (l1 >= 0) & (l2 >= 0) & (l1 + l2 <= 1)
    rep, cu, cw, l1, l2 = rep[hit], cu[hit], cw[hit], l1[hit], l2[hit]
    depth = td[rep, 0] * (1 - l1 - l2) + td[rep, 1] * l1 + td[rep, 2] * l2
    inside_grid = (cu >= 0) & (cu < shape[u_ax]) & (cw >= 0) & (cw < shape[w_ax])
    key = cu * shape[w_ax] + cw
    return piece[tris[rep[inside_grid], 0]], key[inside_grid], depth[inside_grid]


def _parity_axis(v, tris, piece, axis, origin, h, shape):
    """Voxels inside some piece by ray parity along one axis (crossings paired per piece and column)."""
    p, key, depth = _column_crossings(v, tris, piece, axis, origin, h, shape)
    n_d = shape[axis]
    u_ax, w_ax = [k for k in range(3) if k != axis]
    diff = np.zeros((shape[u_ax] * shape[w_ax], n_d + 1), np.int32)
    if len(p):
        order = np.lexsort((depth, key, p))
        p, key, depth = p[order], key[order], depth[order]
        group = np.concatenate([[True], (p[1:] != p[:-1]) | (key[1:] != key[:-1])])
        gid = np.cumsum(group) - 1
        start = np.flatnonzero(group)
        rank = np.arange(len(p)) - start[gid]
        # a crossing opens an interval when it has a partner after it in the same group
        opens = (rank % 2 == 0) & np.append(gid[1:] == gid[:-1], False)
        i_open = np.flatnonzero(opens)
        lo = np.clip(np.ceil(depth[i_open]), 0, n_d).astype(np.int64)
        hi = np.clip(np.ceil(depth[i_open + 1]), 0, n_d).astype(np.int64)
        keep = hi > lo
        np.add.at(diff, (key[i_open][keep], lo[keep]), 1)
        np.add.at(diff, (key[i_open][keep], hi[keep]), -1)
    inside = np.cumsum(diff[:, :n_d], axis=1) > 0
    inside = inside.reshape(shape[u_ax], shape[w_ax], n_d)
    # back to (x, y, z) order
    perm = np.argsort([u_ax, w_ax, axis])
    return inside.transpose(perm)


def voxelize(vertices, tris, *, resolution: int = 160, tau: float = 0.003, margin: float = 0.02,
             max_voxels: int = 1_500_000):
    """The repaired volume of all the pieces together and its signed distance field.

    ``resolution`` is the number of voxels along the character's largest extent."""
    v = np.asarray(vertices, float)
    tris = np.asarray(tris, np.int64)
    norm = Normalization.fit(v, margin)
    unit = norm.to_unit(v)
    lo, hi = unit.min(0), unit.max(0)
    h = (1.0 - 2 * margin) / resolution
    # a compact body (a blob, a crate) would fill the whole cube: the voxel count is capped instead
    h = max(h, float(np.prod(hi - lo) / max_voxels) ** (1 / 3))
    pad = 3
    shape = np.ceil((hi - lo) / h).astype(np.int64) + 1 + 2 * pad
    origin = lo - pad * h
    n_pieces, piece = islands(len(v), tris)
    diag = {"pieces": int(len(np.unique(piece[tris[:, 0]]))) if len(tris) else 0,
            "grid": [int(s) for s in shape], "voxel": float(h)}
    votes = np.zeros(tuple(shape), np.uint8)
    for axis in range(3):
        votes += _parity_axis(unit, tris, piece, axis, origin, h, shape)
    by_parity = votes >= 2
    # enclosure: surface voxels of all pieces, then what they seal off from the grid's border
    samples = _surface_samples(unit, tris, 0.5 * h)
    idx = np.rint((samples - origin) / h).astype(np.int64)
    idx = np.clip(idx, 0, shape - 1)
    surface = np.zeros(tuple(shape), bool)
    surface[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    enclosed = ndimage.binary_fill_holes(surface) & ~surface
    # a surface voxel between inside voxels is inside too (the shell itself, where it is walled in)
    solid = by_parity | enclosed
    shell = surface & ~solid
    if shell.any():
        near = ndimage.uniform_filter(solid.astype(np.float32), size=3) > 0.5
        solid |= shell & near
    diag["inside_by_parity"] = int(by_parity.sum())
    diag["inside_by_enclosure_only"] = int((enclosed & ~by_parity).sum())
    diag["inside_voxels"] = int(solid.sum())
    d_in = ndimage.distance_transform_edt(solid)
    d_out = ndimage.distance_transform_edt(~solid)
    values = np.where(solid, -(d_in - 0.5), d_out - 0.5).astype(np.float32) * np.float32(h)
    field = VoxelField(norm, tau, origin, h, solid, values, diag)
    return field


def medial_points(field: VoxelField, min_depth: float | None = None):
    """Ridge samples of the voxel field (unit cube) and their depth (positive radii)."""
    solid = field.inside
    h = field.h
    min_depth = max(2 * field.tau, 1.0 * h) if min_depth is None else min_depth
    dist, feat = ndimage.distance_transform_edt(solid, return_indices=True)
    depth = -field.values
    grid = np.indices(solid.shape, dtype=np.float32)
    vec = grid - feat.astype(np.float32)                                # (3, nx, ny, nz)
    nrm = np.sqrt((vec ** 2).sum(0))
    cos_max = np.cos(np.radians(MEDIAL_ANGLE_DEG))
    deep = solid & (depth > min_depth)
    pts, rad = [], []
    for axis in range(3):
        a = [slice(None)] * 3
        b = [slice(None)] * 3
        a[axis], b[axis] = slice(0, -1), slice(1, None)
        a, b = tuple(a), tuple(b)
        both = deep[a] & deep[b]
        dot = (vec[(slice(None),) + a] * vec[(slice(None),) + b]).sum(0)
        cos = dot / np.maximum(nrm[a] * nrm[b], 1e-9)
        ridge = both & (cos <= cos_max)
        i = np.argwhere(ridge).astype(float)
        off = np.zeros(3)
        off[axis] = 0.5
        p = field.origin + (i + off) * h
        pts.append(p)
    # local maxima of the depth: the centre of a ball-shaped part
    peak = deep & (dist >= ndimage.maximum_filter(dist, size=3))
    pts.append(field.origin + np.argwhere(peak) * h)
    p = np.concatenate(pts) if pts else np.empty((0, 3))
    r = -field.evaluate(p)
    keep = r > min_depth
    return p[keep], r[keep]


def mirror_plane(field: VoxelField, rotation: np.ndarray) -> tuple[float, float]:
    """The character's mid-plane ``x = c`` in the canonical frame (x = its left) and the volume's
    symmetry error: the share of inside voxels whose mirror image across that plane is outside
    (0 for a mirror-symmetric character)."""
    idx = np.argwhere(field.inside)
    if not len(idx):
        return 0.0, 1.0
    unit = field.origin + idx * field.h
    x = unit @ rotation[0]
    c = float(np.median(x))
    mirrored = unit - np.outer(2 * (x - c), rotation[0])
    j = np.rint((mirrored - field.origin) / field.h).astype(np.int64)
    shape = np.array(field.inside.shape)
    ok = np.all((j >= 0) & (j < shape), axis=1)
    hit = np.zeros(len(j), bool)
    hit[ok] = field.inside[j[ok, 0], j[ok, 1], j[ok, 2]]
    return c, float(1.0 - hit.mean())


def _axis_symmetry_error(field: VoxelField, axis: int, far_fraction: float = 0.12) -> float:
    """Mirror error across the median plane normal to a grid axis, counted over the voxels farther
    than ``far_fraction`` of the largest extent from that plane: a thin slab is nearly symmetric
    about its own mid-plane, but only a biped's left-right plane has its far parts (arms, legs)
    mirrored. An axis with almost nothing far from the plane is no mirror axis (error 1)."""
    idx = np.argwhere(field.inside)
    if not len(idx):
        return 1.0
    x = idx[:, axis].astype(float)
    c = np.median(x)
    far = np.abs(x - c) > far_fraction * np.ptp(idx, axis=0).max()
    if far.sum() < 0.005 * len(idx):
        return 1.0
    mirrored = idx[far].copy()
    mirrored[:, axis] = np.rint(2 * c - x[far]).astype(np.int64)
    ok = (mirrored[:, axis] >= 0) & (mirrored[:, axis] < field.inside.shape[axis])
    hit = np.zeros(len(mirrored), bool)
    hit[ok] = field.inside[mirrored[ok, 0], mirrored[ok, 1], mirrored[ok, 2]]
    return float(1.0 - hit.mean())


def guess_orientation(field: VoxelField, lateral: int | None = None) -> tuple[str, str, dict]:
    """(up axis, forward axis, evidence) of a biped in mesh axes, from its volume alone: the mirror
    axis is its left-right, the longer of the two others is up (a body is taller than it is deep),
    up points to the side the volume's centroid leans to (trunk and head above the legs). Forward is
    returned as the positive remaining axis; the feet decide its sign after the embedding."""
    errors = [_axis_symmetry_error(field, a) for a in range(3)]
    idx = np.argwhere(field.inside)
    ext = np.ptp(idx, axis=0) if len(idx) else np.ones(3)
    ranked = [int(a) for a in np.argsort(errors)]
    if lateral is None:
        lateral = ranked[0]
    rest = [a for a in range(3) if a != lateral]
    up = max(rest, key=lambda a: ext[a])
    depth = [a for a in rest if a != up][0]
    centre = 0.5 * (idx[:, up].min() + idx[:, up].max()) if len(idx) else 0.0
    sign = "+" if (idx[:, up].mean() if len(idx) else 0.0) >= centre else "-"
    names = "XYZ"
    # until the feet say otherwise, the convention of the usual files: Blender's Z up facing -Y, an
    # OBJ's or glTF's Y up facing +Z
    fw_sign = "-" if (names[up], names[depth]) == ("Z", "Y") else "+"
    # two axes nearly as symmetric (a thin, hand-modelled body): the embedding decides between them
    ambiguous = errors[ranked[1]] < AMBIGUOUS_MIRROR_RATIO * max(errors[ranked[0]], 1e-3)
    return sign + names[up], fw_sign + names[depth], {
        "axis_symmetry_errors": errors, "lateral": names[lateral],
        "alternative_lateral": ranked[1] if ambiguous and lateral == ranked[0] else None}

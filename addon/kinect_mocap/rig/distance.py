"""Discretization, step 1: the character rescaled into the unit cube and its adaptive signed distance field.

Pinocchio measures every tolerance relative to the unit cube, so the mesh is first scaled uniformly into
it (the transform is kept to map results back). The distance field is an octree: a cell is split until
the exact distance at the 19 non-corner points of its 3x3x3 lattice is within ``tau`` of the trilinear
interpolation of its corners (those points are exactly the children's corners, so the check costs no extra
distance evaluation), down to ``max_depth``.

Sign convention: negative inside, positive outside. The sign comes from an orientation-free inside test
(ray parity along +-X, +-Y, +-Z, majority of the six votes), so flipped or inconsistent normals do not change
it and a small hole only spoils the rays that pass through it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

# Perturbation of the parity rays off the dyadic lattice so a ray never runs exactly through a mesh edge
# or vertex of a mesh whose coordinates happen to be round numbers.
_RAY_JITTER = np.array([1.2345678e-7, 7.654321e-8, 3.1415926e-8])
_CENTRE_NUDGE = np.array([0.3719, 0.2683, 0.1571])


def triangulate(faces) -> np.ndarray:
    """(F,3) triangles from an (F,k) array or a list of polygons (fan triangulation)."""
    if isinstance(faces, np.ndarray) and faces.ndim == 2:
        f = faces.astype(np.int64)
        if f.shape[1] == 3:
            return f
        if f.shape[1] < 3:
            raise ValueError(f"faces: expected at least 3 vertex indices per face, got shape {f.shape}")
        return np.concatenate([f[:, [0, i, i + 1]] for i in range(1, f.shape[1] - 1)])
    tris = []
    for n, poly in enumerate(faces):
        if len(poly) < 3:
            raise ValueError(f"faces[{n}]: a face needs at least 3 vertices, got {len(poly)}")
        for i in range(1, len(poly) - 1):
            tris.append((poly[0], poly[i], poly[i + 1]))
    return np.asarray(tris, dtype=np.int64).reshape(-1, 3)


@dataclass(frozen=True)
class Normalization:
    """unit = (mesh - origin) * scale + shift: a uniform scale, so distances scale by ``scale``."""
    origin: np.ndarray
    scale: float
    shift: np.ndarray

    @classmethod
    def fit(cls, vertices: np.ndarray, margin: float = 0.02) -> "Normalization":
        lo, hi = vertices.min(0), vertices.max(0)
        extent = float((hi - lo).max())
        if not np.isfinite(extent) or extent <= 0:
            raise ValueError("vertices: the mesh has zero extent (all vertices coincide)")
        scale = (1.0 - 2 * margin) / extent
        # centred, so the thin axes get the same margin from the faces of the cube, but nudged off the
        # dyadic planes: a symmetric character's axes would otherwise lie exactly on octree cell edges,
        # where the four cells around an axis all see diagonal gradients 90 degrees apart and the 120
        # degree medial test cannot fire
        shift = 0.5 - 0.5 * (hi - lo) * scale + _CENTRE_NUDGE * margin
        return cls(lo.astype(float), scale, shift)

    def to_unit(self, p):
        return (np.asarray(p, float) - self.origin) * self.scale + self.shift

    def from_unit(self, q):
        return (np.asarray(q, float) - self.shift) / self.scale + self.origin


# ----------------------------------------------------------------------------------------- exact distance

def closest_points_on_triangles(p, a, b, c) -> np.ndarray:
    """Closest point of triangle (a,b,c) to p, all (N,3), region by region (Ericson, RTCD 5.1.5)."""
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    def safe_div(n, d):
        return np.divide(n, d, out=np.zeros_like(n), where=np.abs(d) > 1e-300)

    den = va + vb + vc
    v = safe_div(vb, den)
    w = safe_div(vc, den)
    out = a + ab * v[:, None] + ac * w[:, None]
    # later assignments take priority, mirroring the order of Ericson's early returns (vertex a first)
    m = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    t = safe_div(d4 - d3, (d4 - d3) + (d5 - d6))
    out[m] = (b + (c - b) * t[:, None])[m]
    m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    t = safe_div(d2, d2 - d6)
    out[m] = (a + ac * t[:, None])[m]
    m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    t = safe_div(d1, d1 - d3)
    out[m] = (a + ab * t[:, None])[m]
    m = (d6 >= 0) & (d5 <= d6)
    out[m] = c[m]
    m = (d3 >= 0) & (d4 <= d3)
    out[m] = b[m]
    m = (d1 <= 0) & (d2 <= 0)
    out[m] = a[m]
    return out


class TriangleBVH:
    """A linear BVH: triangles sorted by the Morton code of their centroids, leaves of ``leaf`` triangles,
    a complete binary tree over the leaves. Queries walk it level by level for all points at once, pruning
    boxes farther than the best distance found so far (seeded by the nearest centroid's leaf)."""

    max_pairs = 100_000  # (point, node) pairs alive at once: bounds the memory of a query (~50 MB)

    def __init__(self, tri_points: np.ndarray, leaf: int = 4):
        self.a, self.b, self.c = (tri_points[:, k].copy() for k in range(3))
        self.tmin, self.tmax = tri_points.min(1), tri_points.max(1)
        pad = 1e-6 * max(1.0, float(np.abs(tri_points).max()))
        nrm = np.cross(self.b - self.a, self.c - self.a)
        length = np.linalg.norm(nrm, axis=1)
        # a degenerate triangle gets a zero normal: its plane bound is 0, never wrong
        self.normal32 = np.where(length[:, None] > 1e-18, nrm / np.maximum(length, 1e-300)[:, None],
                                 0).astype(np.float32)
        self.a32 = self.a.astype(np.float32)
        self.tcentre = ((self.tmin + self.tmax) / 2).astype(np.float32)
        self.thalf = ((self.tmax - self.tmin) / 2 + pad).astype(np.float32)
        cent = tri_points.mean(1)
        lo, hi = cent.min(0), cent.max(0)
        q = ((cent - lo) / np.maximum(hi - lo, 1e-12) * 1023).astype(np.int64)
        order = np.argsort(_morton3(q), kind="stable")
        n_leaves = 1
        while n_leaves * leaf < len(order):
            n_leaves *= 2
        pad = n_leaves * leaf - len(order)
        order = np.concatenate([order, np.repeat(order[-1:], pad)])  # duplicates never change a minimum
        self.leaf_tris = order.reshape(n_leaves, leaf)
        tmin = tri_points.min(1)[self.leaf_tris].min(1)
        tmax = tri_points.max(1)[self.leaf_tris].max(1)
        self.levels = [(tmin, tmax)]
        while len(self.levels[0][0]) > 1:
            mn, mx = self.levels[0]
            self.levels.insert(0, (np.minimum(mn[0::2], mn[1::2]), np.maximum(mx[0::2], mx[1::2])))
        pad_box = 1e-6 * max(1.0, float(np.abs(tri_points).max()))
        self.levels32 = [(((mn + mx) / 2).astype(np.float32), ((mx - mn) / 2 + pad_box).astype(np.float32))
                         for mn, mx in self.levels]
        self.tri_of_leaf_seed = np.empty(len(tri_points), np.int64)
        self.tri_of_leaf_seed[order] = np.repeat(np.arange(n_leaves), leaf)
        self.centroid_tree = cKDTree(cent)

    def _exact(self, qq, tt, points, block: int = 65536):
        out = np.empty(len(qq))
        for s in range(0, len(qq), block):  # the closest-point code keeps ~15 temporaries per pair
            q, t = qq[s:s + block], tt[s:s + block]
            cp = closest_points_on_triangles(points[q], self.a[t], self.b[t], self.c[t])
            out[s:s + block] = ((points[q] - cp) ** 2).sum(1)
        return out

    def _leaf_distances(self, q_idx, leaf_idx, points, best=None):
        tris = self.leaf_tris[leaf_idx]                       # (P, leaf)
        qq = np.repeat(q_idx, tris.shape[1])
        tt = tris.ravel()
        if best is None:
            return qq, tt, self._exact(qq, tt, points)
        # cheap lower bounds first (the triangle's box and its plane), then the exact distance in two
        # rounds: each point's most promising triangle, which tightens its bound, then what survives it
        p = points[qq].astype(np.float32)
        gap = np.maximum(np.abs(p - self.tcentre[tt]) - self.thalf[tt], 0)
        lb = np.einsum("ij,ij->i", gap, gap)
        plane = np.einsum("ij,ij->i", p - self.a32[tt], self.normal32[tt])
        lb = np.maximum(lb, plane * plane) * (1 - 1e-4)
        keep = lb <= best[qq] * (1 + 1e-5) + 1e-10
        qq, tt, lb = qq[keep], tt[keep], lb[keep]
        lowest = np.full(len(points), np.inf, np.float32)
        np.minimum.at(lowest, qq, lb)
        first = lb <= lowest[qq]
        d_first = self._exact(qq[first], tt[first], points)
        best = best.copy()
        np.minimum.at(best, qq[first], d_first)
        rest = ~first & (lb <= best[qq] * (1 + 1e-5) + 1e-10)
        d_rest = self._exact(qq[rest], tt[rest], points)
        return (np.concatenate([qq[first], qq[rest]]), np.concatenate([tt[first], tt[rest]]),
                np.concatenate([d_first, d_rest]))

    def nearest(self, points: np.ndarray, chunk: int = 4096):
        """(unsigned distance, nearest triangle index) for each point."""
        points = np.asarray(points, float)
        dist = np.empty(len(points))
        tri = np.empty(len(points), np.int64)
        for s in range(0, len(points), chunk):
            dist[s:s + chunk], tri[s:s + chunk] = self._nearest(points[s:s + chunk])
        return dist, tri

    def _nearest(self, pts):
        n = len(pts)
        _, seed_tri = self.centroid_tree.query(pts)
        qq, tt, d2 = self._leaf_distances(np.arange(n), self.tri_of_leaf_seed[seed_tri], pts)
        best = np.full(n, np.inf)
        np.minimum.at(best, qq, d2)
        best_tri = np.full(n, -1, np.int64)
        hit = d2 <= best[qq]
        best_tri[qq[hit]] = tt[hit]
        # the walk only prunes, so single precision boxes (grown by a margin) are safe and halve the
        # memory traffic; box centre/half-size form: gap = max(|p - c| - h, 0)
        p32 = pts.astype(np.float32)
        bound = (best * (1 + 1e-5) + 1e-10).astype(np.float32)
        q_idx = np.arange(n)
        node = np.zeros(n, np.int64)
        for depth, (centre, half) in enumerate(self.levels32):
            gap = np.maximum(np.abs(p32[q_idx] - centre[node]) - half[node], 0)
            keep = np.einsum("ij,ij->i", gap, gap) <= bound[q_idx]
            q_idx, node = q_idx[keep], node[keep]
            if len(q_idx) > self.max_pairs and n > 1:
                # points far from the surface keep most of the tree alive: halve the batch rather than
                # let the pair arrays grow without bound
                h = n // 2
                d_a, t_a = self._nearest(pts[:h])
                d_b, t_b = self._nearest(pts[h:])
                return np.concatenate([d_a, d_b]), np.concatenate([t_a, t_b])
            if depth + 1 < len(self.levels32):
                q_idx = np.repeat(q_idx, 2)
                node = np.repeat(node * 2, 2)
                node[1::2] += 1
        qq, tt, d2 = self._leaf_distances(q_idx, node, pts, best)
        np.minimum.at(best, qq, d2)
        hit = d2 <= best[qq]
        best_tri[qq[hit]] = tt[hit]
        return np.sqrt(best), best_tri


def _morton3(q: np.ndarray) -> np.ndarray:
    def spread(x):
        x = x & 0x3FF
        x = (x | (x << 16)) & 0x030000FF
        x = (x | (x << 8)) & 0x0300F00F
        x = (x | (x << 4)) & 0x030C30C3
        x = (x | (x << 2)) & 0x09249249
        return x
    return spread(q[:, 0]) | (spread(q[:, 1]) << 1) | (spread(q[:, 2]) << 2)


class ParityInside:
    """Orientation-free inside test: count crossings of axis-parallel lines through each point.

    For each axis the triangles are binned on a 2-D grid of the two other coordinates; every query line
    (points sharing a line are grouped, as octree lattice points are) collects its crossing heights once,
    and each point reads the counts above and below it. Six half-ray votes, majority wins."""

    def __init__(self, tri_points: np.ndarray, grid: int | None = None):
        self.tri = tri_points
        n = len(tri_points)
        self.grid = grid or int(np.clip(np.sqrt(n) * 1.5, 16, 512))
        self._bins = [self._bin_axis(k) for k in range(3)]

    def _bin_axis(self, axis):
        i, j = [k for k in range(3) if k != axis]
        g = self.grid
        p2 = self.tri[:, :, [i, j]]
        lo = np.clip((p2.min(1) * g).astype(np.int64), 0, g - 1)
        hi = np.clip((p2.max(1) * g).astype(np.int64), 0, g - 1)
        span = (hi - lo + 1)
        count = span[:, 0] * span[:, 1]
        tri_id = np.repeat(np.arange(len(self.tri)), count)
        start = np.repeat(np.cumsum(count) - count, count)
        local = np.arange(len(tri_id)) - start
        w = span[tri_id, 1]
        bi = lo[tri_id, 0] + local // w
        bj = lo[tri_id, 1] + local % w
        key = bi * g + bj
        order = np.argsort(key, kind="stable")
        key, tri_id = key[order], tri_id[order]
        starts = np.searchsorted(key, np.arange(g * g + 1))
        return starts, tri_id

    def votes(self, points: np.ndarray, chunk: int = 32768) -> np.ndarray:
        """Number of the 6 half-rays from each point that cross the surface an odd number of times."""
        points = np.asarray(points, float)
        out = np.zeros(len(points), np.int64)
        for s in range(0, len(points), chunk):
            p = points[s:s + chunk]
            for axis in range(3):
                out[s:s + chunk] += self._axis_votes(p, axis)
        return out

    def inside(self, points: np.ndarray) -> np.ndarray:
        return self.votes(points) >= 3

    def _axis_votes(self, pts, axis):
        i, j = [k for k in range(3) if k != axis]
        g = self.grid
        starts, bin_tris = self._bins[axis]
        uv = pts[:, [i, j]] + _RAY_JITTER[[i, j]]
        lines, line_of_pt = np.unique(uv, axis=0, return_inverse=True)
        line_of_pt = line_of_pt.ravel()
        b = np.clip((lines * g).astype(np.int64), 0, g - 1)
        bkey = b[:, 0] * g + b[:, 1]
        cnt = starts[bkey + 1] - starts[bkey]
        line_id = np.repeat(np.arange(len(lines)), cnt)
        first = np.repeat(starts[bkey] - (np.cumsum(cnt) - cnt), cnt) + np.arange(len(line_id))
        tri_id = bin_tris[first]
        t = self.tri[tri_id]
        P = lines[line_id]
        a, bb, c = t[:, 0, [i, j]], t[:, 1, [i, j]], t[:, 2, [i, j]]

        def edge(p0, p1, q):
            return (p1[:, 0] - p0[:, 0]) * (q[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (q[:, 0] - p0[:, 0])

        w0, w1, w2 = edge(bb, c, P), edge(c, a, P), edge(a, bb, P)
        area = w0 + w1 + w2
        inside = ((w0 >= 0) & (w1 >= 0) & (w2 >= 0)) | ((w0 <= 0) & (w1 <= 0) & (w2 <= 0))
        inside &= np.abs(area) > 1e-18
        line_id, t, w0, w1, w2, area = line_id[inside], t[inside], w0[inside], w1[inside], w2[inside], area[inside]
        h = (w0 * t[:, 0, axis] + w1 * t[:, 1, axis] + w2 * t[:, 2, axis]) / area
        # heights live in about [0, 1]; a per-line offset of 4 keeps lines apart in one sorted array
        keys = np.sort(line_id * 4.0 + np.clip(h, -1, 2))
        line_lo = np.searchsorted(keys, np.arange(len(lines)) * 4.0 - 1.5)
        line_hi = np.searchsorted(keys, np.arange(len(lines)) * 4.0 + 2.5)
        z = np.clip(pts[:, axis], -1, 2) + line_of_pt * 4.0
        below = np.searchsorted(keys, z) - line_lo[line_of_pt]
        above = line_hi[line_of_pt] - line_lo[line_of_pt] - below
        return (below % 2) + (above % 2)


class ExactSignedDistance:
    """Exact signed distance to a triangle mesh given in unit-cube coordinates: unsigned distance from the
    BVH, sign from the parity vote."""

    def __init__(self, unit_vertices: np.ndarray, triangles: np.ndarray):
        tri_points = unit_vertices[triangles]
        self.bvh = TriangleBVH(tri_points)
        self.parity = ParityInside(tri_points)

    def unsigned(self, points: np.ndarray) -> np.ndarray:
        return self.bvh.nearest(np.asarray(points, float))[0]

    def __call__(self, points: np.ndarray) -> np.ndarray:
        points = np.asarray(points, float)
        d = self.unsigned(points)
        return np.where(self.parity.inside(points), -d, d)


# ----------------------------------------------------------------------------------------- octree field

# corner c = (cx, cy, cz) in {0,1}^3 at index cx + 2 cy + 4 cz
_CORNERS = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)])
_LATTICE = np.array([[x, y, z] for z in (0, 1, 2) for y in (0, 1, 2) for x in (0, 1, 2)])  # halves
_LATTICE_IS_CORNER = np.all(_LATTICE != 1, axis=1)


def _trilinear_weights(local: np.ndarray) -> np.ndarray:
    """(N,3) local coordinates in [0,1] -> (N,8) corner weights."""
    w = np.ones((len(local), 8))
    for k in range(3):
        lk = local[:, k:k + 1]
        w *= np.where(_CORNERS[:, k][None, :] == 1, lk, 1 - lk)
    return w


_LATTICE_WEIGHTS = _trilinear_weights(_LATTICE / 2.0)
_CENTRE_WEIGHTS = _trilinear_weights((_CORNERS * 2 + 1) / 4.0)


@dataclass
class DistanceField:
    """Adaptive octree signed distance field in unit-cube coordinates (negative inside).

    ``leaf_origin`` (L,3), ``leaf_size`` (L,), ``leaf_depth`` (L,) and ``leaf_values`` (L,8, corner order
    x fastest) describe the leaves; ``normalization`` maps mesh coordinates to the unit cube and back;
    ``exact`` is the exact signed distance (used by later steps that need true values, e.g. sphere radii).
    """
    normalization: Normalization
    tau: float
    max_depth: int
    leaf_origin: np.ndarray
    leaf_size: np.ndarray
    leaf_depth: np.ndarray
    leaf_values: np.ndarray
    exact: ExactSignedDistance
    exact_evaluations: int = 0

    def __post_init__(self):
        self._lookup = []
        for d in range(self.max_depth + 1):
            idx = np.flatnonzero(self.leaf_depth == d)
            n = 1 << d
            cell = np.rint(self.leaf_origin[idx] * n).astype(np.int64)
            key = cell[:, 0] + n * (cell[:, 1] + n * cell[:, 2])
            order = np.argsort(key)
            self._lookup.append((key[order], idx[order]))

    @property
    def leaf_count(self) -> int:
        return len(self.leaf_size)

    def locate(self, points: np.ndarray) -> np.ndarray:
        """Index of the leaf containing each (clamped) unit-cube point."""
        p = np.clip(np.asarray(points, float), 0.0, 1.0 - 1e-12)
        leaf = np.full(len(p), -1, np.int64)
        for d, (keys, idx) in enumerate(self._lookup):
            if not len(keys):
                continue
            todo = np.flatnonzero(leaf < 0)
            if not len(todo):
                break
            n = 1 << d
            c = (p[todo] * n).astype(np.int64)
            key = c[:, 0] + n * (c[:, 1] + n * c[:, 2])
            pos = np.minimum(np.searchsorted(keys, key), len(keys) - 1)
            hit = keys[pos] == key
            leaf[todo[hit]] = idx[pos[hit]]
        return leaf

    def _local(self, points, leaf):
        return (points - self.leaf_origin[leaf]) / self.leaf_size[leaf, None]

    def evaluate(self, points: np.ndarray, leaf: np.ndarray | None = None) -> np.ndarray:
        """Interpolated signed distance at unit-cube points; outside the cube it grows with the distance
        to the cube (the field is only built inside it)."""
        points = np.atleast_2d(np.asarray(points, float))
        clamped = np.clip(points, 0.0, 1.0)
        if leaf is None:
            leaf = self.locate(clamped)
        local = np.clip(self._local(clamped, leaf), 0, 1)
        value = (_trilinear_weights(local) * self.leaf_values[leaf]).sum(1)
        return value + np.linalg.norm(points - clamped, axis=1)

    def gradient(self, points: np.ndarray, leaf: np.ndarray | None = None) -> np.ndarray:
        """Gradient of the trilinear interpolant in the leaf (given or containing each point), (N,3)."""
        points = np.atleast_2d(np.asarray(points, float))
        if leaf is None:
            leaf = self.locate(points)
        local = np.clip(self._local(np.clip(points, 0, 1), leaf), 0, 1)
        vals = self.leaf_values[leaf]
        g = np.zeros((len(points), 3))
        for k in range(3):
            w = np.ones((len(points), 8))
            for m in range(3):
                if m == k:
                    w *= np.where(_CORNERS[:, m][None, :] == 1, 1.0, -1.0)
                else:
                    lm = local[:, m:m + 1]
                    w *= np.where(_CORNERS[:, m][None, :] == 1, lm, 1 - lm)
            g[:, k] = (w * vals).sum(1) / self.leaf_size[leaf]
        return g

    def evaluate_mesh(self, points_mesh: np.ndarray) -> np.ndarray:
        """Signed distance at mesh-space points, in mesh units."""
        return self.evaluate(self.normalization.to_unit(points_mesh)) / self.normalization.scale


class _ValueCache:
    """Exact signed distance at integer lattice points, each computed once."""

    def __init__(self, exact: ExactSignedDistance, resolution: int):
        self.exact = exact
        self.res = resolution
        self.keys = np.empty(0, np.int64)
        self.vals = np.empty(0)
        self.evaluations = 0

    def key(self, ijk):
        r = self.res + 1
        return ijk[..., 0] + r * (ijk[..., 1] + r * ijk[..., 2])

    def values(self, ijk: np.ndarray) -> np.ndarray:
        shape = ijk.shape[:-1]
        keys = self.key(ijk).ravel()
        uniq, inv = np.unique(keys, return_inverse=True)
        if len(self.keys):
            pos = np.minimum(np.searchsorted(self.keys, uniq), len(self.keys) - 1)
            new = uniq[self.keys[pos] != uniq]
        else:
            new = uniq
        if len(new):
            r = self.res + 1
            pts = np.stack([new % r, (new // r) % r, new // (r * r)], axis=1) / self.res
            new_vals = self.exact(pts)
            self.evaluations += len(new)
            keys_all = np.concatenate([self.keys, new])
            vals_all = np.concatenate([self.vals, new_vals])
            order = np.argsort(keys_all, kind="stable")
            self.keys, self.vals = keys_all[order], vals_all[order]
        pos = np.searchsorted(self.keys, uniq)
        return self.vals[pos][inv].reshape(shape)


def build_distance_field(vertices, faces, tau: float = 0.003, max_depth: int = 8, min_depth: int = 3,
                         surface_depth: int = 5, refine_outside: bool = False, check_centres: bool = False,
                         normalization: Normalization | None = None) -> DistanceField:
    """Octree signed distance field of a triangle mesh, in the unit cube the mesh is scaled into.

    A cell is split while the exact distance at any of its 19 non-corner lattice points differs from
    the trilinear interpolation by more than ``tau``; cells down to ``min_depth`` are always split, and
    cells the surface may cross down to ``surface_depth`` (so a limb thinner than a coarse cell cannot
    hide between the samples). Cells wholly outside the mesh are not refined unless ``refine_outside``:
    nothing downstream reads the field's shape away from the character, only its sign.
    ``check_centres`` also tests the 8 children's centres of interior cells (a ridge between lattice
    points is otherwise invisible); it costs ~20% more exact distances and the medial step's exact
    re-check already recovers what it would find, so it is off by default.
    Exact distances are evaluated once per lattice point (cached), each by the BVH.
    """
    vertices = np.asarray(vertices, float)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or not len(vertices):
        raise ValueError(f"vertices: expected an (N,3) array, got shape {vertices.shape}")
    if not np.all(np.isfinite(vertices)):
        raise ValueError("vertices: NaN or infinite coordinates")
    tris = triangulate(faces)
    if not len(tris):
        raise ValueError("faces: the mesh has no faces")
    if tris.min() < 0 or tris.max() >= len(vertices):
        raise ValueError(f"faces: vertex index out of range [0, {len(vertices)}) "
                         f"(min {tris.min()}, max {tris.max()})")
    norm = normalization or Normalization.fit(vertices)
    unit = norm.to_unit(vertices)
    exact = ExactSignedDistance(unit, tris)
    res = 1 << max_depth
    cache = _ValueCache(exact, res)

    origins = np.zeros((1, 3), np.int64)
    depth = 0
    leaves_o, leaves_d, leaves_v = [], [], []
    while len(origins):
        size = res >> depth
        if depth == max_depth:
            vals = cache.values(origins[:, None, :] + _CORNERS[None] * size)
            leaves_o.append(origins), leaves_d.append(np.full(len(origins), depth)), leaves_v.append(vals)
            break
        half = size // 2
        lat = cache.values(origins[:, None, :] + _LATTICE[None] * half)            # (N,27)
        corners = lat[:, _LATTICE_IS_CORNER]                                      # (N,8), same order
        interp = corners @ _LATTICE_WEIGHTS.T                                     # (N,27)
        err = np.abs(interp - lat).max(1)
        cell = size / res
        half_diag = 0.5 * np.sqrt(3) * cell
        near_surface = np.abs(lat).min(1) < half_diag
        split = (err > tau) | (depth < min_depth) | (near_surface & (depth < surface_depth))
        if check_centres:
            # the lattice points all lie on the children's corners, where a ridge of the field (the medial
            # surface) running between them is invisible; the children's centres see it
            todo = np.flatnonzero(~split & (lat.max(1) < 0))
            if len(todo):
                centres = (origins[todo, None, :] + (_CORNERS[None] * 2 + 1) * (size / 4)) / res
                exact_c = exact(centres.reshape(-1, 3)).reshape(len(todo), 8)
                cache.evaluations += exact_c.size
                interp_c = corners[todo] @ _CENTRE_WEIGHTS.T
                split[todo] = np.abs(exact_c - interp_c).max(1) > tau
        if not refine_outside:
            split &= (lat.min(1) < half_diag) | (depth < min_depth)
        keep = ~split
        leaves_o.append(origins[keep]), leaves_d.append(np.full(keep.sum(), depth))
        leaves_v.append(corners[keep])
        parents = origins[split]
        origins = (parents[:, None, :] + _CORNERS[None] * half).reshape(-1, 3)
        depth += 1

    leaf_depth = np.concatenate(leaves_d)
    return DistanceField(
        normalization=norm, tau=tau, max_depth=max_depth,
        leaf_origin=np.concatenate(leaves_o) / res,
        leaf_size=(res >> leaf_depth) / res,
        leaf_depth=leaf_depth,
        leaf_values=np.concatenate(leaves_v),
        exact=exact,
        exact_evaluations=cache.evaluations,
    )

"""Does the segment from a vertex to its closest point on a bone stay inside the character?

Pinocchio answers with its signed distance field, Blender ray-casts and keeps only hits on
front-facing triangles, so a mesh with flipped normals (or a hole) changes its answer. Here a segment
is *blocked* when it crosses a triangle of the surface other than those around its own starting
vertex, entering the volume (for faces whose outward side is known: the caller winds them outward
first, from topology and signed volume, never from the file's normals) or in either direction (for
faces of a sheet, which has no inside). So flipped, mixed or missing normals and open boundaries give
the same answer.

Acceleration is a uniform grid of triangle buckets in the mesh's own bounding box (so the test is
scale-invariant), each segment walking exactly the cells it crosses (a 3-D DDA, Amanatides & Woo
1987, vectorised over segments); every (segment, triangle) candidate pair is then tested exactly,
in chunks of bounded size.
"""
from __future__ import annotations

import numpy as np

# segment parameters this close to either end are not crossings: the start is on the surface, the
# end is on the bone.
END_TOLERANCE = 1e-4
MAX_PAIRS_PER_CHUNK = 1 << 19   # candidate pairs per chunk: ~30 arrays of them live at once
MAX_CELLS = 16_000_000        # dense bucket table: 4 bytes a cell


class SegmentTester:
    def __init__(self, vertices, faces, resolution: int | None = None, outward=None,
                 fold_tolerance: float = 0.0):
        """``outward`` (T,) bool marks faces known to be wound outward (see attach.outward_faces):
        on those only *entering* the volume blocks a segment — leaving it is a bone end poking
        through the skin, as artist rigs do at toes and skull — while any crossing of a face of
        unknown side (a sheet) blocks. ``fold_tolerance`` (in the vertices' units) is the width of
        fold below which crossings are ignored (see :meth:`_without_folds`)."""
        self.vertices = np.asarray(vertices, float)
        self.faces = np.asarray(faces, np.int64)
        self.outward = (np.zeros(len(self.faces), bool) if outward is None
                        else np.asarray(outward, bool))
        self.fold_tolerance = float(fold_tolerance)
        v = self.vertices
        lo, hi = v.min(0), v.max(0)
        extent = float((hi - lo).max()) or 1.0
        n_tri = max(len(self.faces), 1)
        # Fine enough that a bucket holds a few triangles (measured optimum ~6·∛T on a 27k-triangle
        # body), capped so the dense bucket table stays a few tens of MB.
        res = resolution or int(np.clip(6.0 * np.cbrt(n_tri), 16, 480))
        while True:
            self.cell = extent / res
            self.origin = lo - 0.5 * self.cell
            self.dims = np.maximum(np.ceil((hi - self.origin) / self.cell).astype(np.int64) + 1, 1)
            if np.prod(self.dims) <= MAX_CELLS or res <= 16:
                break
            res = int(res * 0.8)
        self._build_buckets(1e-9 * extent)
        # Per-triangle plane and barycentric terms, one contiguous array each (gathers by pair
        # index are the hot loop; separate components avoid strided 3-vector reductions).
        if len(self.faces):
            a, b, c = (self.vertices[self.faces[:, k]] for k in range(3))
            e1, e2 = b - a, c - a
            n = np.cross(e1, e2)               # unnormalised; orientation never used
            self._n = [np.ascontiguousarray(n[:, k]) for k in range(3)]
            self._off = (n * a).sum(1)
            self._a = [np.ascontiguousarray(a[:, k]) for k in range(3)]
            self._e1 = [np.ascontiguousarray(e1[:, k]) for k in range(3)]
            self._e2 = [np.ascontiguousarray(e2[:, k]) for k in range(3)]
            d00, d01, d11 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
            denom = d00 * d11 - d01 * d01
            good = denom > 1e-24 * np.maximum(d00 * d11, 1e-300)
            inv = np.where(good, 1.0 / np.where(good, denom, 1.0), 0.0)
            self._bary = (d00 * inv, d01 * inv, d11 * inv, good)

    def _build_buckets(self, pad):
        f = self.faces
        n_cells = int(np.prod(self.dims))
        if len(f) == 0:
            self.bucket_start = np.zeros(n_cells + 1, np.int64)
            self.bucket_tris = np.zeros(0, np.int64)
            self.mean_bucket = 1.0
            return
        tri = self.vertices[f]
        lo = np.floor((tri.min(1) - pad - self.origin) / self.cell).astype(np.int64)
        hi = np.floor((tri.max(1) + pad - self.origin) / self.cell).astype(np.int64)
        lo = np.clip(lo, 0, self.dims - 1)
        hi = np.clip(hi, 0, self.dims - 1)
        span = hi - lo + 1
        count = span.prod(1)
        tri_id = np.repeat(np.arange(len(f)), count)
        local = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
        sy, sz = span[tri_id, 1], span[tri_id, 2]
        dx, rem = np.divmod(local, sy * sz)
        dy, dz = np.divmod(rem, sz)
        c = lo[tri_id] + np.stack([dx, dy, dz], 1)
        # keep only the cells the triangle's plane passes through (a box-plane test): a sloped
        # triangle's bounding box holds many cells its plane never reaches
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        off = (n * tri[:, 0]).sum(1)
        centre = self.origin + (c + 0.5) * self.cell
        ne = n[tri_id]
        gap = np.abs((centre * ne).sum(1) - off[tri_id])
        reach = 0.5 * self.cell * np.abs(ne).sum(1) * (1 + 1e-6) + pad * np.linalg.norm(ne, axis=1)
        near = gap <= reach
        tri_id, c = tri_id[near], c[near]
        cell_id = (c[:, 0] * self.dims[1] + c[:, 1]) * self.dims[2] + c[:, 2]
        order = np.argsort(cell_id, kind="stable")
        self.bucket_tris = tri_id[order]
        counts = np.bincount(cell_id, minlength=n_cells)
        self.mean_bucket = max(1.0, len(cell_id) / max(1, np.count_nonzero(counts)))
        self.bucket_start = np.concatenate([[0], np.cumsum(counts)]).astype(
            np.int32 if len(cell_id) < 2**31 else np.int64)

    def blocked(self, starts, ends, start_vertex=None, allowed_crossings: int = 0) -> np.ndarray:
        """(N,) bool: the segment ``starts[i] -> ends[i]`` crosses a triangle not incident to
        ``start_vertex[i]`` (pass -1 or None when the start is not a mesh vertex) more than
        ``allowed_crossings`` times."""
        starts = np.asarray(starts, float)
        ends = np.asarray(ends, float)
        n = len(starts)
        if start_vertex is None:
            start_vertex = np.full(n, -1, np.int64)
        start_vertex = np.asarray(start_vertex, np.int64)
        out = np.zeros(n, bool)
        if n == 0 or len(self.faces) == 0:
            return out
        span = np.abs(np.floor((ends - self.origin) / self.cell) - np.floor((starts - self.origin) / self.cell))
        n_cells = span.sum(1).astype(np.int64) + 1     # cells a segment crosses
        # chunk so the candidate pairs stay bounded: cells walked x mean bucket size
        budget = max(1, int(MAX_PAIRS_PER_CHUNK / (self.mean_bucket * 2)))
        cum = np.cumsum(n_cells)
        first = 0
        while first < n:
            base = cum[first - 1] if first else 0
            last = int(np.searchsorted(cum, base + budget, side="right"))
            last = max(last, first + 1)
            sl = slice(first, min(last, n))
            out[sl] = self._crossings_chunk(starts[sl], ends[sl], start_vertex[sl]) > allowed_crossings
            first = sl.stop
        return out

    def _without_folds(self, seg_hit, dist_hit):
        """Drop the crossings that only trace a thin fold of the surface: one closer than the
        tolerance to the segment's start (a vertex in a crease), and pairs of successive crossings
        closer than the tolerance to each other (out of an eyelid and back in, across the slit
        between two toes). Pinocchio's distance-field test has the same slack: its field is exact
        to tau, so gaps thinner than that are inside for it."""
        tol = self.fold_tolerance
        order = np.lexsort((dist_hit, seg_hit))
        seg_hit, dist_hit = seg_hit[order], dist_hit[order]
        n = len(seg_hit)
        first = np.r_[True, seg_hit[1:] != seg_hit[:-1]]
        keep = ~(first & (dist_hit < tol))
        # rank among the crossings still kept in the segment, so pairs are (0,1), (2,3), ...
        seg_start = np.maximum.accumulate(np.where(first, np.arange(n), 0))
        kept_before = np.cumsum(keep) - keep
        rank = kept_before - kept_before[seg_start] - 0
        nxt = np.r_[np.arange(1, n), n - 1]
        same_next = np.r_[seg_hit[1:] == seg_hit[:-1], False]
        gap = np.r_[dist_hit[1:] - dist_hit[:-1], np.inf]
        fold = keep & same_next & keep[nxt] & (gap < tol) & (rank % 2 == 0)
        keep[fold] = False
        keep[nxt[fold]] = False
        return seg_hit[keep]

    def _walk(self, starts, ends):
        """(segment, cell) pairs of every grid cell each segment passes through."""
        m = len(starts)
        d = ends - starts
        g = (starts - self.origin) / self.cell
        c = np.floor(g).astype(np.int64)
        step = np.where(d > 0, 1, -1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(d != 0, self.cell / np.abs(d), np.inf)
            frac = np.where(d > 0, (c + 1) - g, g - c)
            t_max = np.where(d != 0, frac * inv, np.inf)
        segs, cells = [], []
        active = np.arange(m)
        dims = self.dims
        for _ in range(int(dims.sum()) * 2 + 3):
            if len(active) == 0:
                break
            cc = np.clip(c[active], 0, dims - 1)
            segs.append(active)
            cells.append((cc[:, 0] * dims[1] + cc[:, 1]) * dims[2] + cc[:, 2])
            tm = t_max[active]
            axis = np.argmin(tm, axis=1)
            rows = np.arange(len(active))
            go = tm[rows, axis] <= 1.0
            active, axis, rows = active[go], axis[go], rows[go]
            c[active, axis] += step[active, axis]
            t_max[active, axis] += inv[active, axis]
        seg = np.concatenate(segs) if segs else np.zeros(0, np.int64)
        cell = np.concatenate(cells) if cells else np.zeros(0, np.int64)
        return seg, cell

    def _crossings_chunk(self, starts, ends, start_vertex):
        m = len(starts)
        seg, cells = self._walk(starts, ends)
        counts = self.bucket_start[cells + 1] - self.bucket_start[cells]
        nz = counts > 0
        seg, cells, counts = seg[nz], cells[nz], counts[nz]
        result = np.zeros(m, np.int64)
        if len(seg) == 0:
            return result
        pair_seg = np.repeat(seg, counts)
        offs = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        pair_tri = self.bucket_tris[np.repeat(self.bucket_start[cells], counts) + offs]
        # A crossing needs the two ends strictly on opposite sides of the triangle's plane; the
        # plane then gives the crossing parameter t, and barycentrics decide inside/outside.
        nx, ny, nz = (k[pair_tri] for k in self._n)
        d = ends - starts
        sx, sy, sz = (starts[pair_seg, k] for k in range(3))
        dx, dy, dz = (d[pair_seg, k] for k in range(3))
        side_p = sx * nx + sy * ny + sz * nz - self._off[pair_tri]
        dn = dx * nx + dy * ny + dz * nz
        straddle = side_p * (side_p + dn) < 0
        # going against an outward normal = entering the volume; leaving does not block
        straddle &= ~self.outward[pair_tri] | (dn < 0)
        keep = np.flatnonzero(straddle)
        pair_seg, pair_tri = pair_seg[keep], pair_tri[keep]
        t = -side_p[keep] / dn[keep]
        tri = self.faces[pair_tri]
        ok = ~(tri == start_vertex[pair_seg, None]).any(1)
        ok &= (t > END_TOLERANCE) & (t < 1 - END_TOLERANCE)
        pair_seg, pair_tri, t = pair_seg[ok], pair_tri[ok], t[ok]
        if len(pair_seg) == 0:
            return result
        wx = sx[keep][ok] + t * dx[keep][ok] - self._a[0][pair_tri]
        wy = sy[keep][ok] + t * dy[keep][ok] - self._a[1][pair_tri]
        wz = sz[keep][ok] + t * dz[keep][ok] - self._a[2][pair_tri]
        d20 = wx * self._e1[0][pair_tri] + wy * self._e1[1][pair_tri] + wz * self._e1[2][pair_tri]
        d21 = wx * self._e2[0][pair_tri] + wy * self._e2[1][pair_tri] + wz * self._e2[2][pair_tri]
        i00, i01, i11, good = (x[pair_tri] for x in self._bary)
        bv = i11 * d20 - i01 * d21
        bw = i00 * d21 - i01 * d20
        hit = good & (bv >= 0) & (bw >= 0) & (bv + bw <= 1)
        # a triangle reached from two buckets is one crossing
        key, first = np.unique(pair_seg[hit] * len(self.faces) + pair_tri[hit], return_index=True)
        seg_hit = key // len(self.faces)
        if self.fold_tolerance > 0 and len(seg_hit):
            seg_hit = self._without_folds(seg_hit, t[hit][first] * np.linalg.norm(d[seg_hit], axis=1))
        return np.bincount(seg_hit, minlength=m)


def segment_hits_triangle(p, q, a, b, c) -> np.ndarray:
    """Vectorised Möller–Trumbore on segments p->q, ignoring orientation and the segment's ends."""
    d = q - p
    e1 = b - a
    e2 = c - a
    pvec = np.cross(d, e2)
    det = (e1 * pvec).sum(1)
    scale = np.linalg.norm(d, axis=1) * np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)
    ok = np.abs(det) > 1e-12 * np.maximum(scale, 1e-300)
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tvec = p - a
    u = (tvec * pvec).sum(1) * inv
    qvec = np.cross(tvec, e1)
    v = (d * qvec).sum(1) * inv
    t = (e2 * qvec).sum(1) * inv
    return ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > END_TOLERANCE) & (t < 1 - END_TOLERANCE)

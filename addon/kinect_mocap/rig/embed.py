"""Embedding, step 1: the discrete embedding of the reduced skeleton into the sphere graph.

Penalty f = sum_i gamma_i b_i over the paper's nine basis terms, searched by A* over partial embeddings
(reduced joints in a fixed order, highest degree first), then the degree-two joints restored by splitting
the shortest graph path of each chain in the rest proportions.

All lengths are in the canonical frame (X left, Y back, Z up) of the unit-cube-scaled character; ``height``
is the character's height there and the rest skeleton is scaled to it.

The weights. Pinocchio learned its gamma by max-margin over ~400 embeddings (values only in a tech
report); ours are set by reasoning about what one unit of each term means, every term being normalised
so that 1 is "clearly wrong" (a reversed left/right, a chain of zero length, a tip one edge short of
the end, a foot 5% of the height off the ground, ...):
  * the terms that decide topology, which limb is which, get the largest weights: chains sharing
    vertices (two chains down the same limb) 3, zero-length chains 3, left/right/up order of joints 2;
  * the shape terms that only choose among plausible embeddings of the right limbs get 1: bone
    orientation (outside a 40 degree cone), short chains, tips not at extreme vertices, feet off the
    ground, joints far along the skeleton but near in the graph;
  * symmetric chain lengths get 0.5: real characters are posed asymmetrically and the refinement step
    evens lengths anyway;
  * "mirror" (a joint away from its partner's mirror image, on a symmetric character) gets 2.
"short" was then lowered to 0.5 on the TUNE half of the caricature DEV set (cartoon limbs are short
by design; ``tools/tune_embedding.py``), with the arms' shoulder placed where the path leaves the trunk
(``ARM_EXIT_RADIUS``), and the HELD_OUT half reported apart.
``bench/bench_embed.py`` measures them: for each term it reports the margin by which the chosen
embedding beats the best embedding with left and right swapped, and which test characters still
embed correctly with that weight set to zero (the ablation).
"""
from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.distance import cdist

from .graph import SphereGraph
from .skeleton import EmbeddingSkeleton

NECK = 1   # core.joints.NECK (the capture joints come first in the embedding skeleton)

TERMS = ("short", "orient_between", "symmetric", "sharing", "feet", "zero_length", "orient_bone",
         "extreme", "far_close", "mirror")
DEFAULT_WEIGHTS = {
    "short": 0.5, "orient_between": 2.0, "symmetric": 0.5, "sharing": 3.0, "feet": 1.0,
    "zero_length": 3.0, "orient_bone": 1.0, "extreme": 1.0, "far_close": 1.0, "mirror": 2.0,
}
# On a mirror-symmetric character (pipeline.SYMMETRIC_VOLUME): centre-line joints are searched
# within this fraction of the height of the mid-plane (or half their sphere's radius, if more), and
# "mirror" costs 1 when a joint lies MIRROR_SCALE of the height away from its partner's mirror image;
# partners farther than MIRROR_REACH from it are not searched at all.
MIDPLANE_TOLERANCE = 0.025
MIRROR_SCALE = 0.1
MIRROR_REACH = 0.25
# a bone pointing within this cone of its rest direction is not penalised: T- and A-poses both fit
ORIENT_TOLERANCE_DEG = 40.0
# chains shorter than this fraction of their rest length (scaled to the character's height) count as
# "short", linearly: the rest proportions are the prior on where the branching joints go. Without it
# nothing stops the pelvis from sliding up into the belly (the legs just get longer); at 0.9 a spine
# embedded at 70% of its rest length costs 0.22, a cartoon's short legs a little more
SHORT_FRACTION = 0.9
# for "orientation between joints" only rest separations above this fraction of the height count, and
# the embedding must keep at least this fraction of each in the same direction
SEPARATION_MIN = 0.08
SEPARATION_KEEP = 0.25
FAT_FRACTION = 0.3  # branching joints (pelvis, neck) sit in the trunk: spheres at least this big
# chains leaving a common joint run together for a little while (the arms and the spine both cross the
# chest from the neck): sharing up to this fraction of the shorter chain is free, two chains down the
# same limb share far more
SHARING_FREE = 0.1
# the runner-up embedding must move some reduced joint at least this fraction of the height
RUNNER_UP_APART = 0.15
GRAPH_SIZE_FOR_FULL_BUDGET = 200
# arms: the shoulder goes where the neck->hand path's spheres first shrink below this fraction of the
# neck's (None: rest proportions along the whole chain)
ARM_EXIT_RADIUS = 0.5


class EmbeddingError(ValueError):
    pass


@dataclass
class DiscreteEmbedding:
    vertices: np.ndarray                 # (R,) graph vertex of each reduced joint
    joints: np.ndarray                   # (S,3) all skeleton joints, canonical frame
    penalty: float
    terms: dict                          # term -> weighted contribution
    expansions: int
    stats: dict = field(default_factory=dict)


class _Problem:
    def __init__(self, graph: SphereGraph, sk: EmbeddingSkeleton, height: float, ground: float,
                 weights: dict, mid_plane: float | None = None, neck_below: float | None = None):
        self.g, self.sk, self.h, self.ground = graph, sk, height, ground
        self.mid = mid_plane
        self._sharing_cache = {}
        self.w = {**DEFAULT_WEIGHTS, **(weights or {})}
        red = sk.reduced
        self.red = red
        self.R = len(red.joints)
        self.N = len(graph.centers)
        self.c = graph.centers
        self.D = graph.distances
        self.euclid = cdist(self.c, self.c)
        self.rest = red.rest * height
        self.length = red.chain_length * height
        self.children = [np.flatnonzero(red.parent == r) for r in range(self.R)]
        adj = graph.adjacency.tocsr()
        self.adj = adj
        # farthest neighbour distance from every source: a vertex is extreme for a chain from p when no
        # neighbour of it is farther from p along the graph
        nbr_max = np.full((self.N, self.N), -np.inf)
        has = np.diff(adj.indptr) > 0
        if adj.nnz:
            cols = self.D[:, adj.indices]
            red_max = np.maximum.reduceat(cols, adj.indptr[:-1][has], axis=1)
            nbr_max[:, has] = red_max
        self.not_extreme = nbr_max > self.D + 1e-9
        self.cos_tol = np.cos(np.radians(ORIENT_TOLERANCE_DEG))
        rmax = graph.radii.max()
        self.candidates = []
        for r in range(self.R):
            if red.degree[r] >= 3:
                cand = np.flatnonzero(graph.radii >= FAT_FRACTION * rmax)
            else:
                cand = np.arange(self.N)
            if self.mid is not None and red.mirror[r] == r:
                tol = np.maximum(MIDPLANE_TOLERANCE * height, 0.5 * graph.radii[cand])
                near = cand[np.abs(self.c[cand, 0] - self.mid) <= tol]
                cand = near if len(near) else cand
            if neck_below is not None and red.joints[r] == NECK:
                low = cand[self.c[cand, 2] <= neck_below]
                cand = low if len(low) else cand
            self.candidates.append(cand)
        # skeleton distance between reduced joints (sum of chain lengths on the reduced tree path)
        self.skel_dist = self._reduced_tree_distances()
        self.parent_cost = [None] * self.R
        self.parent_terms = [None] * self.R
        for r in range(1, self.R):
            self.parent_terms[r] = self._parent_terms_matrix(r)
            self.parent_cost[r] = sum(self.w[k] * v for k, v in self.parent_terms[r].items())
        # admissible heuristic: the cheapest placement of each joint given its parent's vertex
        self.min_given_parent = [None] * self.R
        for r in range(1, self.R):
            m = self.parent_cost[r][:, self.candidates[r]]
            self.min_given_parent[r] = m.min(1)
        self.pair_axes = self._pair_separations()

    # ----------------------------------------------------------------- terms
    def _reduced_tree_distances(self):
        R = self.R
        par = self.red.parent
        dist = np.zeros((R, R))
        for a in range(R):
            for b in range(R):
                ua, ub = [a], [b]
                while par[ua[-1]] >= 0:
                    ua.append(par[ua[-1]])
                while par[ub[-1]] >= 0:
                    ub.append(par[ub[-1]])
                common = next(x for x in ua if x in ub)
                s = sum(self.length[x] for x in ua[:ua.index(common)])
                s += sum(self.length[x] for x in ub[:ub.index(common)])
                dist[a, b] = s
        return dist

    def _parent_terms_matrix(self, r):
        """Terms of chain r as (N parent vertices, N child vertices) matrices."""
        ell = self.length[r]
        L = self.D
        terms = {}
        terms["short"] = np.clip(SHORT_FRACTION * ell - L, 0, None) / (SHORT_FRACTION * ell)
        terms["zero_length"] = (L < 1e-12).astype(float)
        rest_vec = self.rest[r] - self.rest[self.red.parent[r]]
        rest_dir = rest_vec / np.linalg.norm(rest_vec)
        # (parent, child) matrices without an (N,N,3) temporary
        along = self.c @ rest_dir
        norm = self.euclid
        cos = np.where(norm > 0, (along[None, :] - along[:, None]) / np.maximum(norm, 1e-12), -1.0)
        terms["orient_bone"] = np.clip(self.cos_tol - cos, 0, None) / (1 + self.cos_tol)
        if self.red.degree[r] == 1:
            terms["extreme"] = self.not_extreme.astype(float)
        if self.red.foot[r]:
            lift = self.c[:, 2] - self.g.radii - self.ground
            terms["feet"] = np.broadcast_to(np.clip(lift, 0, None) / (0.05 * self.h), (self.N, self.N))
        return terms

    def _pair_separations(self):
        """(a, b, axis, rest separation) for non-adjacent reduced pairs with a clear rest ordering."""
        out = []
        for a, b in itertools.combinations(range(self.R), 2):
            if self.red.parent[a] == b or self.red.parent[b] == a:
                continue
            for axis in (0, 2):
                s = self.rest[b, axis] - self.rest[a, axis]
                if abs(s) >= SEPARATION_MIN * self.h:
                    out.append((a, b, axis, s))
        return out

    def pair_terms(self, r, verts, placed, vr):
        """Terms between joint r (candidates ``vr``) and already placed joints ``placed`` (reduced ids).
        Returns a dict term -> (len(vr),) array."""
        n = len(vr)
        terms = {k: np.zeros(n) for k in ("orient_between", "symmetric", "sharing", "far_close", "mirror")}
        cr = self.c[vr]
        par = self.red.parent
        placed_set = set(placed)
        pairs = [q for q in self._pairs_of(r) if q[0] in placed_set]
        if pairs:
            o_idx = np.array([q[0] for q in pairs])
            axes = np.array([q[1] for q in pairs])
            signed = np.array([q[2] for q in pairs])      # rest separation (o - r), signed
            keep = SEPARATION_KEEP * np.abs(signed)
            # separation o - r along each axis, signed like the rest separation
            sep = self.c[verts[o_idx], axes][None, :] - cr[:, axes]
            terms["orient_between"] += (np.maximum(keep - np.sign(signed) * sep, 0) / keep).sum(1)
        m = self.red.mirror[r]
        if m != r and m in placed and par[r] >= 0:
            Lr = self.D[verts[par[r]], vr]
            Lm = self.D[verts[par[m]], verts[m]]
            terms["symmetric"] += np.abs(Lr - Lm) / (0.5 * (self.length[r] + self.length[m]))
        if m != r and m in placed and self.mid is not None:
            terms["mirror"] += self._mirror_distance(cr, verts[m]) / (MIRROR_SCALE * self.h)
        for o in placed:
            if o == r or par[o] == r or par[r] == o:
                continue
            S = self.skel_dist[r, o]
            if S > 0:
                terms["far_close"] += np.maximum(0.5 * S - self.D[verts[o], vr], 0) / (0.5 * S)
        terms["sharing"] += self._sharing(r, verts, placed, vr)
        return terms

    def _pairs_of(self, r):
        """(other joint, axis, rest separation other - r) of the ordering pairs involving r."""
        if not hasattr(self, "_pairs_cache"):
            self._pairs_cache = {}
        if r not in self._pairs_cache:
            out = []
            for a, b, axis, s in self.pair_axes:
                if a == r:
                    out.append((b, axis, s))
                elif b == r:
                    out.append((a, axis, -s))
            self._pairs_cache[r] = out
        return self._pairs_cache[r]

    def _mirror_distance(self, points, partner_vertex):
        d = points - self.c[partner_vertex]
        d[:, 0] = 2 * self.mid - points[:, 0] - self.c[partner_vertex, 0]
        return np.sqrt((d * d).sum(1))

    def candidates_for(self, r, verts, placed):
        """Where joint r may go given the joints already placed: near its partner's mirror image on a
        symmetric character."""
        cand = self.candidates[r]
        m = self.red.mirror[r]
        if self.mid is None or m == r or m not in placed:
            return cand
        near = cand[self._mirror_distance(self.c[cand], verts[m]) <= MIRROR_REACH * self.h]
        return near if len(near) else cand

    def chain_path(self, r, verts):
        p = self.red.parent[r]
        return self.g.path(int(verts[p]), int(verts[r]))

    def _sharing(self, r, verts, placed, vr):
        """Length of chain r's path (parent vertex -> each candidate) running over other chains' paths,
        over the shorter chain's rest length. Vertices inside the sphere of a joint both chains share
        do not count: chains leave a common joint through its sphere."""
        p = self.red.parent[r]
        vp = int(verts[p])
        pred = self.g.predecessors[vp]
        mark = np.zeros(self.N)
        edge_len = np.where(pred >= 0, np.linalg.norm(self.c - self.c[np.maximum(pred, 0)], axis=1), 0.0)
        total = np.zeros(len(vr))
        for o in placed:
            if self.red.parent[o] < 0:
                continue
            # the overlap with chain o depends only on the three vertices: partial embeddings in the
            # queue share most of them, so each is accumulated once
            key = (vp, int(verts[o]), int(verts[self.red.parent[o]]))
            acc = self._sharing_cache.get(key)
            if acc is None:
                path = self.chain_path(o, verts)
                mark[:] = 0
                mark[path] = edge_len[path]
                ends = {int(verts[o]), int(verts[self.red.parent[o]])}
                for e in ends & {vp}:
                    near = np.linalg.norm(self.c - self.c[e], axis=1) <= self.g.radii[e]
                    mark[near] = 0
                mark[vp] = 0
                acc = _accumulate_to_root(mark, pred, vp)
                self._sharing_cache[key] = acc
            norm = min(self.length[r], self.length[o])
            total += np.maximum(acc[vr] / norm - SHARING_FREE, 0)
        return total

    # ----------------------------------------------------------------- search
    def step_cost(self, r, verts, placed, vr):
        """Cost increment of placing r at each vertex of vr, and its term breakdown."""
        p = self.red.parent[r]
        terms = {}
        if p >= 0:
            for k, m in self.parent_terms[r].items():
                terms[k] = m[verts[p], vr]
        for k, v in self.pair_terms(r, verts, placed, vr).items():
            terms[k] = terms.get(k, 0) + v
        cost = sum(self.w[k] * v for k, v in terms.items())
        return np.asarray(cost, float) * np.ones(len(vr)), terms

    def heuristic_after(self, r_next_index, verts, vr_candidates):
        """Lower bound on the cost still to come once joints order[:r_next_index+1] are placed, with the
        last one at each of ``vr_candidates``."""
        r = r_next_index
        base = 0.0
        for u in range(r + 1, self.R):
            p = self.red.parent[u]
            if p < r:
                base += self.min_given_parent[u][verts[p]]
        extra = np.zeros(len(vr_candidates))
        for u in self.children[r]:
            extra += self.min_given_parent[u][vr_candidates]
        return base + extra


def _accumulate_to_root(mark, pred, root):
    """S[v] = sum of mark over the tree path root -> v (root excluded), by pointer jumping."""
    acc = mark.copy()
    acc[root] = 0.0
    ptr = pred.astype(np.int64).copy()
    ptr[ptr < 0] = root
    ptr[root] = root
    for _ in range(int(np.ceil(np.log2(max(len(mark), 2)))) + 1):
        acc = acc + np.where(ptr != root, acc[ptr], 0.0)
        ptr = ptr[ptr]
        if np.all(ptr == root):
            break
    return acc


def discrete_embedding(graph: SphereGraph, sk: EmbeddingSkeleton, height: float, ground: float,
                       weights: dict | None = None, max_expansions: int = 20000, branch: int = 24,
                       cancel=None, mid_plane: float | None = None,
                       runner_up_expansions: int = 3000, neck_below: float | None = None) -> DiscreteEmbedding:
    """A* over partial embeddings: the queue holds (lower bound, partial assignment); expanding one adds
    the next reduced joint at each of its ``branch`` best vertices (the rest have a higher bound and are
    dropped, as the paper drops partial embeddings with very high bounds).

    After the best embedding the search goes on to the runner-up: the next complete embedding that puts
    some reduced joint at least ``RUNNER_UP_APART`` of the height away from where the best one put it
    (a different reading of the limbs, not the same one shifted by a sphere). A runner-up nearly as
    cheap as the best means the character is ambiguous (which lobes are the arms?)."""
    if len(graph.centers) < 2:
        raise EmbeddingError("the sphere graph has fewer than 2 vertices: the character's interior is too "
                             "thin for tau (limbs thinner than 2 tau?)")
    prob = _Problem(graph, sk, height, ground, weights, mid_plane, neck_below)
    R = prob.R
    counter = itertools.count()
    heap = []
    root_cand = prob.candidates[0]
    h0 = np.zeros(len(root_cand))
    for u in prob.children[0]:
        h0 += prob.min_given_parent[u][root_cand]
    for v, hv in zip(root_cand, h0):
        heapq.heappush(heap, (float(hv), next(counter), 0.0, (int(v),)))
    expansions = 0
    best = runner_up = None
    # an expansion costs about N^2: big graphs (blobs, whose medial surface is a sheet) get fewer
    budget = max_expansions = int(max_expansions * min(1.0, (GRAPH_SIZE_FOR_FULL_BUDGET / prob.N) ** 2))
    while heap:
        bound, _, g, verts = heapq.heappop(heap)
        if len(verts) == R:
            if best is None:
                best = (bound, verts)
                budget = expansions + runner_up_expansions
                continue
            apart = np.linalg.norm(prob.c[list(verts)] - prob.c[list(best[1])], axis=1).max()
            if apart >= RUNNER_UP_APART * height:
                runner_up = (bound, verts)
                break
            continue
        expansions += 1
        if expansions > budget:
            break
        if cancel is not None and expansions % 256 == 0 and cancel():
            raise EmbeddingCancelled("embedding cancelled")
        r = len(verts)
        va = np.full(R, -1, np.int64)
        va[:r] = verts
        cand = prob.candidates_for(r, va, range(r))
        cost, _ = prob.step_cost(r, va, list(range(r)), cand)
        hrest = prob.heuristic_after(r, va, cand)
        f = g + cost + hrest
        take = np.argsort(f)[:branch]
        for t in take:
            if np.isfinite(f[t]):
                heapq.heappush(heap, (float(f[t]), next(counter), float(g + cost[t]), verts + (int(cand[t]),)))
    exhausted = best is None
    if exhausted:
        if not heap:
            raise EmbeddingError("the embedding search found no complete embedding (no candidate vertices)")
        # out of budget: finish the most promising partial embedding greedily (a valid embedding, no
        # longer proven optimal; reported in stats)
        _, _, g, verts = heap[0]
        while len(verts) < R:
            r = len(verts)
            va = np.full(R, -1, np.int64)
            va[:r] = verts
            cand = prob.candidates_for(r, va, range(r))
            cost, _ = prob.step_cost(r, va, list(range(r)), cand)
            f = cost + prob.heuristic_after(r, va, cand)
            t = int(np.argmin(f))
            g, verts = g + float(cost[t]), verts + (int(cand[t]),)
        best = (g, verts)
    verts = np.array(best[1], np.int64)
    terms = evaluate_terms(prob, verts)
    joints = restore_joints(graph, sk, verts)
    return DiscreteEmbedding(verts, joints, float(best[0]), terms, expansions,
                             stats={"graph_vertices": prob.N, "candidates": [len(c) for c in prob.candidates],
                                    "search_exhausted": exhausted,
                                    "runner_up_penalty": float(runner_up[0]) if runner_up else float("inf"),
                                    "runner_up_joints": restore_joints(graph, sk, np.array(runner_up[1]))
                                    if runner_up else None})


class EmbeddingCancelled(EmbeddingError):
    pass


def evaluate_terms(prob: _Problem, verts: np.ndarray) -> dict:
    """Weighted contribution of every term to a complete embedding (for diagnostics and the bench)."""
    out = {k: 0.0 for k in TERMS}
    for r in range(1, prob.R):
        _, terms = prob.step_cost(r, verts, list(range(r)), np.array([verts[r]]))
        for k, v in terms.items():
            out[k] += float(prob.w[k] * np.asarray(v).ravel()[0])
    return out


def embedding_penalty(graph: SphereGraph, sk: EmbeddingSkeleton, height: float, ground: float,
                      verts, weights: dict | None = None, mid_plane: float | None = None) -> dict:
    """Term breakdown of an arbitrary complete embedding (reduced joint -> graph vertex)."""
    prob = _Problem(graph, sk, height, ground, weights, mid_plane)
    return evaluate_terms(prob, np.asarray(verts, np.int64))


def restore_joints(graph: SphereGraph, sk: EmbeddingSkeleton, verts: np.ndarray) -> np.ndarray:
    """All skeleton joints: reduced ones at their vertices, degree-two ones on the shortest graph path of
    their chain at the rest skeleton's length fractions."""
    red = sk.reduced
    out = np.full((sk.size, 3), np.nan)
    out[red.joints[0]] = graph.centers[verts[0]]
    for r in range(1, len(red.joints)):
        chain = red.chains[r]
        p = red.parent[r]
        path = graph.path(int(verts[p]), int(verts[r]))
        pts = graph.centers[path]
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        rest_seg = np.linalg.norm(np.diff(sk.rest[chain], axis=0), axis=1)
        frac = np.concatenate([[0.0], np.cumsum(rest_seg)]) / max(rest_seg.sum(), 1e-12)
        if arc[-1] <= 0:
            out[chain] = pts[0]
            continue
        target = frac * arc[-1]
        first = sk.names[chain[1]] if len(chain) > 2 else ""
        if ARM_EXIT_RADIUS and first.endswith("_SHOULDER"):
            # the shoulder is where the path leaves the trunk (its spheres shrink), wherever the
            # proportions of a long- or short-armed character put it; the rest of the arm splits in
            # the rest proportions from there
            rad = graph.radii[path]
            out_of_trunk = np.flatnonzero(rad < ARM_EXIT_RADIUS * rad[0])
            if len(out_of_trunk) and 0 < arc[out_of_trunk[0]] < arc[-1]:
                a0 = arc[out_of_trunk[0]]
                sub = np.concatenate([[0.0], np.cumsum(rest_seg[1:])]) / max(rest_seg[1:].sum(), 1e-12)
                target = np.concatenate([[0.0], a0 + sub * (arc[-1] - a0)])
        for k in range(3):
            out[chain, k] = np.interp(target, arc, pts[:, k])
    return out


def embed_skeleton(vertices, faces, **kwargs):
    """The whole embedding (``pipeline.embed_skeleton``), importable from here as well."""
    from .pipeline import embed_skeleton as run
    return run(vertices, faces, **kwargs)

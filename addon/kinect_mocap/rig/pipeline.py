"""Pinocchio's skeleton embedding end to end: mesh in, the capture skeleton's joints out.

``embed_skeleton`` runs discretization (unit cube, octree distance field, medial surface, sphere packing,
graph), the discrete embedding and the continuous refinement, and returns the 15 capture joints, the
pelvis and the head/tail of every bone of ``core.joints.BONES`` in the mesh's own coordinates.

Orientation: the character stands along ``up_axis`` and faces ``forward``; its left is up x forward
(Blender: up Z, facing -Y, left +X; a Y-up OBJ usually faces +Z, left +X again), which is the convention
of ``core.joints``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..core import joints as J
from .distance import DistanceField, build_distance_field, triangulate
from .embed import DiscreteEmbedding, EmbeddingCancelled, EmbeddingError, discrete_embedding
from .graph import SphereGraph, build_graph, components, restrict
from .landmarks import place_centre_line, place_hips, place_shoulders
from .medial import medial_points
from .refine import refine_joints
from .skeleton import PELVIS, SKELETON
from .spheres import pack_spheres
from .volume import medial_points as voxel_medial_points
from .volume import VoxelField, guess_orientation, mirror_plane, voxelize

# a volume whose mirror image overlaps itself this well (share of voxels that miss) is taken as
# mirror-symmetric: the embedding keeps the centre-line joints on its mid-plane and pairs mirrored
SYMMETRIC_VOLUME = 0.3


class RigError(ValueError):
    """The mesh cannot be rigged; the message says which step failed and why."""


class RigCancelled(RigError):
    pass


class NotBipedError(RigError):
    """The character is not a biped: the message says what was found instead."""


# The embedding is "doubtful" (the panel shows a warning, the report says so) when the runner-up
# embedding costs less than this much more than the best (relative to max(penalty, 1)): another
# reading of the limbs is nearly as good; or when the penalty itself is this high
NEAR_TIE = 0.05
# the embedded neck (where arms and head branch) this far above the neck's waist (over the height)
# means it went into the head: searched again below the waist
NECK_IN_HEAD = 0.04
DOUBTFUL_PENALTY = 6.0


@dataclass
class EmbeddedSkeleton:
    joint_positions: np.ndarray      # (15,3) in core.joints.JOINTS order, mesh coordinates
    pelvis: np.ndarray               # (3,) the hips' mid-point (head of the PELVIS bone)
    bone_heads: np.ndarray           # (18,3) for core.joints.BONES
    bone_tails: np.ndarray           # (18,3)
    stage_times: dict
    diagnostics: dict
    skeleton_joints: np.ndarray = field(repr=False, default=None)   # (21,3) all embedding joints
    distance_field: DistanceField = field(repr=False, default=None)  # of the (simplified) mesh

    @property
    def bone_names(self):
        return tuple(b.name for b in J.BONES)

    @property
    def stats(self) -> dict:
        """Stage times and the scalar diagnostics, flat (for panels and reports)."""
        out = {f"{k}_s": v for k, v in self.stage_times.items()}
        out.update({k: v for k, v in self.diagnostics.items() if isinstance(v, (int, float, str))})
        return out


_AXES = {"X": 0, "Y": 1, "Z": 2}


def parse_axis(spec: str, what: str) -> np.ndarray:
    s = str(spec).strip().upper()
    sign = -1.0 if s.startswith("-") else 1.0
    s = s.lstrip("+-")
    if s not in _AXES:
        raise RigError(f"{what}: expected an axis like 'Z', '+Z' or '-Y', got {spec!r}")
    v = np.zeros(3)
    v[_AXES[s]] = sign
    return v


def canonical_rotation(up_axis="Z", forward="-Y") -> np.ndarray:
    """Rows: the character's left, back and up in mesh axes (canonical = mesh @ R.T)."""
    up = parse_axis(up_axis, "up_axis")
    fw = parse_axis(forward, "forward")
    if abs(up @ fw) > 0.5:
        raise RigError(f"up_axis {up_axis!r} and forward {forward!r} must be different axes")
    left = np.cross(up, fw)
    return np.stack([left, -fw, up])


def simplify_by_clustering(vertices: np.ndarray, tris: np.ndarray, max_faces: int):
    """Vertex clustering on a uniform grid sized so about ``max_faces`` faces remain; the copy only feeds
    the discretization (the skin attachment uses the full mesh)."""
    v = vertices
    lo, hi = v.min(0), v.max(0)
    area = 0.5 * np.linalg.norm(np.cross(v[tris[:, 1]] - v[tris[:, 0]], v[tris[:, 2]] - v[tris[:, 0]]),
                                axis=1).sum()
    cell = np.sqrt(2.0 * area / max_faces) if area > 0 else float((hi - lo).max()) / 256
    for _ in range(8):
        key = np.floor((v - lo) / cell).astype(np.int64)
        _, cluster, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        cluster = cluster.ravel()
        f = cluster[tris]
        ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
        f = f[ok]
        if len(f) <= max_faces * 1.2:
            break
        cell *= 1.25
    rep = np.zeros((len(counts), 3))
    np.add.at(rep, cluster, v)
    rep /= counts[:, None]
    f = np.unique(np.sort(f, 1), axis=0, return_index=True)[1]
    faces = cluster[tris][ok][np.sort(f)]
    return rep, faces, cell


@dataclass
class Discretization:
    """Everything the embedding needs from the mesh: reusable for several embeddings (the bench's
    weight ablation embeds one discretization many times)."""
    field: DistanceField
    graph: SphereGraph               # canonical frame (unit-cube scale, X left, Y back, Z up)
    rotation: np.ndarray             # canonical = unit @ rotation.T
    unit_mesh: np.ndarray            # the (simplified) mesh's vertices, canonical frame
    height: float
    ground: float
    seconds: float
    diagnostics: dict


def _check_input(vertices, faces):
    try:
        verts = np.asarray(vertices, float)
        if verts.ndim != 2 or verts.shape[1] != 3 or len(verts) < 4:
            raise ValueError(f"vertices: expected an (N>=4, 3) array, got shape {verts.shape}")
        if not np.all(np.isfinite(verts)):
            bad = int(np.flatnonzero(~np.isfinite(verts).all(1))[0])
            raise ValueError(f"vertices: vertex {bad} has a NaN or infinite coordinate")
        tris = triangulate(faces)
        if len(tris) < 4:
            raise ValueError(f"faces: a closed character needs at least 4 triangles, got {len(tris)}")
        if tris.min() < 0 or tris.max() >= len(verts):
            raise ValueError(f"faces: vertex index out of range [0, {len(verts)}) "
                             f"(min {tris.min()}, max {tris.max()})")
    except (ValueError, TypeError) as exc:
        raise RigError(f"bad mesh input: {exc}") from None
    return verts, tris


def discretize(vertices, faces, *, up_axis: str = "Z", forward: str = "-Y", tau: float = 0.003,
               max_depth: int = 8, max_faces: int = 40000, method: str = "voxel", resolution: int = 160,
               progress=None, cancel=None) -> Discretization:
    """Unit cube, octree distance field, medial surface, sphere packing and graph (Pinocchio sec. 3)."""
    def report(frac, msg):
        if progress is not None:
            progress(float(frac), msg)
        if cancel is not None and cancel():
            raise RigCancelled(f"rigging cancelled during {msg}")

    diag = {}
    auto_up, auto_fw = str(up_axis).lower() == "auto", str(forward).lower() == "auto"
    if (auto_up or auto_fw) and method != "voxel":
        raise RigError("up_axis/forward 'auto' needs the voxel discretization (method='voxel')")
    R = None if (auto_up or auto_fw) else canonical_rotation(up_axis, forward)
    verts, tris = _check_input(vertices, faces)
    diag["input_vertices"], diag["input_triangles"] = len(verts), len(tris)
    t0 = time.perf_counter()
    report(0.0, "discretization: distance field")
    work_v, work_f = verts, tris
    if method != "voxel" and len(tris) > max_faces:
        work_v, work_f, cell = simplify_by_clustering(verts, tris, max_faces)
        diag["simplified"] = {"vertices": len(work_v), "triangles": len(work_f), "cell": float(cell)}
    if method == "voxel":
        try:
            df = voxelize(work_v, work_f, resolution=resolution, tau=tau)
        except ValueError as exc:
            raise RigError(f"volume: {exc}") from None
        diag.update(df.diagnostics)
        if R is None and df.inside.any():
            g_up, g_fw, evidence = guess_orientation(df)
            up = g_up if auto_up else up_axis
            fw = g_fw if auto_fw else forward
            if parse_axis(up, "up_axis") @ parse_axis(fw, "forward") != 0:
                fw = next("+" + a for a in "XYZ" if parse_axis(a, "forward") @ parse_axis(up, "up_axis") == 0
                          and a != g_fw[-1]) if not auto_fw else g_fw
            R = canonical_rotation(up, fw)
            diag["orientation"] = {"up": up, "forward": fw, "auto_up": auto_up, "auto_forward": auto_fw,
                                   **evidence}
        elif R is None:
            R = np.eye(3)
        if not df.inside.any():
            raise RigError("volume: the mesh encloses no volume (no point is inside it); an open "
                           "sheet or a flat mesh has no interior to put bones in")
        report(0.3, "discretization: medial surface")
        mp, radii = voxel_medial_points(df)
    else:
        try:
            df = build_distance_field(work_v, work_f, tau=tau, max_depth=max_depth)
        except ValueError as exc:
            raise RigError(f"distance field: {exc}") from None
        diag["octree_leaves"], diag["exact_distance_evaluations"] = df.leaf_count, df.exact_evaluations
        if not np.any(df.leaf_values < 0):
            raise RigError("distance field: the mesh encloses no volume (no point is inside it); an open "
                           "sheet or a flat mesh has no interior to put bones in")
        report(0.3, "discretization: medial surface")
        mp, _ = medial_points(df, tau)
        radii = df.exact.unsigned(mp) if len(mp) else np.empty(0)
    if len(mp) == 0:
        raise RigError(f"medial surface: no interior point is deeper than 2*tau = {2 * tau:g} of the unit "
                       "cube; the character is too thin for tau (limbs thinner than 2 tau)")
    packing = pack_spheres(mp, radii)
    report(0.4, "discretization: sphere graph")
    graph = build_graph(df, packing.centers, packing.radii)
    graph = _largest_component(graph, df, R, diag)
    diag.update(medial_points=len(mp), spheres=len(packing.radii), graph_vertices=len(graph.centers),
                graph_edges=len(graph.edges))
    # canonical frame: rotate the unit-cube coordinates; distances are unchanged
    canon_graph = SphereGraph(graph.centers @ R.T, graph.radii, graph.adjacency, graph.distances,
                              graph.predecessors)
    unit_mesh = df.normalization.to_unit(work_v) @ R.T
    if method == "voxel":
        mid, sym_err = mirror_plane(df, R)
        diag["volume_symmetry_error"] = sym_err
        if sym_err <= SYMMETRIC_VOLUME:
            diag["mid_plane"] = mid
    ground = float(unit_mesh[:, 2].min())
    height = float(unit_mesh[:, 2].max() - ground)
    return Discretization(df, canon_graph, R, unit_mesh, height, ground, time.perf_counter() - t0, diag)


def embed_discretized(disc: Discretization, *, weights: dict | None = None, refine: bool = True,
                      progress=None, cancel=None, max_expansions: int = 20000,
                      landmarks: bool = True) -> EmbeddedSkeleton:
    """Discrete embedding (A*) and refinement on a discretization (Pinocchio sec. 4)."""
    def report(frac, msg):
        if progress is not None:
            progress(float(frac), msg)
        if cancel is not None and cancel():
            raise RigCancelled(f"rigging cancelled during {msg}")

    times = {"discretization": disc.seconds}
    diag = dict(disc.diagnostics)
    df, R = disc.field, disc.rotation
    mid = disc.diagnostics.get("mid_plane")

    def search(neck_below=None):
        try:
            return discrete_embedding(disc.graph, SKELETON, disc.height, disc.ground, weights=weights,
                                      cancel=cancel, max_expansions=max_expansions, mid_plane=mid,
                                      neck_below=neck_below)
        except EmbeddingCancelled as exc:
            raise RigCancelled(str(exc)) from None
        except EmbeddingError as exc:
            raise RigError(f"embedding: {exc}") from None

    def continuous(emb):
        joints, found = emb.joints, {}
        if refine:
            report(0.8, "embedding: refinement")
            ref = refine_joints(df, R, SKELETON, joints, cancel=cancel)
            joints = ref.joints
            found.update(refine_energy=(ref.energy_before, ref.energy_after), refine_rounds=ref.rounds,
                         refine_evaluations=ref.evaluations)
        if landmarks:
            # the joints the graph is too coarse for, from the volume (rig/landmarks.py)
            joints, more = place_hips(df, R, joints, disc.height, disc.ground, mid, disc.graph)
            found.update(more)
            joints, more = place_centre_line(df, R, joints, disc.height, disc.ground, mid)
            found.update(more)
            joints, more = place_shoulders(df, R, joints, disc.height, mid, disc.graph)
            found.update(more)
        return joints, found

    t1 = time.perf_counter()
    report(0.5, "embedding: discrete search")
    emb: DiscreteEmbedding = search()
    times["embedding"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    joints, found = continuous(emb)
    times["refinement"] = time.perf_counter() - t2
    if "neck_moved" in found and emb.joints[J.NECK, 2] > joints[J.NECK, 2] + NECK_IN_HEAD * disc.height:
        # the arms and head branch off far above the neck's waist: the branching sphere is the head
        # (a head bigger than the chest); searched again with the neck below the waist
        t1 = time.perf_counter()
        emb2 = search(neck_below=joints[J.NECK, 2] + 0.01 * disc.height)
        times["embedding"] += time.perf_counter() - t1
        t2 = time.perf_counter()
        joints2, found2 = continuous(emb2)
        times["refinement"] += time.perf_counter() - t2
        if "neck_moved" in found2:
            emb, joints, found = emb2, joints2, found2
            found["neck_searched_below_the_waist"] = 1
    diag.update(penalty=emb.penalty, penalty_terms=emb.terms, search_expansions=emb.expansions,
                search_exhausted=emb.stats["search_exhausted"], reduced_vertices=emb.vertices,
                runner_up_penalty=emb.stats["runner_up_penalty"])
    diag.update(found)

    gaps = _biped_gaps(df, R, joints)
    diag.update({f"gap_{k}": v for k, v in gaps.items()})
    if not any(gaps.values()):
        ext = np.ptp(disc.unit_mesh, axis=0)
        raise NotBipedError(
            "not a biped: found one solid body ({} piece(s), width:depth:height {:.2f}:{:.2f}:1) with no "
            "gap between the legs and none between the arms and the trunk; nothing was rigged".format(
                diag.get("pieces", 1), ext[0] / ext[2], ext[1] / ext[2]))
    diag["joint_asymmetry"] = joint_asymmetry(joints, disc.height,
                                              mid if mid is not None else float(joints[:, 0].mean()))
    if mid is not None:
        joints = symmetrize(joints, mid)
    mesh_joints = df.normalization.from_unit(joints @ R)
    diag["discrete_joints"] = df.normalization.from_unit(emb.joints @ R)
    diag["facing_check"] = _facing_check(disc.unit_mesh, joints, disc.height, disc.ground)
    diag.update({f"assessment_{k}": v for k, v in assess(diag).items()})
    report(1.0, "done")
    return _result(mesh_joints, times, diag, df)


def embed_skeleton(vertices, faces, *, up_axis: str = "Z", forward: str = "-Y", tau: float = 0.003,
                   max_depth: int = 8, max_faces: int = 40000, weights: dict | None = None,
                   refine: bool = True, method: str = "voxel", resolution: int = 160, progress=None,
                   cancel=None) -> EmbeddedSkeleton:
    """Embed the capture skeleton into a closed (or nearly closed) character mesh.

    ``faces`` may be triangles, an (F,k) polygon array or a list of polygons. Meshes over ``max_faces``
    triangles are discretized from a vertex-clustered copy (memory stays bounded); the joints are
    returned in the input's coordinates either way. ``progress(fraction, message)`` is called between
    steps; ``cancel()`` returning True stops with :class:`RigCancelled`. Raises :class:`RigError`
    naming the step that failed.
    """
    disc = discretize(vertices, faces, up_axis=up_axis, forward=forward, tau=tau, max_depth=max_depth,
                      max_faces=max_faces, method=method, resolution=resolution, progress=progress,
                      cancel=cancel)
    orient = disc.diagnostics.get("orientation")
    alt = orient.get("alternative_lateral") if orient and orient["auto_up"] and orient["auto_forward"] else None
    # when two readings are tried, each search gets a quarter of the budget: the right one ends well
    # within it, the wrong one (limbs that are not there) would use all of it
    budget = 20000 if alt is None else 5000
    if alt is None:
        res = embed_discretized(disc, weights=weights, refine=refine, progress=progress, cancel=cancel,
                                max_expansions=budget)
    else:
        # two mirror axes nearly as good: embed both readings and keep the cheaper (the first on a tie);
        # a reading that is not a biped is dropped unless both are not
        a_up, a_fw, _ = guess_orientation(disc.field, lateral=alt)
        other = reorient(disc, a_up, a_fw)
        other.diagnostics["orientation"] = {**orient, "up": a_up, "forward": a_fw, "lateral": "XYZ"[alt]}
        readings, failure = [], None
        for reading in (disc, other):
            try:
                readings.append((embed_discretized(reading, weights=weights, refine=refine, progress=progress,
                                                   cancel=cancel, max_expansions=budget), reading))
            except NotBipedError as exc:
                failure = exc
        if not readings:
            raise failure
        res, disc = min(readings, key=lambda r: r[0].diagnostics["penalty"])
        for stage in ("embedding", "refinement"):   # the time of both searches is the embedding's time
            res.stage_times[stage] = sum(r.stage_times[stage] for r, _ in readings)
    orient = disc.diagnostics.get("orientation")
    if orient and orient["auto_forward"] and res.diagnostics["facing_check"].startswith("feet point backwards"):
        # the guessed forward was the back: the same volume, turned about the up axis
        fw = orient["forward"]
        flipped = ("-" if fw.startswith("+") else "+") + fw[-1]
        turned = reorient(disc, orient["up"], flipped)
        turned.diagnostics["orientation"] = {**orient, "forward": flipped}
        first = res
        res = embed_discretized(turned, weights=weights, refine=refine, progress=progress, cancel=cancel)
        for stage in ("embedding", "refinement"):
            res.stage_times[stage] += first.stage_times[stage]
        res.diagnostics["re_embedded_facing_the_other_way"] = 1
    return res


def reorient(disc: "Discretization", up_axis: str, forward: str) -> "Discretization":
    """The same discretization seen with another up axis and forward."""
    R2 = canonical_rotation(up_axis, forward)
    M = disc.rotation @ R2.T            # old canonical -> unit -> new canonical
    g = disc.graph
    graph = SphereGraph(g.centers @ M, g.radii, g.adjacency, g.distances, g.predecessors)
    diag = dict(disc.diagnostics)
    diag.pop("mid_plane", None)
    if isinstance(disc.field, VoxelField):
        mid, err = mirror_plane(disc.field, R2)
        diag["volume_symmetry_error"] = err
        if err <= SYMMETRIC_VOLUME:
            diag["mid_plane"] = mid
    unit_mesh = disc.unit_mesh @ M
    ground = float(unit_mesh[:, 2].min())
    return Discretization(disc.field, graph, R2, unit_mesh, float(unit_mesh[:, 2].max() - ground), ground,
                          disc.seconds, diag)


def _segment_leaves(df, R, a, b, samples: int = 24) -> bool:
    t = np.linspace(0.0, 1.0, samples)[:, None]
    pts = (a[None] * (1 - t) + b[None] * t) @ R
    return bool(np.any(df.evaluate(pts) > 0.0))


def _biped_gaps(df, R, joints) -> dict:
    """Whether the body has air between the feet (separate legs) and between a hand and the pelvis
    (arms apart from the trunk): a biped has at least one of the two, a blob has neither."""
    pelvis = joints[PELVIS]
    return {"legs": _segment_leaves(df, R, joints[J.L_FOOT], joints[J.R_FOOT]),
            "arms": _segment_leaves(df, R, joints[J.L_HAND], pelvis)
            or _segment_leaves(df, R, joints[J.R_HAND], pelvis)}


def assess(diag: dict) -> dict:
    """What the embedding did, in words and flags: pieces and how they were joined, penalty and
    runner-up, symmetry, and whether the result is doubtful."""
    pen = float(diag.get("penalty", float("nan")))
    runner = float(diag.get("runner_up_penalty", float("inf")))
    margin = (runner - pen) / max(pen, 1.0)
    reasons = []
    if margin < NEAR_TIE:
        reasons.append(f"near tie with the runner-up ({pen:.2f} vs {runner:.2f}): check the arms")
    if pen > DOUBTFUL_PENALTY:
        reasons.append(f"high penalty {pen:.2f}")
    if diag.get("facing_check", "ok").startswith("feet point backwards"):
        reasons.append("the feet point backwards: left and right may be swapped")
    pieces = int(diag.get("pieces", 1))
    if diag.get("inside_by_enclosure_only", 0) > 0.05 * max(diag.get("inside_voxels", 1), 1):
        how = "one volume (parity vote, plus regions the surfaces enclose)"
    else:
        how = "one volume (parity vote per piece, union)"
    joined = f"{pieces} piece(s) joined into {how}" if pieces > 1 else f"1 piece, discretized as {how}"
    sym = diag.get("volume_symmetry_error")
    out = {
        "pieces": pieces, "joined": joined, "penalty": pen, "runner_up_penalty": runner,
        "runner_up_margin": margin, "symmetry_error": float(diag.get("joint_asymmetry", float("nan"))),
        "volume_symmetry_error": float(sym) if sym is not None else float("nan"),
        "mirror_constraint": "mid_plane" in diag, "doubtful": bool(reasons), "doubts": "; ".join(reasons),
    }
    out["summary"] = (f"{joined}; penalty {pen:.2f}, runner-up {runner:.2f}; symmetry error "
                      f"{100 * out['symmetry_error']:.1f}% of height" + (f"; DOUBTFUL: {out['doubts']}"
                                                                          if reasons else ""))
    return out


def joint_asymmetry(joints: np.ndarray, height: float, mid: float) -> float:
    """Mean distance between each joint and its partner's mirror image across ``x = mid`` (centre-line
    joints: twice their distance from the plane), over the height: 0 for a mirror-symmetric embedding."""
    mirrored = joints[SKELETON.mirror].copy()
    mirrored[:, 0] = 2 * mid - mirrored[:, 0]
    return float(np.linalg.norm(joints - mirrored, axis=1).mean() / height)


def symmetrize(joints: np.ndarray, mid: float) -> np.ndarray:
    """Each joint moved half-way to its partner's mirror image: the hips and shoulders symmetric about
    the mid-plane and the centre-line joints on it. The head top is put straight above the skull base
    (an upright head bone)."""
    mirrored = joints[SKELETON.mirror].copy()
    mirrored[:, 0] = 2 * mid - mirrored[:, 0]
    out = 0.5 * (joints + mirrored)
    top, base = SKELETON.index("HEAD_TOP"), J.HEAD
    out[top, :2] = out[base, :2]
    return out


def _largest_component(graph: SphereGraph, df: DistanceField, R: np.ndarray, diag: dict) -> SphereGraph:
    labels = components(graph)
    n_comp = labels.max() + 1
    if n_comp == 1:
        return graph
    volume = np.bincount(labels, weights=graph.radii ** 3)
    main = int(np.argmax(volume))
    up = graph.centers @ R.T[:, 2]
    height = up.max() - up.min() + 2 * graph.radii.max()
    dropped = []
    for c in range(n_comp):
        if c == main:
            continue
        sel = labels == c
        extent = float((up[sel] + graph.radii[sel]).max() - (up[sel] - graph.radii[sel]).min())
        dropped.append(extent)
        if extent > 0.1 * height:
            where = df.normalization.from_unit(graph.centers[sel].mean(0))
            raise RigError(
                "sphere graph disconnected: a part spanning {:.0%} of the height around mesh point "
                "({:.3g}, {:.3g}, {:.3g}) is not connected to the body. A limb thinner than 2*tau "
                "({:.3g} of the largest dimension) or a separate loose part; thicken it, join it or lower "
                "tau".format(extent / height, *where, 2 * df.tau))
    diag["dropped_components"] = len(dropped)
    return restrict(graph, np.flatnonzero(labels == main))


def _facing_check(unit_mesh: np.ndarray, joints: np.ndarray, height: float, ground: float) -> str:
    """Feet stick out forward of the legs: compare where the soles lie (the mesh's bottom 3%) with the
    knees, along the forward axis. The embedding itself cannot tell (it anchors the toes at whichever
    end of the foot fits the forward it was given), the mesh can. Canonical forward is -Y."""
    soles = unit_mesh[unit_mesh[:, 2] < ground + 0.03 * height]
    if len(soles) < 3:
        return "undetermined (no clear soles)"
    knees = joints[[J.L_KNEE, J.R_KNEE]].mean(0)
    ahead = knees[1] - soles[:, 1].mean()
    if ahead > 0.01 * height:
        return "ok"
    if ahead < -0.01 * height:
        return ("feet point backwards: the character probably faces the other way (check 'forward'); "
                "left and right are swapped")
    return "undetermined (the feet are symmetric front to back)"


def _result(mesh_joints: np.ndarray, times: dict, diag: dict, df: DistanceField) -> EmbeddedSkeleton:
    sk = SKELETON
    capture = mesh_joints[:J.JOINT_COUNT].copy()
    pelvis = J.pelvis_point(capture)
    heads, tails = [], []
    for h, t in sk.bone_segments():
        heads.append(pelvis if h == PELVIS else mesh_joints[h])
        tails.append(mesh_joints[t])
    return EmbeddedSkeleton(capture, pelvis, np.stack(heads), np.stack(tails), times, diag,
                            skeleton_joints=mesh_joints, distance_field=df)

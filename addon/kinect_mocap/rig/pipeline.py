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
from .medial import medial_points
from .refine import refine_joints
from .skeleton import PELVIS, SKELETON
from .spheres import pack_spheres


class RigError(ValueError):
    """The mesh cannot be rigged; the message says which step failed and why."""


class RigCancelled(RigError):
    pass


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
               max_depth: int = 8, max_faces: int = 40000, progress=None, cancel=None) -> Discretization:
    """Unit cube, octree distance field, medial surface, sphere packing and graph (Pinocchio sec. 3)."""
    def report(frac, msg):
        if progress is not None:
            progress(float(frac), msg)
        if cancel is not None and cancel():
            raise RigCancelled(f"rigging cancelled during {msg}")

    diag = {}
    R = canonical_rotation(up_axis, forward)
    verts, tris = _check_input(vertices, faces)
    diag["input_vertices"], diag["input_triangles"] = len(verts), len(tris)
    t0 = time.perf_counter()
    report(0.0, "discretization: distance field")
    work_v, work_f = verts, tris
    if len(tris) > max_faces:
        work_v, work_f, cell = simplify_by_clustering(verts, tris, max_faces)
        diag["simplified"] = {"vertices": len(work_v), "triangles": len(work_f), "cell": float(cell)}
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
    if len(mp) == 0:
        raise RigError(f"medial surface: no interior point is deeper than 2*tau = {2 * tau:g} of the unit "
                       "cube; the character is too thin for tau (limbs thinner than 2 tau)")
    radii = df.exact.unsigned(mp)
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
    ground = float(unit_mesh[:, 2].min())
    height = float(unit_mesh[:, 2].max() - ground)
    return Discretization(df, canon_graph, R, unit_mesh, height, ground, time.perf_counter() - t0, diag)


def embed_discretized(disc: Discretization, *, weights: dict | None = None, refine: bool = True,
                      progress=None, cancel=None) -> EmbeddedSkeleton:
    """Discrete embedding (A*) and refinement on a discretization (Pinocchio sec. 4)."""
    def report(frac, msg):
        if progress is not None:
            progress(float(frac), msg)
        if cancel is not None and cancel():
            raise RigCancelled(f"rigging cancelled during {msg}")

    times = {"discretization": disc.seconds}
    diag = dict(disc.diagnostics)
    df, R = disc.field, disc.rotation
    t1 = time.perf_counter()
    report(0.5, "embedding: discrete search")
    try:
        emb: DiscreteEmbedding = discrete_embedding(disc.graph, SKELETON, disc.height, disc.ground,
                                                    weights=weights, cancel=cancel)
    except EmbeddingCancelled as exc:
        raise RigCancelled(str(exc)) from None
    except EmbeddingError as exc:
        raise RigError(f"embedding: {exc}") from None
    times["embedding"] = time.perf_counter() - t1
    diag.update(penalty=emb.penalty, penalty_terms=emb.terms, search_expansions=emb.expansions,
                search_exhausted=emb.stats["search_exhausted"], reduced_vertices=emb.vertices)

    t2 = time.perf_counter()
    joints = emb.joints
    if refine:
        report(0.8, "embedding: refinement")
        ref = refine_joints(df, R, SKELETON, joints, cancel=cancel)
        joints = ref.joints
        diag.update(refine_energy=(ref.energy_before, ref.energy_after), refine_rounds=ref.rounds,
                    refine_evaluations=ref.evaluations)
    times["refinement"] = time.perf_counter() - t2

    mesh_joints = df.normalization.from_unit(joints @ R)
    diag["discrete_joints"] = df.normalization.from_unit(emb.joints @ R)
    diag["facing_check"] = _facing_check(disc.unit_mesh, joints, disc.height, disc.ground)
    report(1.0, "done")
    return _result(mesh_joints, times, diag, df)


def embed_skeleton(vertices, faces, *, up_axis: str = "Z", forward: str = "-Y", tau: float = 0.003,
                   max_depth: int = 8, max_faces: int = 40000, weights: dict | None = None,
                   refine: bool = True, progress=None, cancel=None) -> EmbeddedSkeleton:
    """Embed the capture skeleton into a closed (or nearly closed) character mesh.

    ``faces`` may be triangles, an (F,k) polygon array or a list of polygons. Meshes over ``max_faces``
    triangles are discretized from a vertex-clustered copy (memory stays bounded); the joints are
    returned in the input's coordinates either way. ``progress(fraction, message)`` is called between
    steps; ``cancel()`` returning True stops with :class:`RigCancelled`. Raises :class:`RigError`
    naming the step that failed.
    """
    disc = discretize(vertices, faces, up_axis=up_axis, forward=forward, tau=tau, max_depth=max_depth,
                      max_faces=max_faces, progress=progress, cancel=cancel)
    return embed_discretized(disc, weights=weights, refine=refine, progress=progress, cancel=cancel)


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

"""Pinocchio skeleton embedding: per-stage times (discretization, embedding, refinement) on the real
characters, against the paper's Table 1 (single-threaded 1.73 GHz Core Duo, mean of 16 characters of
33,224 vertices: discretization 24.3 s, embedding 5.2 s), and the joint placement error on the MakeHuman
body against its ground-truth rig, plus the penalty-weight measurements (margin over the left/right
swapped embedding, and the ablation: which characters still embed correctly with one weight at zero).

Run alone: ``python -m bench --only embed`` (or ``python -m bench.bench_embed`` for a printout)."""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

PAPER_MEAN_VERTICES = 33224
PAPER_DISCRETIZATION_S = 24.3
PAPER_EMBEDDING_S = 5.2

def shared_data() -> Path:
    env = os.environ.get("KINECT_MOCAP_SHARED_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "data"


def load_obj(path):
    """Vertices (N,3) and polygon faces (list) of an OBJ file, the 'v' and 'f' records only."""
    verts, faces = [], []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for n, line in enumerate(fh, 1):
            if line.startswith("v "):
                try:
                    verts.append([float(x) for x in line.split()[1:4]])
                except ValueError:
                    raise ValueError(f"{path}:{n}: expected 3 numbers after 'v'") from None
            elif line.startswith("f "):
                idx = [int(t.split("/")[0]) for t in line.split()[1:]]
                faces.append([i - 1 if i > 0 else len(verts) + i for i in idx])
    return np.asarray(verts, float), faces


def makehuman_ground_truth(data: Path) -> tuple[np.ndarray, float]:
    """(15,3) ground-truth joints in OBJ coordinates, and the body height."""
    from kinect_mocap.rig.accuracy import capture_joints_from_heads
    bones = json.loads((data / "meshes/makehuman_mpfb2/derived/gt_bones_game_engine.json").read_text())
    gt = capture_joints_from_heads(lambda bone: bones[bone]["head"])
    return gt, None


def joint_errors(result, gt: np.ndarray, height: float) -> np.ndarray:
    """Per-joint placement error in % of the height."""
    return np.linalg.norm(result.joint_positions - gt, axis=1) / height * 100


def check_biped(result, up: int, left: int) -> list[str]:
    """What is wrong with an embedding of an upright biped, in words (empty when plausible)."""
    from kinect_mocap.core import joints as J
    p = result.joint_positions
    problems = []
    if not p[J.L_HAND, left] > p[J.R_HAND, left]:
        problems.append("left hand not on the left")
    if not p[J.L_FOOT, left] > p[J.R_FOOT, left]:
        problems.append("left foot not on the left")
    if not p[J.HEAD, up] > p[J.NECK, up] > p[J.TORSO, up] > result.pelvis[up]:
        problems.append("head/neck/torso/pelvis not stacked upwards")
    for f in (J.L_FOOT, J.R_FOOT):
        if not p[f, up] < p[J.L_KNEE, up] and p[f, up] < p[J.R_KNEE, up]:
            problems.append("feet not below the knees")
    return problems


CHARACTERS = (
    ("pinocchio test.obj", "meshes/pinocchio/test.obj", "Y", "+Z"),
    ("MakeHuman body", "meshes/makehuman_mpfb2/derived/base_body_only.obj", "Y", "+Z"),
)


def subdivide_quads(v: np.ndarray, faces) -> tuple[np.ndarray, list]:
    """Split every quad into four (edge mid-points and centre, no smoothing): the same surface with
    about four times the vertices, to time the discretization at the paper's mean size."""
    v = list(map(tuple, v))
    mids: dict = {}

    def mid(a, b):
        k = (a, b) if a < b else (b, a)
        if k not in mids:
            mids[k] = len(v)
            v.append(tuple((np.asarray(v[a]) + np.asarray(v[b])) / 2))
        return mids[k]

    out = []
    for f in faces:
        if len(f) != 4:
            out.append(f)
            continue
        c = len(v)
        v.append(tuple(np.mean([v[i] for i in f], axis=0)))
        m = [mid(f[i], f[(i + 1) % 4]) for i in range(4)]
        for i in range(4):
            out.append([f[i], m[i], c, m[i - 1]])
    return np.asarray(v, float), out


def _stages(report, label, n, res, total):
    st, d = res.stage_times, res.diagnostics
    report.add(f"{label} ({n} v): discretization", st["discretization"], "s",
               "Pinocchio Table 1 mean (33k v, 1.73 GHz)", PAPER_DISCRETIZATION_S, better="lower",
               note=f"{d['octree_leaves']} leaves, {d['exact_distance_evaluations']} exact distances, "
                    f"{d['spheres']} spheres" + (f", simplified to {d['simplified']['triangles']} tris"
                                                 if "simplified" in d else ""))
    report.add(f"{label} ({n} v): embedding (discrete)", st["embedding"], "s",
               "Pinocchio Table 1 mean", PAPER_EMBEDDING_S, better="lower",
               note=f"{d['search_expansions']} A* expansions")
    report.add(f"{label} ({n} v): refinement", st["refinement"], "s", better="lower")
    report.add(f"{label} ({n} v): total embed_skeleton", total, "s", "Pinocchio Table 1 mean disc.+emb.",
               PAPER_DISCRETIZATION_S + PAPER_EMBEDDING_S, better="lower")


def run(report) -> None:
    from kinect_mocap.rig.pipeline import discretize, embed_discretized
    data = shared_data()
    for label, rel, up, fw in CHARACTERS:
        path = data / rel
        if not path.exists():
            report.skip(f"embed {label}", f"{path} not found")
            continue
        v, f = load_obj(path)
        t0 = time.perf_counter()
        disc = discretize(v, f, up_axis=up, forward=fw)
        res = embed_discretized(disc)
        total = time.perf_counter() - t0
        _stages(report, label, len(v), res, total)
        problems = check_biped(res, up="XYZ".index(up), left=0)
        report.add(f"{label}: plausible biped (hands/feet sides, spine order)", 0.0 if problems else 1.0, "",
                   better="higher", note="; ".join(problems) or "ok")
        if "makehuman" in rel:
            gt, _ = makehuman_ground_truth(data)
            height = float(v[:, 1].max() - v[:, 1].min())
            err = joint_errors(res, gt, height)
            report.add("MakeHuman joint error, mean", float(err.mean()), "% height", better="lower")
            report.add("MakeHuman joint error, max", float(err.max()), "% height", better="lower",
                       note="worst: " + _worst(err))
            disc_err = np.linalg.norm(res.diagnostics["discrete_joints"][:15] - gt, axis=1) / height * 100
            report.add("MakeHuman joint error before refinement, mean", float(disc_err.mean()), "% height",
                       better="lower")
        _weights(report, label, disc, up)
    # the paper's mean character has 33k vertices: the MakeHuman body subdivided once (53k) is timed too
    path = data / CHARACTERS[1][1]
    if path.exists():
        v, f = subdivide_quads(*load_obj(path))
        from kinect_mocap.rig.pipeline import embed_skeleton
        t0 = time.perf_counter()
        res = embed_skeleton(v, f, up_axis="Y", forward="+Z")
        _stages(report, "MakeHuman subdivided", len(v), res, time.perf_counter() - t0)
        # and twice (214k vertices): the large-mesh path, its memory measured by tracemalloc (numpy's
        # allocations are traced)
        import tracemalloc
        v2, f2 = subdivide_quads(v, f)
        tracemalloc.start()
        t0 = time.perf_counter()
        res = embed_skeleton(v2, f2, up_axis="Y", forward="+Z")
        total = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1] / 2 ** 20
        tracemalloc.stop()
        _stages(report, "MakeHuman subdivided twice", len(v2), res, total)
        report.add(f"MakeHuman subdivided twice ({len(v2)} v): peak memory of embed_skeleton", peak, "MiB",
                   better="lower", note=f"discretized from {res.diagnostics['simplified']['triangles']} "
                                        "clustered triangles")
        gt, _ = makehuman_ground_truth(data)
        err = joint_errors(res, gt, float(v[:, 1].max() - v[:, 1].min()))
        report.add("MakeHuman subdivided twice: joint error, mean", float(err.mean()), "% height",
                   better="lower")


def _worst(err):
    from kinect_mocap.core import joints as J
    k = int(np.argmax(err))
    return f"{J.JOINTS[k]} {err[k]:.1f}%"


def _weights(report, label, disc, up) -> None:
    """The weights measured on one discretization: (1) the margin by which the chosen embedding beats
    the same embedding with left and right swapped (and which terms pay for the swap), (2) the
    ablation: does the embedding stay a plausible biped with each weight set to zero."""
    from kinect_mocap.rig.embed import DEFAULT_WEIGHTS, embedding_penalty
    from kinect_mocap.rig.pipeline import embed_discretized
    from kinect_mocap.rig.skeleton import SKELETON
    base = embed_discretized(disc, refine=False)
    verts = np.asarray(base.diagnostics["reduced_vertices"])
    swapped = verts[SKELETON.reduced.mirror]
    chosen = embedding_penalty(disc.graph, SKELETON, disc.height, disc.ground, verts)
    swap = embedding_penalty(disc.graph, SKELETON, disc.height, disc.ground, swapped)
    margin = sum(swap.values()) - sum(chosen.values())
    payers = ", ".join(f"{k} +{swap[k] - chosen[k]:.2f}" for k in DEFAULT_WEIGHTS if swap[k] - chosen[k] > 1e-6)
    report.add(f"{label}: penalty margin over the left/right swap", margin, "", better="higher",
               note=f"chosen {sum(chosen.values()):.3f}; the swap pays {payers or 'nothing'}")
    broken = []
    for term in DEFAULT_WEIGHTS:
        res = embed_discretized(disc, weights={term: 0.0}, refine=False)
        if check_biped(res, up="XYZ".index(up), left=0) or \
                not np.array_equal(res.diagnostics["reduced_vertices"], verts):
            broken.append(term)
    report.add(f"{label}: weights whose removal changes the embedding", float(len(broken)), "",
               better="higher", note=", ".join(broken) or "none (the others suffice here)")


if __name__ == "__main__":
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench import Report
    rep = Report(module="bench_embed")
    run(rep)
    for r in rep.rows:
        print(f"{r.name}: {r.value:.4g} {r.unit}  {r.baseline_name or ''} {r.baseline_value or ''}  {r.note}")

"""Auto-rigging end to end (discretize + embed + attach), each stage's wall and process-CPU time, on
MakeHuman (and subdivided to 53k vertices), Pinocchio's test.obj and the DEV caricature set (its tune
and held-out halves reported apart), with the joint error against the warped ground truth. Baselines
in the same process: Blender's Automatic Weights on the same skeleton, and issue 4's octree
discretization on MakeHuman. Also the penalty-weight measurements (margin over the left/right swapped
embedding, and the ablation: which weights change the embedding when set to zero).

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


def _cpu_wall(fn):
    c0, t0 = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def _blender_baseline(v, tris, res):
    """Blender's Automatic Weights on the same mesh and the embedded skeleton, in this process:
    (seconds, Blender's error or None). None when bpy is unavailable."""
    try:
        import bpy
    except ImportError:
        return None
    from kinect_mocap.blender import rig_io
    from kinect_mocap.blender.armature import build_armature
    bpy.ops.wm.read_factory_settings(use_empty=True)
    mesh = bpy.data.meshes.new("character")
    mesh.from_pydata(np.asarray(v, float).tolist(), [], np.asarray(tris).tolist())
    obj = bpy.data.objects.new("character", mesh)
    bpy.context.scene.collection.objects.link(obj)
    arm = build_armature(rig_io.capture_fit(res.joint_positions, res.bone_heads, res.bone_tails), name="Rig")
    _, seconds, error = rig_io.blender_auto_weights(obj, arm, list(res.bone_names))
    return seconds, error


def rig_end_to_end(report, label, v, faces, truth=None, height_axis=1, baseline=True):  # noqa: C901
    """discretize + embed (+ refine) + attach, each stage's wall and CPU time, the joint error
    against ``truth`` and Blender's Automatic Weights time on the same skeleton (the ratio)."""
    from kinect_mocap.rig import attach
    from kinect_mocap.rig.distance import triangulate
    from kinect_mocap.rig.pipeline import embed_skeleton
    tris = triangulate(faces)
    # what the operator and the command run: auto orientation (both readings when ambiguous)
    res, w_de, c_de = _cpu_wall(lambda: embed_skeleton(v, tris, up_axis="auto", forward="auto"))
    _, w_a, c_a = _cpu_wall(lambda: attach.attach(v, tris, res.bone_heads, res.bone_tails, res.bone_names))
    total_w, total_c = w_de + w_a, c_de + c_a
    d = res.diagnostics
    st = res.stage_times
    out = {"label": label, "vertices": len(v), "wall": total_w, "cpu": total_c,
           "stages": {"discretize": st["discretization"], "embed": st["embedding"],
                      "refine": st["refinement"], "attach": w_a}}
    note = (f"{len(v)} v, {d['pieces']} piece(s), grid {'x'.join(map(str, d['grid']))}, {d['spheres']} spheres; "
            + "; ".join(f"{k} {a:.2f} s" for k, a in out["stages"].items())
            + f" wall; CPU discretize+embed+refine {c_de:.2f} s, attach {c_a:.2f} s"
            + f"; penalty {d['penalty']:.2f}, runner-up {d['runner_up_penalty']:.2f}"
            + (" DOUBTFUL" if d["assessment_doubtful"] else ""))
    base = _blender_baseline(v, tris, res) if baseline else None
    report.add(f"rig {label}: end to end (wall)", total_w, "s",
               "Blender Automatic Weights (same skeleton)" if base else None,
               base[0] if base else None, "lower", note + (f"; Blender: {base[1]}" if base and base[1] else ""))
    report.add(f"rig {label}: end to end (CPU)", total_c, "s", better="lower",
               note="process CPU time (the machine is shared: wall time is noisy)")
    if truth is not None:
        err = np.linalg.norm(res.joint_positions - truth, axis=1) / np.ptp(v[:, height_axis]) * 100
        out["err"] = err
        report.add(f"rig {label}: joint error mean", float(err.mean()), "% height", better="lower",
                   note="worst " + _worst(err))
    return out


def run(report) -> None:
    from kinect_mocap.rig.pipeline import discretize, embed_discretized
    data = shared_data()
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    mh_path = data / CHARACTERS[1][1]
    if mh_path.exists():
        v, f = load_obj(mh_path)
        gt, _ = makehuman_ground_truth(data)
        rig_end_to_end(report, "MakeHuman", v, f, gt)
        # before (issue 4's octree SDF with ray-parity sign), same process
        (res_old), w_old, c_old = _cpu_wall(lambda: embed_discretized(discretize(v, f, up_axis="Y", forward="+Z",
                                                                               method="octree")))
        err = joint_errors(res_old, gt, float(np.ptp(v[:, 1])))
        disc_new, w_new, c_new = _cpu_wall(lambda: embed_discretized(discretize(v, f, up_axis="Y", forward="+Z")))
        report.add("MakeHuman: discretize+embed, voxel volume", w_new, "s", "octree SDF (issue 4)", w_old,
                   "lower", f"CPU {c_new:.2f} s vs {c_old:.2f} s; octree joint error mean {err.mean():.2f}% "
                            f"worst {_worst(err)}")
        # a 50k-vertex character: the body subdivided once (53k)
        v2, f2 = subdivide_quads(v, f)
        rig_end_to_end(report, "MakeHuman subdivided", v2, f2, gt)
        _weights(report, "MakeHuman", discretize(v, f, up_axis="Y", forward="+Z"), "Y")
    pin = data / CHARACTERS[0][1]
    if pin.exists():
        v, f = load_obj(pin)
        rig_end_to_end(report, "Pinocchio test.obj", v, f)
    if not mh_path.exists():
        report.skip("caricature DEV set", f"{mh_path} not found")
        return
    from blender_test_scenes.caricatures import HELD_OUT, TUNE, caricature, load_base
    base = load_base(data)
    for part, cs in (("tune", TUNE), ("held-out", HELD_OUT)):
        rows = [rig_end_to_end(report, f"{part} {c.name}", *caricature(*base, c)) for c in cs]
        err = np.array([r["err"] for r in rows])
        worst = np.unravel_index(err.argmax(), err.shape)
        from kinect_mocap.core import joints as J
        report.add(f"caricatures {part}: joint error mean", float(err.mean()), "% height", better="lower",
                   note=f"{len(cs)} characters; worst joint {J.JOINTS[worst[1]]} of {cs[worst[0]].name} "
                        f"{err.max():.1f}%; per character " + ", ".join(f"{c.name} {e.mean():.1f}" for c, e in zip(cs, err)))
        report.add(f"caricatures {part}: slowest end to end (wall)", max(r["wall"] for r in rows), "s",
                   better="lower", note=f"CPU max {max(r['cpu'] for r in rows):.2f} s; budget 5 s")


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

"""Rigging: our skin attachment against Blender's Automatic Weights, per stage, with accuracy.

``run(report)`` adds rows; ``python -m bench --only rig`` runs just this module.

1. MakeHuman body (13,380 vertices, CC0) with its ground-truth game_engine skeleton (52 deforming
   bones): our attachment and ``parent_set(type='ARMATURE_AUTO')`` on the same mesh and bones in
   this process, best of ``REPEATS`` each; accuracy of both against the ground-truth weights
   (mean L1, dominant bone, influence precision/recall at weight > 0.05); our per-stage times.
2. The same body subdivided (Blender's Subdivision Surface, applied) to ~53k and ~214k vertices:
   time and peak traced memory of ours (the largest on a simplified copy) vs Blender's.
3. When the embedding (rig/embed.py) is present: embedding time and joint placement error against
   the ground truth in % of height, on MakeHuman and Pinocchio's own demo character.
"""
from __future__ import annotations

import time
import tracemalloc
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
MAKEHUMAN = SHARED / "meshes" / "makehuman_mpfb2"
PINOCCHIO = SHARED / "meshes" / "pinocchio" / "test.obj"
REPEATS = 3
C_SWEEP = (1.0, 2.0, 4.0, 8.0)


def _best(fn, repeats=REPEATS):
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def _truth_armature(bpy, gt, obj):
    import sys
    sys.path.insert(0, str(REPO / "tests"))
    from test_rig_blender import build_truth_armature
    return build_truth_armature(bpy, gt, np.array(obj.matrix_world))


def _scene_with_truth(bpy, gt):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.obj_import(filepath=str(MAKEHUMAN / "derived" / "base_body_only.obj"))
    obj = bpy.context.selected_objects[0]
    return obj, _truth_armature(bpy, gt, obj)


def makehuman_attachment(report) -> None:
    import bpy
    from kinect_mocap.blender import rig_io
    from kinect_mocap.rig import accuracy, attach

    gt = accuracy.load_makehuman(MAKEHUMAN)
    obj, arm = _scene_with_truth(bpy, gt)
    v, tris = rig_io.mesh_arrays(obj)
    names, heads, tails = rig_io.deform_bones(arm)
    truth = gt.weights[:, [gt.bone_names.index(n) for n in names]]

    ours_s, ours = _best(lambda: attach.attach(v, tris, heads, tails, names))
    blender_s, (theirs, _, error) = _best(lambda: rig_io.blender_auto_weights(obj, arm, names))
    e_ours = accuracy.weight_errors(ours.dense(), truth)
    e_bl = accuracy.weight_errors(theirs, truth)
    note = f"MakeHuman body {len(v)} vertices, GT game_engine skeleton ({len(names)} deforming bones)"
    report.add("attachment time", ours_s, "s", "Blender Automatic Weights", blender_s, "lower", note)
    for stage in ("t_laplacian", "t_nearest_bones", "t_visibility", "t_factorise", "t_solve"):
        report.add(f"attachment stage {stage[2:]}", ours.stats[stage], "s", better="lower",
                   note="last of the timed runs")
    labels = {"mean_l1": ("mean L1 weight error", "lower"),
              "dominant_agreement": ("dominant-bone agreement", "higher"),
              "precision": ("influence precision (w>0.05)", "higher"),
              "recall": ("influence recall (w>0.05)", "higher")}
    for key, (label, better) in labels.items():
        report.add(label, e_ours[key], "", "Blender Automatic Weights", e_bl[key], better,
                   "vs MakeHuman ground-truth weights" + (f"; Blender error: {error}" if error else ""))
    for c in C_SWEEP:
        e = accuracy.weight_errors(attach.attach(v, tris, heads, tails, names, c=c).dense(), truth)
        report.add(f"sensitivity: mean L1 at c={c:g}", e["mean_l1"], "", better="lower",
                   note=f"dominant agreement {e['dominant_agreement']:.3f}; default c = 4")


def _subdivided(bpy, obj, levels):
    mod = obj.modifiers.new("subdiv", 'SUBSURF')
    mod.levels = levels
    mod.render_levels = levels
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.modifier_apply(modifier=mod.name)


def large_meshes(report) -> None:
    import bpy
    from kinect_mocap.blender import rig_io
    from kinect_mocap.rig import accuracy, attach

    gt = accuracy.load_makehuman(MAKEHUMAN)
    for levels, simplify in ((1, None), (2, 60_000)):
        obj, arm = _scene_with_truth(bpy, gt)
        _subdivided(bpy, obj, levels)
        v, tris = rig_io.mesh_arrays(obj)
        names, heads, tails = rig_io.deform_bones(arm)
        t0 = time.perf_counter()
        w = attach.attach(v, tris, heads, tails, names, simplify_to=simplify)
        ours_s = time.perf_counter() - t0
        # memory in a second run: tracing slows numpy several-fold, so it is not timed
        tracemalloc.start()
        attach.attach(v, tris, heads, tails, names, simplify_to=simplify)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        _, blender_s, error = rig_io.blender_auto_weights(obj, arm, names)
        how = f"on a {w.stats['simplified_to']}-vertex copy" if simplify else "full mesh"
        report.add(f"attachment {len(v) // 1000}k vertices", ours_s, "s", "Blender Automatic Weights",
                   blender_s, "lower", f"{how}; every vertex weighted: "
                   f"{bool((w.matrix.getnnz(axis=1) > 0).all())}" + (f"; Blender: {error}" if error else ""))
        report.add(f"attachment {len(v) // 1000}k vertices peak memory", peak / 2**20, "MiB",
                   better="lower", note="tracemalloc peak (numpy/scipy allocations)")


def embedding(report) -> None:
    from kinect_mocap.blender import ops_rig
    why = ops_rig.embedding_available()
    if why:
        report.skip("embedding", why)
        return
    from kinect_mocap.rig import accuracy
    gt = accuracy.load_makehuman(MAKEHUMAN)
    from kinect_mocap.rig.mesh import triangulate
    # embedding works in Blender axes: OBJ (x, y, z) Y-up -> (x, -z, y)
    to_blender = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)
    tris, _ = triangulate(gt.faces)
    t0 = time.perf_counter()
    (joints_xyz, _, _), stats = ops_rig.embed(gt.vertices @ to_blender.T, tris)
    seconds = time.perf_counter() - t0
    truth = accuracy.capture_joints_from_truth(gt) @ to_blender.T
    err = accuracy.joint_errors(joints_xyz, truth, gt.height)
    report.add("embedding time (MakeHuman)", seconds, "s", better="lower",
               note=", ".join(f"{k} {v:.2f}" for k, v in stats.items() if isinstance(v, float)))
    report.add("joint error mean (MakeHuman)", err["mean_percent"], "% height", better="lower")
    report.add("joint error max (MakeHuman)", err["max_percent"], "% height", better="lower",
               note="worst: " + max(err["per_joint_percent"], key=err["per_joint_percent"].get))
    if PINOCCHIO.exists():
        v, faces = accuracy.read_obj(PINOCCHIO)
        tris, _ = triangulate(faces)
        t0 = time.perf_counter()
        ops_rig.embed(v @ to_blender.T, tris)
        report.add("embedding time (Pinocchio test.obj)", time.perf_counter() - t0, "s", better="lower",
                   note=f"{len(v)} vertices")


def run(report) -> None:
    if not MAKEHUMAN.exists():
        report.skip("rigging", f"{MAKEHUMAN} not available")
        return
    makehuman_attachment(report)
    large_meshes(report)
    embedding(report)


if __name__ == "__main__":
    import sys
    sys.path.insert(0, str(REPO))
    from bench import Report
    r = Report(module="bench_rig")
    run(r)
    for row in r.rows:
        print(row.name, row.value, row.unit, row.baseline_value, row.ratio, row.note)

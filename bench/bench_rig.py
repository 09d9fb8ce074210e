"""Rigging: our skin attachment against Blender's Automatic Weights, per stage, with accuracy.

``run(report)`` adds rows; ``python -m bench --only rig`` runs just this module.

1. MakeHuman body (13,380 vertices, CC0) with its ground-truth game_engine skeleton (52 deforming
   bones): our attachment and ``parent_set(type='ARMATURE_AUTO')`` on the same mesh and bones in
   this process, best of ``REPEATS`` each; accuracy of both against the ground-truth weights
   (mean L1, dominant bone, influence precision/recall at weight > 0.05); our per-stage times.
2. Robustness: the body scaled to 0.83 units, with flipped normals, with a loose cube, and the
   whole base.obj with its helper geometry (154 islands): accuracy and unweighted vertices of both.
3. The same body subdivided (Blender's Subdivision Surface, applied) to ~53k and ~214k vertices:
   time and peak traced memory of ours (the largest on a simplified copy) vs Blender's.
4. Auto-Rig end to end on MakeHuman and Pinocchio's demo character (embedding + attachment), our
   attachment vs Blender's on the embedded skeleton, joint placement error vs the ground truth.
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
    from kinect_mocap.blender import rig_io
    m = np.array(obj.matrix_world)
    return rig_io.armature_from_segments(
        "GroundTruth", gt.bone_names, gt.heads @ m[:3, :3].T + m[:3, 3], gt.tails @ m[:3, :3].T + m[:3, 3],
        gt.parents, gt.deforming())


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


def robustness(report) -> None:
    """The same body and skeleton, altered the ways issue 4 lists: scaled to 0.83 units tall,
    normals flipped, a loose cube beside the body. Accuracy of both on the body's vertices."""
    import bmesh
    import bpy
    from mathutils import Matrix
    from kinect_mocap.blender import rig_io
    from kinect_mocap.rig import accuracy, attach

    gt = accuracy.load_makehuman(MAKEHUMAN)

    def scaled(obj, arm):
        obj.scale = arm.scale = (0.05, 0.05, 0.05)

    def flipped(obj, arm):
        obj.data.flip_normals()

    def island(obj, arm):
        bm = bmesh.new()
        bm.from_mesh(obj.data)
        bmesh.ops.create_cube(bm, size=1.0, matrix=Matrix.Translation((6.0, 0.0, 0.0)))
        bm.to_mesh(obj.data)
        bm.free()

    for label, change in (("scaled to 0.83 units", scaled), ("normals flipped", flipped),
                          ("loose cube beside the body", island)):
        obj, arm = _scene_with_truth(bpy, gt)
        change(obj, arm)
        bpy.context.view_layer.update()
        v, tris = rig_io.mesh_arrays(obj)
        names, heads, tails = rig_io.deform_bones(arm)
        truth = gt.weights[:, [gt.bone_names.index(n) for n in names]]
        ours = attach.attach(v, tris, heads, tails, names).dense()
        with _quiet():
            theirs, _, error = rig_io.blender_auto_weights(obj, arm, names)
        n = len(truth)
        e_o = accuracy.weight_errors(ours[:n], truth)
        e_b = accuracy.weight_errors(theirs[:n], truth)
        report.add(f"robustness, {label}: mean L1", e_o["mean_l1"], "", "Blender Automatic Weights",
                   e_b["mean_l1"], "lower",
                   f"unweighted vertices: ours {int((ours.sum(1) == 0).sum())}, Blender "
                   f"{int((theirs.sum(1) == 0).sum())} of {len(v)}" + (f"; Blender: {error}" if error else ""))


class _quiet:
    """Blender prints its bone-heat warning straight to fd 1."""
    def __enter__(self):
        import os
        import sys
        sys.stdout.flush()
        self.saved = os.dup(1)
        os.dup2(2, 1)

    def __exit__(self, *exc):
        import os
        os.dup2(self.saved, 1)
        os.close(self.saved)


def helper_geometry(report) -> None:
    """MakeHuman's whole base.obj (19,158 vertices: the body plus tights, eyes, teeth and 125
    joint-marker cubes, 154 islands, open boundaries) on the ground-truth skeleton, scored against
    the ground-truth weights of all its vertices."""
    import json
    import bpy
    from kinect_mocap.blender import rig_io
    from kinect_mocap.rig import accuracy, attach

    gt = accuracy.load_makehuman(MAKEHUMAN)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    with _quiet():
        bpy.ops.wm.obj_import(filepath=str(MAKEHUMAN / "base.obj"))
    obj = bpy.context.selected_objects[0]
    arm = _truth_armature(bpy, gt, obj)
    v, tris = rig_io.mesh_arrays(obj)
    names, heads, tails = rig_io.deform_bones(arm)
    ours_s, ours = _best(lambda: attach.attach(v, tris, heads, tails, names), repeats=1)
    with _quiet():
        theirs, blender_s, error = rig_io.blender_auto_weights(obj, arm, names)
    data = json.loads((MAKEHUMAN / "rigs" / "weights.game_engine.json").read_text())["weights"]
    truth = np.zeros((len(v), len(names)))
    for j, name in enumerate(names):
        for vertex, weight in data.get(name, []):
            truth[int(vertex), j] += weight
    e_o = accuracy.weight_errors(ours.dense(), truth)
    e_b = accuracy.weight_errors(theirs, truth)
    st = ours.stats
    report.add("robustness, whole base.obj with helper geometry: mean L1", e_o["mean_l1"], "",
               "Blender Automatic Weights", e_b["mean_l1"], "lower",
               f"{len(v)} vertices, {st['islands']} islands ({st['islands_without_visible_bone']} "
               f"weighted by distance), {st['boundary_edges']} boundary edges; unweighted: ours "
               f"{e_o['unweighted_vertices']}, Blender {e_b['unweighted_vertices']}"
               + (f"; Blender: {error}" if error else ""))
    report.add("robustness, whole base.obj: attachment time", ours_s, "s", "Blender Automatic Weights",
               blender_s, "lower", "Blender's time is to its failure" if error else "")
    # its eyes, teeth, tongue and marker cubes are separate small pieces: the default rule for them
    # against heat diffusion on each piece's own surface (bench_pieces measures the choice)
    heat = accuracy.weight_errors(attach.attach(v, tris, heads, tails, names, small_pieces="heat").dense(), truth)
    report.add(f"whole base.obj: small pieces {attach.DEFAULT_SMALL_PIECES} (mean L1)", e_o["mean_l1"], "",
               "heat on each piece's own surface", heat["mean_l1"], "lower",
               f"{st.get('small_piece_vertices', 0)} vertices in small pieces; dominant bone "
               f"{100 * e_o['dominant_agreement']:.1f}% vs {100 * heat['dominant_agreement']:.1f}%")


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
    for levels, simplify in ((1, None), (2, None), (2, 60_000)):
        obj, arm = _scene_with_truth(bpy, gt)
        _subdivided(bpy, obj, levels)
        v, tris = rig_io.mesh_arrays(obj)
        names, heads, tails = rig_io.deform_bones(arm)
        t0 = time.perf_counter()
        w = attach.attach(v, tris, heads, tails, names, simplify_to=simplify)
        ours_s = time.perf_counter() - t0
        peak = None
        if len(v) < 100_000 or simplify:
            # memory in a second run: tracing slows numpy several-fold, so it is not timed
            tracemalloc.start()
            attach.attach(v, tris, heads, tails, names, simplify_to=simplify)
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
        _, blender_s, error = rig_io.blender_auto_weights(obj, arm, names)
        how = f"on a {w.stats['simplified_to']}-vertex copy" if simplify else "full mesh"
        label = f"attachment {len(v) // 1000}k vertices" + (" (simplified copy)" if simplify else "")
        report.add(label, ours_s, "s", "Blender Automatic Weights",
                   blender_s, "lower", f"{how}; every vertex weighted: "
                   f"{bool((w.matrix.getnnz(axis=1) > 0).all())}" + (f"; Blender: {error}" if error else ""))
        if peak is not None:
            report.add(label + " peak memory", peak / 2**20, "MiB",
                       better="lower", note="tracemalloc peak (numpy/scipy allocations)")


def full_rig(report) -> None:
    """Auto-Rig end to end (embedding + attachment, as the operator runs it) on the MakeHuman body
    and on Pinocchio's demo character, then Blender's Automatic Weights on the embedded skeleton."""
    import bpy
    from kinect_mocap.blender import ops_rig
    from kinect_mocap.rig import accuracy
    why = ops_rig.embedding_available()
    if why:
        report.skip("auto-rig", why)
        return
    gt = accuracy.load_makehuman(MAKEHUMAN)
    for label, path in (("MakeHuman", MAKEHUMAN / "derived" / "base_body_only.obj"),
                        ("Pinocchio test.obj", PINOCCHIO)):
        if not path.exists():
            report.skip(f"auto-rig {label}", f"{path} not available")
            continue
        bpy.ops.wm.read_factory_settings(use_empty=True)
        with _quiet():
            bpy.ops.wm.obj_import(filepath=str(path))
        obj = bpy.context.selected_objects[0]
        try:
            arm, result = ops_rig.auto_rig(bpy.context, [obj])
        except ops_rig.RigError as exc:
            report.skip(f"auto-rig {label}", str(exc))
            continue
        w = result.weights[obj.name]
        stats = result.embedding_stats
        stage = {k: v for k, v in stats.items() if k.endswith("_s") and isinstance(v, float)}
        note = f"{len(obj.data.vertices)} vertices; " + ", ".join(f"{k[:-2]} {v:.2f} s" for k, v in stage.items())
        report.add(f"auto-rig {label}: embedding", result.timings["embedding"], "s", better="lower", note=note)
        report.add(f"auto-rig {label}: attachment", w.stats["seconds"], "s", better="lower",
                   note=f"18 capture bones; vertices without weight: {int((w.matrix.getnnz(axis=1) == 0).sum())}")
        with _quiet():
            figures = ops_rig.compare_with_blender(bpy.context, obj, arm, ours=w)
        report.add(f"auto-rig {label}: attachment vs Blender", figures["ours_seconds"], "s",
                   "Blender Automatic Weights", figures["blender_seconds"], "lower",
                   f"same embedded skeleton; mean difference {figures['mean_difference']:.3f}, same "
                   f"dominant bone {100 * figures['dominant_agreement']:.1f}%, Blender unweighted "
                   f"{figures['blender_unweighted']}")
        if label == "MakeHuman":
            m = np.array(obj.matrix_world)
            truth = accuracy.capture_joints_from_truth(gt) @ m[:3, :3].T + m[:3, 3]
            err = accuracy.joint_errors(result.joints, truth, gt.height)
            worst = max(err["per_joint_percent"], key=err["per_joint_percent"].get)
            report.add("joint placement error mean (MakeHuman)", err["mean_percent"], "% height",
                       better="lower", note="vs the game_engine rig's joints (accuracy.GAME_ENGINE_JOINTS)")
            report.add("joint placement error max (MakeHuman)", err["max_percent"], "% height",
                       better="lower", note=f"worst {worst}")


def run(report) -> None:
    if not MAKEHUMAN.exists():
        report.skip("rigging", f"{MAKEHUMAN} not available")
        return
    makehuman_attachment(report)
    robustness(report)
    helper_geometry(report)
    large_meshes(report)
    full_rig(report)


if __name__ == "__main__":
    import sys
    sys.path.insert(0, str(REPO))
    from bench import Report
    r = Report(module="bench_rig")
    run(r)
    for row in r.rows:
        print(row.name, row.value, row.unit, row.baseline_value, row.ratio, row.note)

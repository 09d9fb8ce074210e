"""Rigging in real Blender: the operators end to end, their failure paths, the `rig` command, and
ours against Blender's Automatic Weights on the MakeHuman ground truth."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from blender_test_scenes.capsule_figure import capsule_figure, write_obj
from conftest import REPO

pytestmark = pytest.mark.blender


def _register(bpy):
    from kinect_mocap.blender import ops_rig
    for cls in ops_rig.CLASSES:
        if not hasattr(bpy.types, cls.__name__):
            bpy.utils.register_class(cls)
    return ops_rig


def _figure_object(bpy, name="figure", scale=1.0):
    v, quads, joints_xyz = capsule_figure()
    me = bpy.data.meshes.new(name)
    me.from_pydata((v * scale).tolist(), [], quads.tolist())
    me.update()
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    return obj, joints_xyz * scale


def _capture_armature(bpy, joints_xyz):
    from kinect_mocap.blender import armature, rig_io
    return armature.build_armature(rig_io.capture_fit(joints_xyz), name="Rig")


def _activate(bpy, obj):
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj


def _evaluated_positions(bpy, obj):
    deps = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(deps)
    me = ev.to_mesh()
    co = np.array([v.co[:] for v in me.vertices])
    ev.to_mesh_clear()
    m = np.array(obj.matrix_world)
    return co @ m[:3, :3].T + m[:3, 3]


@pytest.fixture
def rigged_figure(blender):
    bpy = blender
    ops_rig = _register(bpy)
    obj, joints_xyz = _figure_object(bpy)
    arm = _capture_armature(bpy, joints_xyz)
    ops_rig.rig_io.bind(obj, arm)
    _activate(bpy, obj)
    return bpy, obj, arm


def test_replace_weights_operator_skins_the_figure(rigged_figure):
    bpy, obj, arm = rigged_figure
    from kinect_mocap.blender import rig_io
    from kinect_mocap.core import joints
    assert bpy.ops.kinect_mocap.replace_weights() == {'FINISHED'}
    names = [b.name for b in joints.BONES]
    assert sorted(g.name for g in obj.vertex_groups) == sorted(names)
    w = rig_io.read_weights(obj, names)
    assert np.allclose(w.sum(1), 1, atol=1e-5) and (w.max(1) > 0).all()
    mods = [m for m in obj.modifiers if m.type == 'ARMATURE']
    assert len(mods) == 1 and mods[0].object == arm and obj.parent == arm
    assert obj["kinect_mocap_rig_vertices"] == len(obj.data.vertices)

    rest = _evaluated_positions(bpy, obj)
    pb = arm.pose.bones["LEFT_ELBOW"]
    pb.rotation_mode = 'XYZ'
    pb.rotation_euler = (0.0, 0.0, 1.2)
    bpy.context.view_layer.update()
    posed = _evaluated_positions(bpy, obj)
    moved = np.linalg.norm(posed - rest, axis=1)
    v = rest
    forearm = v[:, 0] > 0.6
    torso = (np.abs(v[:, 0]) < 0.1) & (v[:, 2] > 1.0) & (v[:, 2] < 1.3)
    assert moved[forearm].min() > 0.05
    assert moved[torso].max() < 1e-4
    # the mesh does not tear: neighbouring vertices stay neighbours
    e = np.array([ed.vertices[:] for ed in obj.data.edges])
    rest_len = np.linalg.norm(rest[e[:, 0]] - rest[e[:, 1]], axis=1)
    posed_len = np.linalg.norm(posed[e[:, 0]] - posed[e[:, 1]], axis=1)
    assert (posed_len < 3 * rest_len + 1e-3).all()


def test_figure_driven_by_a_real_take_does_not_tear(rigged_figure):
    """A real Kinect recording through the foundation pipeline, retargeted onto the skinned figure's
    own rest pose: every vertex follows a bone and no edge stretches beyond what the pose explains."""
    bpy, obj, arm = rigged_figure
    from conftest import shared_path
    from kinect_mocap.blender import apply, rig_io
    from kinect_mocap.core import joints, pipeline
    assert bpy.ops.kinect_mocap.replace_weights() == {'FINISHED'}
    processed = pipeline.process_track(pipeline.load_input(
        shared_path("kinect", "msrc12", "P2_2_1_p05.csv")))       # G1: lift outstretched arms
    fit = rig_io.capture_fit(capsule_figure()[2])
    motion = pipeline.retarget_motion(processed.fit, processed.motion, fit.rest_heads, fit.rest_frames)
    names = [b.name for b in joints.BONES]
    w = rig_io.read_weights(obj, names)
    assert (w.sum(1) > 0.999).all()
    rest = _evaluated_positions(bpy, obj)
    e = np.array([ed.vertices[:] for ed in obj.data.edges])
    rest_len = np.linalg.norm(rest[e[:, 0]] - rest[e[:, 1]], axis=1)
    worst_stretch, moved = 0.0, 0.0
    for frame in range(0, len(motion.local_quats), 40):
        apply.apply_frame(arm, motion.local_quats[frame], motion.root_location[frame], motion.bone_names)
        bpy.context.view_layer.update()
        posed = _evaluated_positions(bpy, obj)
        assert np.isfinite(posed).all()
        posed_len = np.linalg.norm(posed[e[:, 0]] - posed[e[:, 1]], axis=1)
        worst_stretch = max(worst_stretch, float((posed_len / np.maximum(rest_len, 1e-9)).max()))
        moved = max(moved, float(np.linalg.norm(posed - rest, axis=1).max()))
    print(f"moved {moved:.3f} m, worst edge stretch {worst_stretch:.2f}x")
    assert moved > 0.2                 # the arms really went up
    assert worst_stretch < 3.0         # linear blend skinning folds at joints, it does not tear


def test_failure_leaves_existing_weights_untouched(blender):
    bpy = blender
    ops_rig = _register(bpy)
    _, joints_xyz = capsule_figure()[0], capsule_figure()[2]
    arm = _capture_armature(bpy, joints_xyz)
    me = bpy.data.meshes.new("sheet")
    me.from_pydata([(-1, 0, 1), (1, 0, 1), (1, 0, 2), (-1, 0, 2)], [], [(0, 1, 2, 3)])
    obj = bpy.data.objects.new("sheet", me)
    bpy.context.scene.collection.objects.link(obj)
    group = obj.vertex_groups.new(name="TORSO")
    group.add([0, 1, 2, 3], 0.25, 'REPLACE')
    ops_rig.rig_io.bind(obj, arm)
    _activate(bpy, obj)
    with pytest.raises(RuntimeError, match="sheet.*no interior"):
        bpy.ops.kinect_mocap.replace_weights()
    assert [g.name for g in obj.vertex_groups] == ["TORSO"]
    assert [round(g.weight, 3) for v in obj.data.vertices for g in v.groups] == [0.25] * 4


def test_compare_with_blender_shows_the_difference(rigged_figure):
    bpy, obj, arm = rigged_figure
    from kinect_mocap.blender import rig_io
    n_objects = len(bpy.data.objects)
    assert bpy.ops.kinect_mocap.compare_weights() == {'FINISHED'}
    assert len(bpy.data.objects) == n_objects          # Blender's copy is gone
    p = rig_io.COMPARE_PREFIX
    assert obj[p + "blender_unweighted"] == 0 and obj[p + "blender_error"] == ""
    assert 0 <= obj[p + "mean_difference"] < 0.2 and obj[p + "dominant_agreement"] > 0.9
    attr = obj.data.color_attributes[rig_io.DIFF_ATTRIBUTE]
    assert attr.domain == 'POINT' and len(attr.data) == len(obj.data.vertices)
    assert rig_io.DIFF_GROUP in obj.vertex_groups
    # the comparison does not write bone groups
    assert not any(g.name in ("TORSO", "HEAD") for g in obj.vertex_groups)


def test_tiny_character_weighted_where_blender_gives_up(blender):
    bpy = blender
    ops_rig = _register(bpy)
    obj, joints_xyz = _figure_object(bpy, scale=0.2)     # 37 cm tall
    arm = _capture_armature(bpy, joints_xyz)
    ops_rig.rig_io.bind(obj, arm)
    _activate(bpy, obj)
    figures = ops_rig.compare_with_blender(bpy.context, obj, arm)
    assert figures["ours_unweighted"] == 0
    # recorded, not asserted: Blender's outcome is its own (5.0.1 fails below ~0.9 units)
    print("Blender at 0.37 m:", figures["blender_unweighted"], "unweighted;", figures["blender_error"])


def test_auto_rig_refuses_a_sheet_and_writes_nothing(blender):
    bpy = blender
    _register(bpy)
    me = bpy.data.meshes.new("sheet")
    me.from_pydata([(-1, 0, 0), (1, 0, 0), (1, 0, 2), (-1, 0, 2)], [], [(0, 1, 2, 3)])
    obj = bpy.data.objects.new("sheet", me)
    bpy.context.scene.collection.objects.link(obj)
    obj.vertex_groups.new(name="mine").add([0, 1, 2, 3], 0.5, 'REPLACE')
    _activate(bpy, obj)
    n_objects = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match="sheet.*no interior"):
        bpy.ops.kinect_mocap.auto_rig()
    assert len(bpy.data.objects) == n_objects and len(bpy.data.armatures) == 0
    assert [g.name for g in obj.vertex_groups] == ["mine"] and not obj.modifiers


@pytest.mark.slow
def test_auto_rig_operator_rigs_the_figure(blender):
    bpy = blender
    ops_rig = _register(bpy)
    if ops_rig.embedding_available():
        pytest.skip(ops_rig.embedding_available())
    v, quads, truth = capsule_figure(arm_drop_deg=60)
    me = bpy.data.meshes.new("figure")
    me.from_pydata(v.tolist(), [], quads.tolist())
    obj = bpy.data.objects.new("figure", me)
    bpy.context.scene.collection.objects.link(obj)
    _activate(bpy, obj)
    assert bpy.ops.kinect_mocap.auto_rig() == {'FINISHED'}
    arm = obj.parent
    assert arm is not None and arm.type == 'ARMATURE'
    from kinect_mocap.core import joints
    names = [b.name for b in joints.BONES]
    assert {b.name for b in arm.data.bones} == set(names)
    assert [m.object for m in obj.modifiers if m.type == 'ARMATURE'] == [arm]
    w = ops_rig.rig_io.read_weights(obj, names)
    assert np.allclose(w.sum(1), 1, atol=1e-5)
    # the left hand's vertices follow the left arm's bones
    hand = np.linalg.norm(v - truth[joints.L_HAND], axis=1) < 0.05
    arm_l = [names.index(n) for n in ("LEFT_SHOULDER", "LEFT_ELBOW", "LEFT_HAND")]
    assert w[hand][:, arm_l].sum(1).min() > 0.9


def test_draw_panel_draws(rigged_figure):
    bpy, obj, arm = rigged_figure
    from kinect_mocap.blender import ops_rig

    class Layout:                      # records what the panel asks for
        def __init__(self):
            self.calls = []

        def __getattr__(self, name):
            def call(*a, **k):
                self.calls.append((name, a, k))
                return self
            return call

    bpy.ops.kinect_mocap.compare_weights()
    layout = Layout()
    ops_rig.draw_panel(layout, bpy.context)
    texts = [k.get("text", "") for n, a, k in layout.calls if n == "label"]
    assert any("Compared with Blender" in t for t in texts)
    assert any(a and a[0] == "kinect_mocap.auto_rig" for n, a, k in layout.calls if n == "operator")


# --- the command line -------------------------------------------------------------------------
def _cli(*args):
    exe = Path(sys.executable).with_name("kinect-mocap")
    return subprocess.run([str(exe), "rig", *map(str, args)], capture_output=True, text=True,
                          timeout=300, cwd=REPO)


def test_cli_keeps_armature_and_reports(blender, tmp_path):
    bpy = blender
    ops_rig = _register(bpy)
    obj, joints_xyz = _figure_object(bpy)
    arm = _capture_armature(bpy, joints_xyz)
    ops_rig.rig_io.bind(obj, arm)
    src = tmp_path / "character.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src), copy=True)
    out, report = tmp_path / "rigged.blend", tmp_path / "report.json"
    run = _cli(src, "--out", out, "--keep-armature", "--compare", "--report", report)
    assert run.returncode == 0, run.stderr
    assert run.stdout.splitlines() == [f"blend: {out}", f"report: {report}"]
    assert "%" in run.stderr
    figures = json.loads(report.read_text())
    assert figures["armature"] == "Rig"
    assert figures["meshes"]["figure"]["vertices"] == len(obj.data.vertices)
    assert figures["compare"]["figure"]["blender_unweighted"] == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    rigged = bpy.data.objects["figure"]
    assert rigged.parent.name == "Rig" and len(rigged.vertex_groups) >= 18
    assert not list(tmp_path.glob(".*tmp*"))


def test_cli_reads_fbx_and_glb_characters(rigged_figure, tmp_path):
    bpy, obj, arm = rigged_figure
    import addon_utils
    assert bpy.ops.kinect_mocap.replace_weights() == {'FINISHED'}   # glTF exports a skin only if weighted
    for o in (obj, arm):
        o.select_set(True)
    addon_utils.enable("io_scene_fbx", default_set=False)
    addon_utils.enable("io_scene_gltf2", default_set=False)
    bpy.ops.export_scene.fbx(filepath=str(tmp_path / "figure.fbx"))
    bpy.ops.export_scene.gltf(filepath=str(tmp_path / "figure.glb"))
    for name in ("figure.fbx", "figure.glb"):
        out, report = tmp_path / (name + ".blend"), tmp_path / (name + ".json")
        run = _cli(tmp_path / name, "--out", out, "--keep-armature", "--report", report)
        assert run.returncode == 0, run.stderr
        figures = json.loads(report.read_text())
        (mesh_name, stats), = figures["meshes"].items()
        assert stats["vertices"] >= len(obj.data.vertices)    # glTF may split seams; weld joins them
        assert stats["welded_vertices"] == len(obj.data.vertices), name


def test_cli_bad_input_is_one_clear_line(tmp_path):
    bad = tmp_path / "broken.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nf 1 2 9\n")
    out = tmp_path / "out.blend"
    for args, expected in (
        ((tmp_path / "missing.obj", "--out", out), "no such file"),
        ((tmp_path / "out.txt", "--out", out), "no such file"),
        ((bad, "--out", tmp_path / "x.txt"), "ending in .blend"),
        ((bad, "--out", out, "--keep-armature"), "armature"),
    ):
        run = _cli(*args)
        assert run.returncode == 2, run.stderr
        assert expected in run.stderr and "Traceback" not in run.stderr
    assert not out.exists()


@pytest.mark.slow
def test_cli_auto_rigs_an_obj(tmp_path):
    from kinect_mocap.blender import ops_rig
    if ops_rig.embedding_available():
        pytest.skip(ops_rig.embedding_available())
    v, quads, _ = capsule_figure(arm_drop_deg=60)
    src = tmp_path / "figure.obj"
    write_obj(src, v, quads)
    out, report = tmp_path / "figure.blend", tmp_path / "figure.json"
    run = _cli(src, "--out", out, "--report", report, "--compare")
    assert run.returncode == 0, run.stderr
    figures = json.loads(report.read_text())
    assert len(figures["joints"]) == 15 and "embedding" in figures["timings"]
    assert figures["compare"]["figure"]["ours_unweighted"] == 0


# --- ground truth, ours and Blender's in the same run -------------------------------------------
@pytest.mark.slow
def test_makehuman_ours_closer_to_truth_than_blender(blender):
    bpy = blender
    from conftest import shared_path
    from kinect_mocap.blender import rig_io
    from kinect_mocap.rig import accuracy, attach
    root = shared_path("meshes", "makehuman_mpfb2")
    gt = accuracy.load_makehuman(root)
    bpy.ops.wm.obj_import(filepath=str(root / "derived" / "base_body_only.obj"))
    obj = bpy.context.selected_objects[0]
    arm = build_truth_armature(bpy, gt, np.array(obj.matrix_world))
    v, tris = rig_io.mesh_arrays(obj)
    names, bh, bt = rig_io.deform_bones(arm)        # the armature's order, deforming bones only
    ours = attach.attach(v, tris, bh, bt, names)
    theirs, blender_s, error = rig_io.blender_auto_weights(obj, arm, names)
    truth = gt.weights[:, [gt.bone_names.index(n) for n in names]]
    e_ours = accuracy.weight_errors(ours.dense(), truth)
    e_blender = accuracy.weight_errors(theirs, truth)
    print(f"ours {e_ours} in {ours.stats['seconds']:.2f} s; Blender {e_blender} in {blender_s:.2f} s")
    assert error is None
    assert e_ours["mean_l1"] < e_blender["mean_l1"]
    assert e_ours["dominant_agreement"] > e_blender["dominant_agreement"]
    assert e_ours["unweighted_vertices"] == 0


def build_truth_armature(bpy, gt, matrix_world):
    """The ground-truth skeleton as an armature in the imported mesh's world space; bones without
    ground-truth weight (Root) do not deform, so both methods weight the same bones."""
    from kinect_mocap.blender import rig_io
    m = np.asarray(matrix_world)
    return rig_io.armature_from_segments(
        "GroundTruth", gt.bone_names, gt.heads @ m[:3, :3].T + m[:3, 3], gt.tails @ m[:3, :3].T + m[:3, 3],
        gt.parents, gt.deforming())


@pytest.mark.slow
def test_makehuman_scaled_flipped_or_with_a_prop_keeps_our_weights(blender):
    """Issue 4's failure cases of Blender's bone heat, measured in the same run: ours is unchanged
    (scale, units, normal orientation, loose islands) and at least as close to the truth."""
    import bmesh
    from mathutils import Matrix
    bpy = blender
    from conftest import shared_path
    from kinect_mocap.blender import rig_io
    from kinect_mocap.rig import accuracy, attach
    root = shared_path("meshes", "makehuman_mpfb2")
    gt = accuracy.load_makehuman(root)

    def scaled(obj, arm):
        obj.scale = arm.scale = (0.05, 0.05, 0.05)

    def flipped(obj, arm):
        obj.data.flip_normals()

    def prop(obj, arm):
        bm = bmesh.new()
        bm.from_mesh(obj.data)
        bmesh.ops.create_cube(bm, size=1.0, matrix=Matrix.Translation((6.0, 0.0, 0.0)))
        bm.to_mesh(obj.data)
        bm.free()

    reference = None
    for change in (None, scaled, flipped, prop):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        bpy.ops.wm.obj_import(filepath=str(root / "derived" / "base_body_only.obj"))
        obj = bpy.context.selected_objects[0]
        arm = build_truth_armature(bpy, gt, np.array(obj.matrix_world))
        if change is not None:
            change(obj, arm)
        bpy.context.view_layer.update()
        v, tris = rig_io.mesh_arrays(obj)
        names, heads, tails = rig_io.deform_bones(arm)
        ours = attach.attach(v, tris, heads, tails, names).dense()
        assert (ours.sum(1) > 0).all()
        body = ours[:accuracy.BODY_VERTICES]
        if reference is None:
            reference = body
        else:
            # float32 mesh data: a grazing segment may flip, so compare in bulk, not per entry
            assert np.abs(body - reference).sum(1).mean() < 1e-3, change.__name__
            assert (body.argmax(1) == reference.argmax(1)).mean() > 0.999, change.__name__
        theirs, _, error = rig_io.blender_auto_weights(obj, arm, names)
        truth = gt.weights[:, [gt.bone_names.index(n) for n in names]]
        e_ours = accuracy.weight_errors(body, truth)
        e_blender = accuracy.weight_errors(theirs[:accuracy.BODY_VERTICES], truth)
        print(getattr(change, "__name__", "plain"), e_ours["mean_l1"], e_blender["mean_l1"],
              int((theirs.sum(1) == 0).sum()), error)
        assert e_ours["mean_l1"] <= e_blender["mean_l1"] + 1e-9


@pytest.mark.slow
def test_whole_makehuman_base_obj_with_helper_islands_is_weighted(blender):
    """base.obj as shipped: the body plus helper geometry (125 marker cubes, eyes, tights...),
    154 islands, open boundaries. Every vertex gets weights; the body keeps its accuracy."""
    bpy = blender
    from conftest import shared_path
    from kinect_mocap.blender import rig_io
    from kinect_mocap.rig import accuracy, attach
    root = shared_path("meshes", "makehuman_mpfb2")
    gt = accuracy.load_makehuman(root)
    bpy.ops.wm.obj_import(filepath=str(root / "base.obj"))
    obj = bpy.context.selected_objects[0]
    arm = build_truth_armature(bpy, gt, np.array(obj.matrix_world))
    v, tris = rig_io.mesh_arrays(obj)
    names, heads, tails = rig_io.deform_bones(arm)
    w = attach.attach(v, tris, heads, tails, names)
    assert w.stats["islands"] > 100 and w.stats["boundary_edges"] > 0
    d = w.dense()
    assert (d.sum(1) > 0.999).all()
    truth = gt.weights[:, [gt.bone_names.index(n) for n in names]]
    body = accuracy.weight_errors(d[:accuracy.BODY_VERTICES], truth)
    assert body["mean_l1"] < 0.5 and body["dominant_agreement"] > 0.8


@pytest.mark.slow
def test_pinocchio_demo_character_auto_rigs(blender):
    """Pinocchio's own test.obj through Auto-Rig: every vertex weighted, and the extremities follow
    the bones they should (hands, head, feet)."""
    bpy = blender
    ops_rig = _register(bpy)
    if ops_rig.embedding_available():
        pytest.skip(ops_rig.embedding_available())
    from conftest import shared_path
    from kinect_mocap.core import joints
    bpy.ops.wm.obj_import(filepath=str(shared_path("meshes", "pinocchio", "test.obj")))
    obj = bpy.context.selected_objects[0]
    _activate(bpy, obj)
    assert bpy.ops.kinect_mocap.auto_rig() == {'FINISHED'}
    names = [b.name for b in joints.BONES]
    w = ops_rig.rig_io.read_weights(obj, names)
    assert (w.sum(1) > 0.999).all()
    v, _ = ops_rig.rig_io.mesh_arrays(obj)
    dom = np.array(names)[w.argmax(1)]
    span = np.ptp(v, 0)
    left = v[:, 0] > v[:, 0].max() - 0.1 * span[0]        # Blender axes: the character's left is +X
    right = v[:, 0] < v[:, 0].min() + 0.1 * span[0]
    top = v[:, 2] > v[:, 2].max() - 0.07 * span[2]
    bottom = v[:, 2] < v[:, 2].min() + 0.05 * span[2]
    assert np.isin(dom[left], ["LEFT_HAND", "LEFT_ELBOW"]).mean() > 0.8
    assert np.isin(dom[right], ["RIGHT_HAND", "RIGHT_ELBOW"]).mean() > 0.8
    assert (dom[top] == "HEAD").mean() > 0.9
    assert np.isin(dom[bottom], ["LEFT_FOOT", "RIGHT_FOOT", "LEFT_KNEE", "RIGHT_KNEE"]).mean() > 0.9


def test_background_worker_reports_progress_and_cancels(blender):
    """The modal operators' worker thread: progress comes through, Esc (cancelled) stops the solve
    with Cancelled and nothing is returned to write."""
    import time as _time
    from kinect_mocap.blender.ops_rig import _Worker
    from kinect_mocap.rig import attach
    v, quads, joints_xyz = capsule_figure()
    names, heads, tails = attach.capture_bones(joints_xyz)
    seen = []

    def compute(progress, cancel):
        def spy(f, m):
            seen.append(m)
            progress(f, m)
        return attach.attach(v, quads, heads, tails, names, progress=spy, cancel=cancel)

    done = _Worker(compute)
    done.thread.join(60)
    assert done.done and done.error is None and done.result.matrix.shape == (len(v), 18)
    assert done.fraction == 1.0 and "skin attached" in seen

    stopped = _Worker(lambda progress, cancel: (_time.sleep(0.2), compute(progress, cancel))[1])
    stopped.cancelled = True
    stopped.thread.join(60)
    assert isinstance(stopped.error, attach.Cancelled) and stopped.result is None


def test_write_refuses_a_mesh_edited_during_the_solve(rigged_figure):
    bpy, obj, arm = rigged_figure
    from kinect_mocap.blender import ops_rig
    names, heads, tails = ops_rig.rig_io.deform_bones(arm)
    result = ops_rig.Result()
    ops_rig.compute_weights([ops_rig.read_mesh(obj)], names, heads, tails, ops_rig.Settings(),
                            lambda f, m: None, None, result)
    obj.vertex_groups.new(name="TORSO").add([0, 1], 0.5, 'REPLACE')
    obj.data.vertices.add(1)                     # the user edits the mesh meanwhile
    with pytest.raises(ops_rig.RigError, match="changed while"):
        ops_rig.write_all(result.weights, arm)
    assert [g.name for g in obj.vertex_groups] == ["TORSO"]
    assert not any(g.name.startswith(ops_rig.rig_io.STAGING_PREFIX) for g in obj.vertex_groups)

"""Characters as people have them: many pieces, open surfaces, inner faces, any axes and scale, A-pose,
cartoon proportions; and non-bipeds refused with one line. Meshes built here (blender_test_scenes/)."""
from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from blender_test_scenes import multipiece as M
from kinect_mocap.core import joints as J
from kinect_mocap.rig import attach
from kinect_mocap.rig.pipeline import NotBipedError, RigError, embed_skeleton
from kinect_mocap.rig.skeleton import SKELETON
from kinect_mocap.rig.volume import voxelize

from conftest import SHARED_DATA, shared_path

REPO = Path(__file__).resolve().parents[1]


def _embed(v, f, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("error")          # no numpy warnings on any of these
        return embed_skeleton(v, f, up_axis="auto", forward="auto", **kw)


def _check_biped(res, truth, v, up=2, left=0, mean_limit=0.07):
    """Joints near the truth, on the right sides, hips symmetric, head upright."""
    p = res.joint_positions
    height = np.ptp(v[:, up])
    err = np.linalg.norm(p - truth, axis=1) / height
    assert err.mean() < mean_limit, dict(zip(J.JOINTS, err.round(3)))
    assert p[J.L_HAND, left] > p[J.L_SHOULDER, left] > p[J.R_SHOULDER, left] > p[J.R_HAND, left]
    assert p[J.L_FOOT, left] > p[J.R_FOOT, left]
    assert p[J.HEAD, up] > p[J.NECK, up] > p[J.TORSO, up] > res.pelvis[up] > p[J.L_KNEE, up] > p[J.L_FOOT, up]
    mid = 0.5 * (p[J.L_HIP] + p[J.R_HIP])
    assert abs(mid[left] - p[J.NECK, left]) < 0.01 * height             # hips about the mid-plane
    assert abs(abs(p[J.L_HIP, left] - mid[left]) - abs(p[J.R_HIP, left] - mid[left])) < 1e-6 * height
    top = res.skeleton_joints[SKELETON.index("HEAD_TOP")]
    head = p[J.HEAD]
    along = (top - head)[up]
    assert along > 0 and np.linalg.norm(np.delete(top - head, up)) < 1e-6 * height   # upright
    return err


@pytest.mark.parametrize("build", [M.with_eyes, M.with_jacket, M.with_open_neck, M.with_inner_faces],
                         ids=["eyes", "jacket", "open_neck", "inner_faces"])
def test_many_pieces_rig_as_one_body(build):
    v, f, truth, pieces = build()
    res = _embed(v, f)
    _check_biped(res, truth, v)
    d = res.diagnostics
    assert d["pieces"] == len(pieces) and d["assessment_pieces"] == len(pieces)
    assert f"{len(pieces)} piece(s) joined" in d["assessment_summary"]
    assert d["assessment_runner_up_penalty"] > d["assessment_penalty"]
    assert d["assessment_symmetry_error"] < 0.03
    # the weights go to the original pieces: every vertex of every piece weighted
    names, heads, tails = res.bone_names, res.bone_heads, res.bone_tails
    w = attach.attach(v, f, heads, tails, names)
    dense = w.dense()
    assert np.allclose(dense.sum(1), 1, atol=1e-4)
    if build is M.with_eyes:
        for lo, hi in pieces[1:]:                           # the eyes follow the head
            dom = np.bincount(dense[lo:hi].argmax(1), minlength=len(names))
            assert names[dom.argmax()] in ("HEAD", "NECK"), names[dom.argmax()]


def test_open_neck_and_inner_faces_leave_the_trunk_solid():
    for build in (M.with_open_neck, M.with_inner_faces):
        v, f, truth, _ = build()
        field = voxelize(v, f)
        for joint in (J.TORSO, J.NECK, J.L_HIP):
            unit = field.normalization.to_unit(truth[joint][None])
            assert field.evaluate(unit)[0] < -field.h, (build.__name__, J.JOINTS[joint])
        # and the volume is as big as the closed figure's
        closed = voxelize(*M.body()[:2])
        assert abs(field.inside.sum() / closed.inside.sum() - 1) < 0.1


@pytest.mark.parametrize("up,forward,scale", [("+Y", "+Z", 100.0), ("+Z", "+X", 0.01), ("-Y", "-X", 1.0),
                                              ("+Y", "-Z", 3.0)])
def test_scaled_and_rotated_imports(up, forward, scale):
    v, f, truth = M.body()
    rv, rt = M.rotated(v, up, forward, scale), M.rotated(truth, up, forward, scale)
    res = _embed(rv, f)
    o = res.diagnostics["orientation"]
    assert (o["up"], o["forward"]) == (up, forward)
    # back in Blender axes the embedding is the figure's
    back = np.linalg.lstsq(M.rotated(np.eye(3), up, forward, scale), np.eye(3), rcond=None)[0]
    p = res.joint_positions @ back
    err = np.linalg.norm(p - truth, axis=1) / np.ptp(v[:, 2])
    assert err.mean() < 0.07, err


def test_a_pose_variant():
    v, f, truth = M.body(arm_drop_deg=45)
    res = _embed(v, f)
    _check_biped(res, truth, v)
    assert res.joint_positions[J.L_HAND, 2] < res.joint_positions[J.L_SHOULDER, 2] - 0.1


@pytest.mark.parametrize("build", [M.tetrahedron, M.open_cube], ids=["tetrahedron", "open_cube"])
def test_non_bipeds_are_refused_with_one_line(build):
    v, f = build()
    with pytest.raises(NotBipedError) as info:
        _embed(v, f)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("not a biped") and "nothing was rigged" in msg


@pytest.mark.blender   # bakes / rigs in Blender through the console script
def test_cli_refuses_a_tetrahedron_with_exit_2(tmp_path):
    v, f = M.tetrahedron()
    src = tmp_path / "tetra.obj"
    src.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in v) + "".join(f"f {a+1} {b+1} {c+1}\n" for a, b, c in f))
    out = tmp_path / "out.blend"
    exe = Path(sys.executable).with_name("kinect-mocap")
    run = subprocess.run([str(exe), "rig", str(src), "--out", str(out), "-q"], capture_output=True,
                         text=True, timeout=300, cwd=REPO)
    assert run.returncode == 2
    # (Blender's OBJ importer prints its own timing line; ours is the one error line)
    lines = [ln for ln in run.stderr.splitlines() if ln.startswith("kinect-mocap rig")]
    assert len(lines) == 1 and "not a biped" in lines[0] and "tetra.obj" in lines[0], run.stderr
    assert not out.exists()


# ---------------------------------------------------------------------------- the caricature DEV set
@pytest.fixture(scope="module")
def makehuman_base():
    shared_path("meshes", "makehuman_mpfb2", "derived", "base_body_only.obj")
    from blender_test_scenes.caricatures import load_base
    return load_base(SHARED_DATA)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["mouse", "chibi", "bunny", "fox", "stout"])
def test_caricatures_find_their_limbs(makehuman_base, name):
    from blender_test_scenes.caricatures import HELD_OUT, TUNE, caricature
    c = next(x for x in TUNE + HELD_OUT if x.name == name)
    v, f, truth = caricature(*makehuman_base, c)
    res = _embed(v, f)
    err = _check_biped(res, truth, v, up=1, left=0, mean_limit=0.09)
    # the hands at the ends of the arms, not in ears or tail
    for j in (J.L_HAND, J.R_HAND, J.L_FOOT, J.R_FOOT):
        assert err[j] < 0.15, (J.JOINTS[j], err[j])
    assert res.diagnostics["pieces"] == 1 + 2 * (c.ears > 0) + (c.tail > 0)


@pytest.mark.slow
def test_pinocchio_test_obj_rigs_with_symmetric_hips_and_an_upright_head():
    from bench.bench_embed import load_obj
    v, f = load_obj(shared_path("meshes", "pinocchio", "test.obj"))     # Y up, facing +Z
    res = _embed(v, f)
    p = res.joint_positions
    height = np.ptp(v[:, 1])
    assert res.diagnostics["orientation"]["up"] == "+Y"
    mid = 0.5 * (p[J.L_HIP, 0] + p[J.R_HIP, 0])
    assert abs(p[J.NECK, 0] - mid) < 0.01 * height and abs(p[J.HEAD, 0] - mid) < 0.01 * height
    assert abs(p[J.L_HIP, 1] - p[J.R_HIP, 1]) < 1e-6 * height                # hips level
    top = res.skeleton_joints[SKELETON.index("HEAD_TOP")]
    assert top[1] > p[J.HEAD, 1] and np.allclose(top[[0, 2]], p[J.HEAD, [0, 2]])   # head upright
    for side, hand in ((1, J.L_HAND), (-1, J.R_HAND)):                      # hands out at the arm ends
        assert side * (p[hand, 0] - mid) > 0.2 * height
    assert p[J.HEAD, 1] > p[J.NECK, 1] > p[J.TORSO, 1] > res.pelvis[1] > p[J.L_KNEE, 1] > p[J.L_FOOT, 1]


def test_auto_rig_operator_joins_selected_pieces_and_reports(blender):
    """Body and eyes as two selected objects: one embedding over both, both weighted, the pieces and
    the penalty/runner-up in the stored summary, and the panel's embedding line."""
    bpy = blender
    from kinect_mocap.blender import ops_rig
    for cls in ops_rig.CLASSES:
        if not hasattr(bpy.types, cls.__name__):
            bpy.utils.register_class(cls)
    v, f, truth, pieces = M.with_eyes()
    (b0, b1), eyes = pieces[0], pieces[1:]
    objs = []
    for name, lo, hi in (("body", b0, b1), ("eyes", eyes[0][0], eyes[-1][1])):
        keep = np.all((f >= lo) & (f < hi), axis=1)
        me = bpy.data.meshes.new(name)
        me.from_pydata(v[lo:hi].tolist(), [], (f[keep] - lo).tolist())
        obj = bpy.data.objects.new(name, me)
        bpy.context.scene.collection.objects.link(obj)
        objs.append(obj)
    for o in objs:
        o.select_set(True)
    bpy.context.view_layer.objects.active = objs[0]
    assert bpy.ops.kinect_mocap.auto_rig() == {'FINISHED'}
    names = [b.name for b in J.BONES]
    for o in objs:
        w = ops_rig.rig_io.read_weights(o, names)
        assert np.allclose(w.sum(1), 1, atol=1e-4), o.name
    eye_w = ops_rig.rig_io.read_weights(objs[1], names)
    assert np.array(names)[np.bincount(eye_w.argmax(1)).argmax()] in ("HEAD", "NECK")
    for lo, hi in eyes:                         # each eye, an object's island, moves as one
        rows = eye_w[lo - eyes[0][0]:hi - eyes[0][0]]
        assert np.allclose(rows, rows[0], atol=1e-3)
    summary = objs[0][ops_rig.RIG_PREFIX + "embedding"]
    assert "3 piece(s) joined" in summary and "runner-up" in summary and "symmetry error" in summary
    arm = objs[0].parent
    p = np.array([arm.matrix_world @ arm.data.bones[n].head_local for n in ("LEFT_HIP", "RIGHT_HIP")])
    assert abs(p[0, 0] + p[1, 0]) < 0.02                                  # hips about the mid-plane

    class Layout:
        def __init__(self):
            self.calls = []

        def __getattr__(self, name):
            def call(*a, **k):
                self.calls.append((name, a, k))
                return self
            return call

    bpy.context.view_layer.objects.active = objs[0]
    layout = Layout()
    ops_rig.draw_panel(layout, bpy.context)
    labels = [(k.get("text", ""), k.get("icon")) for n, a, k in layout.calls if n == "label"]
    doubtful = bool(objs[0][ops_rig.RIG_PREFIX + "doubtful"])
    assert any(t.startswith("Embedding doubtful" if doubtful else "Embedding looks sound") and
               icon == ("ERROR" if doubtful else "CHECKMARK") for t, icon in labels), labels


def test_assessment_flags_a_near_tie_and_a_high_penalty():
    from kinect_mocap.rig.pipeline import assess
    clear = assess({"penalty": 0.8, "runner_up_penalty": 1.5, "pieces": 1, "joint_asymmetry": 0.01})
    assert not clear["doubtful"] and "DOUBTFUL" not in clear["summary"]
    tie = assess({"penalty": 3.5, "runner_up_penalty": 3.6, "pieces": 4, "joint_asymmetry": 0.01})
    assert tie["doubtful"] and "check the arms" in tie["doubts"] and "4 piece(s) joined" in tie["summary"]
    assert assess({"penalty": 9.0, "runner_up_penalty": 20.0})["doubtful"]


@pytest.mark.blender   # rigs in Blender through the console script
def test_cli_report_states_pieces_penalty_runner_up_and_symmetry(tmp_path):
    v, f, _, pieces = M.with_eyes()
    src = tmp_path / "eyes.obj"
    # Blender's OBJ importer takes Y up: written as (x, z, -y), it imports back to these Blender axes
    src.write_text("".join(f"v {x:.5f} {z:.5f} {-y:.5f}\n" for x, y, z in v)
                   + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f))
    out, report = tmp_path / "eyes.blend", tmp_path / "eyes.json"
    exe = Path(sys.executable).with_name("kinect-mocap")
    run = subprocess.run([str(exe), "rig", str(src), "--out", str(out), "--report", str(report)],
                         capture_output=True, text=True, timeout=300, cwd=REPO)
    assert run.returncode == 0, run.stderr
    e = json.loads(report.read_text())["embedding"]
    assert e["pieces"] == len(pieces) and e["runner_up_penalty"] > e["penalty"] > 0
    assert 0 <= e["symmetry_error"] < 0.05 and isinstance(e["doubtful"], bool)
    assert set(e["stage_seconds"]) == {"discretization", "embedding", "refinement"}
    assert "runner-up" in run.stderr and "piece(s) joined" in run.stderr

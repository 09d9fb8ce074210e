"""Retargeting in background Blender: every preset armature in a T-pose and an A-pose (random
rolls) baked from a take, a glTF export/re-import whose bones point along glTF's axes, a library
override, NLA tracks per take, the live path equal to the bake, the map editor's saved maps, and
`kinect-mocap bake --onto`. The measured check (truth -> take -> bake) runs on a DEV clip."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kinect_mocap.core import joints, retarget_map as rmap

import retarget_scenes as scenes
from conftest import REPO, shared_path

pytestmark = [pytest.mark.blender]
PRESETS = rmap.load_presets()
DEMO_TAKE = REPO / "addon" / "kinect_mocap" / "data" / "demo_take.kmt"
FRAMES = 90


@pytest.fixture(scope="module")
def processed():
    from kinect_mocap.core import pipeline
    track = pipeline.load_input(DEMO_TAKE)
    track = track.slice(0, min(len(track), FRAMES))
    # A regular 30 Hz clock, so scene frame k + 1 holds motion frame k (the demo take's own clock wobbles).
    track.time_s = np.arange(len(track)) / 30.0
    track.meta["nominal_fps"] = 30.0
    return pipeline.process_track(track)


def _armature(preset, pose, odd_axes=False, seed=0):
    from kinect_mocap.blender.retarget import build_rest_armature
    if "skeleton_file" in preset:
        shared_path("meshes", "makehuman_mpfb2", "rigs", preset["skeleton_file"])
    names, parents, heads, tails, rolls = scenes.preset_rest(preset, pose, seed=seed, odd_axes=odd_axes)
    return build_rest_armature(preset["key"], names, parents, heads, tails, rolls)


def _chord_errors(obj, rt, processed, frames):
    """Angle (deg) between each mapped target chord, read back from Blender's evaluated pose, and
    the capture armature's bone, per frame."""
    from kinect_mocap.blender.apply import sample_heads
    from kinect_mocap.core.solve import forward_kinematics
    mapped = rt.bone_map.mapped()
    pairs = [(c, n) for c, n in rmap.NEXT_BONE.items() if mapped.get(c) and mapped.get(n)]
    names = sorted({mapped[c] for c, n in pairs} | {mapped[n] for c, n in pairs})
    h = sample_heads(obj, names, frames)
    col = {n: i for i, n in enumerate(names)}
    _, _, cap = forward_kinematics(processed.fit, processed.motion.local_quats, processed.motion.root_location,
                                   return_world=True)
    cap = cap[np.asarray(frames) - 1]
    out = []
    for c, n in pairs:
        d_t = (h[:, col[mapped[n]]] - h[:, col[mapped[c]]]) @ rt.plan.facing.T
        d_c = cap[:, joints.BONE_INDEX[n]] - cap[:, joints.BONE_INDEX[c]]
        cos = (d_t * d_c).sum(-1) / np.linalg.norm(d_t, axis=-1) / np.linalg.norm(d_c, axis=-1)
        out.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.stack(out, axis=1)


@pytest.mark.parametrize("rig", sorted(PRESETS))
@pytest.mark.parametrize("pose", ["T", "A"])
def test_every_preset_armature_bakes_onto_its_chords(blender, processed, rig, pose):
    from kinect_mocap.blender.retarget import bake_onto
    obj = _armature(PRESETS[rig], pose, seed=len(rig))
    lengths = {b.name: b.length for b in obj.data.bones}
    action, rt = bake_onto(obj, processed, "demo")
    # Presets with the same names and map (CMU BVH and MPFB cmu_mb) are one map.
    assert rt.bone_map.source.startswith("preset: ")
    assert rt.bone_map.mapped() == {c: t for c, t in PRESETS[rig]["map"].items() if t}
    err = _chord_errors(obj, rt, processed, [1, 20, 45, 70])
    assert err.max() < 0.5, err.max(axis=0)
    assert {b.name: b.length for b in obj.data.bones} == lengths
    track = obj.animation_data.nla_tracks[-1]
    assert track.name == "Mocap: demo" and track.strips[0].action == action
    assert obj.animation_data.action is None
    # Root motion on the rig's topmost bone (the hips, or the root bone they hang under), nowhere else.
    from kinect_mocap.blender.bake import action_fcurves
    moved = {fc.data_path.split('"')[1] for fc in action_fcurves(action) if fc.data_path.endswith(".location")}
    top = obj.data.bones[rt.bone_map.bones["PELVIS"]]
    while top.parent is not None:
        top = top.parent
    assert moved == {top.name}


def test_rigify_def_bones_follow_the_fk_controls(blender, processed):
    from kinect_mocap.blender.apply import sample_heads
    from kinect_mocap.blender.retarget import bake_onto
    preset = PRESETS["Rigify"]
    obj = _armature(preset, "A")
    for deform, control in preset["follows"].items():
        c = obj.pose.bones[deform].constraints.new('COPY_TRANSFORMS')
        c.target, c.subtarget = obj, control
    bake_onto(obj, processed, "demo")
    pairs = list(preset["follows"].items())
    h = sample_heads(obj, [n for p in pairs for n in p], [30])
    assert np.allclose(h[0, 0::2], h[0, 1::2], atol=1e-5)
    rest = np.array([obj.data.bones[c].head_local for _, c in pairs])
    assert np.abs(h[0, 1::2] - rest).max() > 0.05  # the controls did move


def test_a_gltf_import_whose_bones_point_along_gltf_axes(blender, processed, tmp_path):
    import addon_utils
    from kinect_mocap.blender.retarget import bake_onto
    addon_utils.enable("io_scene_gltf2", default_set=False)
    from kinect_mocap.blender.retarget import build_rest_armature
    # Nodes with no rotation, as avatars exported from other tools have: every bone along glTF's +Y.
    names, parents, heads, _tails, _rolls = scenes.preset_rest(PRESETS["VRM 1.0 humanoid"], "A")
    obj = build_rest_armature("avatar", names, parents, heads, heads + np.array([0.0, 0.0, 0.08]))
    path = tmp_path / "character.glb"
    bpy = blender
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    assert 'FINISHED' in bpy.ops.export_scene.gltf(filepath=str(path), export_format='GLB', use_selection=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable("io_scene_gltf2", default_set=False)
    assert 'FINISHED' in bpy.ops.import_scene.gltf(filepath=str(path), bone_heuristic='BLENDER')
    arm = next(o for o in bpy.context.scene.objects if o.type == 'ARMATURE')
    # glTF's bones have no tails: the importer points them along their local axes, not at the child.
    arm_bone = arm.data.bones["leftUpperLeg"]
    child = arm.data.bones["leftLowerLeg"]
    along = np.array(arm_bone.tail_local - arm_bone.head_local)
    to_child = np.array(child.head_local - arm_bone.head_local)
    cos = along @ to_child / np.linalg.norm(along) / np.linalg.norm(to_child)
    assert cos < -0.9   # the thigh bone points up, away from its knee
    _action, rt = bake_onto(arm, processed, "demo")
    err = _chord_errors(arm, rt, processed, [1, 40, 80])
    assert err.max() < 0.5, err.max(axis=0)
    # A VRM is a GLB with its own extensions: read through the glTF importer under its own suffix.
    from kinect_mocap.blender.retarget import load_character
    vrm = tmp_path / "avatar.vrm"
    vrm.write_bytes(path.read_bytes())
    avatar = load_character(vrm)
    assert "leftUpperArm" in avatar.data.bones


def test_a_library_overridden_armature(blender, processed, tmp_path):
    from kinect_mocap.blender.retarget import bake_onto, editable
    bpy = blender
    obj = _armature(PRESETS["Mixamo"], "T")
    coll = bpy.data.collections.new("Character")
    bpy.context.scene.collection.children.link(coll)
    coll.objects.link(obj)
    bpy.context.scene.collection.objects.unlink(obj)
    lib = tmp_path / "character.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(lib), copy=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    with bpy.data.libraries.load(str(lib), link=True) as (src, dst):
        dst.collections = ["Character"]
    linked = bpy.data.collections["Character"]
    bpy.context.scene.collection.children.link(linked)
    linked_arm = linked.objects["mixamo"]
    assert linked_arm.library is not None
    target = editable(linked_arm)
    assert target.library is None and target.override_library is not None
    _action, rt = bake_onto(linked_arm, processed, "demo")
    err = _chord_errors(rt.obj, rt, processed, [10, 60])
    assert err.max() < 0.5


def test_bake_is_non_destructive_one_nla_track_per_take(blender, processed):
    from kinect_mocap.blender.retarget import bake_onto
    bpy = blender
    obj = _armature(PRESETS["Character Creator"], "A")
    obj.animation_data_create()
    own = bpy.data.actions.new("idle")
    obj.animation_data.action = own
    obj.keyframe_insert('location', frame=1)
    bake_onto(obj, processed, "take1")
    bake_onto(obj, processed, "take2")
    tracks = {t.name: t for t in obj.animation_data.nla_tracks}
    assert {"[Stash] idle", "Mocap: take1", "Mocap: take2"} <= set(tracks)
    assert tracks["Mocap: take1"].mute and not tracks["Mocap: take2"].mute and tracks["[Stash] idle"].mute
    assert own.name in bpy.data.actions


def test_live_path_poses_like_the_bake(blender, processed):
    from kinect_mocap.blender.retarget import Retargeter, bake_onto
    obj = _armature(PRESETS["Daz Genesis 8"], "A", seed=2)
    live = Retargeter(processed.fit, obj)
    frame = 33
    live.apply(processed.motion.local_quats[frame], processed.motion.root_location[frame])
    blender.context.view_layer.update()
    posed = {pb.name: np.array(pb.matrix) for pb in obj.pose.bones}
    bake_onto(obj, processed, "demo")
    blender.context.scene.frame_set(frame + 1)
    for pb in obj.pose.bones:
        assert np.allclose(np.array(pb.matrix), posed[pb.name], atol=1e-4), pb.name


def test_the_map_editor_saves_to_the_user_config_and_offers_it_again(blender, tmp_path, monkeypatch):
    from kinect_mocap.blender import registration, retarget, retarget_ui
    monkeypatch.setattr(retarget, "user_maps_folder", lambda create=True: tmp_path / "bone_maps")
    registration.register()
    try:
        bpy = blender
        names, parents, heads, tails, rolls = scenes.preset_rest(PRESETS["Biped"] if "Biped" in PRESETS
                                                                 else PRESETS["3ds Max Biped"], "T")
        renamed = {n: n.replace("Bip01 ", "Hero_") if n != "Bip01" else "Hero_COM" for n in names}
        obj = retarget.build_rest_armature("hero", [renamed[n] for n in names],
                                           [renamed.get(p, p) for p in parents], heads, tails, rolls)
        bpy.context.scene.kinect_mocap.armature = obj
        assert 'FINISHED' in bpy.ops.kinect_mocap.guess_map()
        r = bpy.context.scene.kinect_mocap_retarget
        items = {i.capture: i for i in r.items}
        assert items["LEFT_SHOULDER"].target == "Hero_L UpperArm"
        items["TORSO"].target = "Hero_Spine1"   # the user's own choice
        assert 'FINISHED' in bpy.ops.kinect_mocap.save_map()
        saved = list((tmp_path / "bone_maps").glob("*.json"))
        assert len(saved) == 1
        addon_dir = REPO / "addon" / "kinect_mocap"
        assert addon_dir not in saved[0].parents
        # Another armature with the same bone names gets the saved map.
        other = obj.copy()
        other.data = obj.data.copy()
        bpy.context.scene.collection.objects.link(other)
        assert retarget.map_for(other).bones["TORSO"] == "Hero_Spine1"
        items["LEFT_KNEE"].target = "Hero_L Foot"
        with pytest.raises(retarget.RetargetError, match="LEFT_KNEE"):
            retarget_ui.map_for_context(bpy.context, obj)
    finally:
        registration.unregister()


def _cli(*args, timeout=600):
    env = dict(os.environ, PYTHONPATH=str(REPO / "addon"))
    cli = Path(sys.executable).parent / "kinect-mocap"   # the installed console script, as a user runs it
    return subprocess.run([str(cli), "bake", *map(str, args), "-q"],
                          capture_output=True, text=True, timeout=timeout, env=env, cwd=REPO)


@pytest.mark.slow
def test_cli_bake_onto_a_character_keeps_its_mesh(blender, tmp_path):
    from kinect_mocap.blender.retarget import build_rest_armature
    bpy = blender
    names, parents, heads, tails, rolls = scenes.preset_rest(PRESETS["Mixamo"], "A", seed=4)
    arm = build_rest_armature("Armature", names, parents, heads, tails, rolls)
    bpy.ops.mesh.primitive_cube_add(size=0.3, location=(0, 0, 1.2))
    mesh = bpy.context.active_object
    mesh.name = "Body"
    mesh.vertex_groups.new(name="mixamorig:Spine1").add(list(range(8)), 1.0, 'REPLACE')
    mod = mesh.modifiers.new("Armature", 'ARMATURE')
    mod.object = arm
    character = tmp_path / "hero.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(character), copy=True)
    out = tmp_path / "baked.blend"
    fbx = tmp_path / "baked.fbx"
    bvh = tmp_path / "baked.bvh"
    run = _cli(DEMO_TAKE, "--onto", character, "--blend", out, "--fbx", fbx, "--bvh", bvh)
    assert run.returncode == 0, run.stderr[-2000:]
    text = bvh.read_text()
    assert "mixamorig:LeftForeArm" in text and "mixamorig:LeftHandIndex1" in text  # written from the character
    bpy.ops.wm.open_mainfile(filepath=str(out))
    assert "Body" in bpy.data.objects and bpy.data.objects["Body"].modifiers[0].object.name == "Armature"
    arm = bpy.data.objects["Armature"]
    assert arm.animation_data.nla_tracks[-1].name == "Mocap: demo_take"
    bpy.context.scene.frame_set(1)
    a = np.array(arm.pose.bones["mixamorig:LeftArm"].matrix)
    bpy.context.scene.frame_set(min(60, bpy.context.scene.frame_end))
    b = np.array(arm.pose.bones["mixamorig:LeftArm"].matrix)
    assert not np.allclose(a, b, atol=1e-3)   # the baked .blend plays as it is
    assert fbx.stat().st_size > 1000
    bad = _cli(DEMO_TAKE, "--onto", tmp_path / "nothing.glb", "--blend", tmp_path / "x.blend")
    assert bad.returncode == 2 and "nothing.glb: no such file" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    nobones = _cli(DEMO_TAKE, "--onto", character, "--armature", "Nope", "--blend", tmp_path / "x.blend")
    assert nobones.returncode == 2 and "no armature named 'Nope'" in nobones.stderr


@pytest.mark.slow
def test_measured_check_on_a_dev_clip(blender):
    """Truth joints -> take -> bake: retargeting adds < 1 degree to the capture armature's error on
    T-pose and A-pose characters (the full table: tools/measure_retarget.py)."""
    sys.path.insert(0, str(REPO / "tools"))
    import measure_retarget as mr
    from kinect_mocap.core import pipeline
    from kinect_mocap.validation.bvh import mocap_to_nite_track
    clip = shared_path("bvh", "bandai_namco", "dataset-1_punch_normal_001.bvh")
    truth = mocap_to_nite_track(clip, frame_rate=30.0).slice(0, 80)
    processed = pipeline.process_track(truth)
    tdirs = mr.truth_directions(truth, processed)
    cdirs, _ = mr.capture_directions(processed)
    cap_err = mr.angles(cdirs, tdirs)
    for rig, pose in (("Unreal mannequin", "A"), ("Mixamo", "T"), ("VRM 0.x (VRoid)", "A")):
        blender.ops.wm.read_factory_settings(use_empty=True)
        obj = _armature(PRESETS[rig], pose)
        err, usable, _feet, _scale = mr.measure_target(obj, processed, tdirs)
        assert err.mean() - cap_err[:, usable].mean() < 1.0
        assert cap_err[:, usable].mean() < 10.0


def test_live_capture_drives_the_chosen_character(blender, tmp_path):
    """The Capture operator's tick against a real replay server over TCP, the panel's Armature a
    Mixamo character in an A-pose: it is retargeted every frame, fingers left alone."""
    import time

    import kinect_mocap
    from kinect_mocap.blender.ops_capture import CaptureSession
    from kinect_mocap.capture.replay import ReplayServer
    from kinect_mocap.core import take
    kinect_mocap.register()
    try:
        character = _armature(PRESETS["Mixamo"], "A", seed=9)
        finger = character.pose.bones["mixamorig:LeftHandIndex1"]
        finger.rotation_mode = 'QUATERNION'
        finger.rotation_quaternion = (0.9, 0.1, 0.3, 0.0)   # the animator's own finger pose
        settings = blender.context.scene.kinect_mocap
        settings.armature = character
        with ReplayServer(take.read_take(DEMO_TAKE), speed=0.0) as server:
            settings.source, settings.host, settings.port = 'NETWORK', server.host, server.port
            settings.record_dir = str(tmp_path / "takes")
            session = CaptureSession(blender.context)
            deadline = time.monotonic() + 60
            while session.step(blender.context):
                assert time.monotonic() < deadline, "stream never ended"
                time.sleep(0.01)
            session.stop()
        assert session.retargeter is not None and session.retargeter.obj == character
        assert session.poses_applied >= 1 and settings.armature == character
        q = np.array(character.pose.bones["mixamorig:LeftArm"].rotation_quaternion)
        assert np.isfinite(q).all() and not np.allclose(q, [1, 0, 0, 0])
        assert np.allclose(np.array(finger.rotation_quaternion), np.array([0.9, 0.1, 0.3, 0.0]) /
                           np.linalg.norm([0.9, 0.1, 0.3, 0.0]), atol=1e-5) or \
            np.allclose(np.array(finger.rotation_quaternion), [0.9, 0.1, 0.3, 0.0], atol=1e-5)
        assert "KinectMocap" not in blender.data.objects   # no capture armature was built instead
    finally:
        kinect_mocap.unregister()


def test_an_fbx_style_object_rotated_and_in_centimetres(blender, processed):
    """Mixamo/Unreal FBX imports: the armature object turned 90 degrees about X and scaled 0.01, its
    bones in centimetres along Y-up axes. World directions, the root travel and the feet come out
    as for a plain armature."""
    from kinect_mocap.blender.apply import sample_heads
    from kinect_mocap.blender.retarget import bake_onto, build_rest_armature
    names, parents, heads, tails, rolls = scenes.preset_rest(PRESETS["Mixamo"], "A", seed=7)
    to_local = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]) * 100.0   # inverse of Rx(90) then / 0.01
    obj = build_rest_armature("fbx", names, parents, heads @ to_local.T, tails @ to_local.T, rolls)
    obj.rotation_euler = (np.pi / 2, 0.0, 0.0)
    obj.scale = (0.01, 0.01, 0.01)
    blender.context.view_layer.update()
    _action, rt = bake_onto(obj, processed, "demo")
    assert rt.plan.skeleton.object_scale == pytest.approx(0.01)
    err = _chord_errors(obj, rt, processed, [1, 30, 60, 85])
    assert err.max() < 0.5, err.max(axis=0)
    plain = build_rest_armature("plain", names, parents, heads, tails, rolls)
    bake_onto(plain, processed, "demo")
    frames = [1, 30, 60, 85]
    a = sample_heads(obj, ["mixamorig:Hips", "mixamorig:LeftFoot"], frames)
    b = sample_heads(plain, ["mixamorig:Hips", "mixamorig:LeftFoot"], frames)
    assert np.allclose(a, b, atol=1e-4)

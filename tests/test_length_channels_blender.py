"""The solver's length channels (solve.STRETCH_BOUNDS) in Blender: a clean CMU clip whose lower back
and collars change length is baked with a location key on each length-channel bone, poses exactly as
the solver's forward kinematics, comes back from Blender's own BVH and FBX importers with the same
joints, and the live applier poses a frame with them."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import shared_path

CLIP = ("bvh", "cmu", "cmu_131_01_start_walk_stop.bvh")   # hips-to-TORSO changes by 25 mm
pytestmark = [pytest.mark.blender, pytest.mark.slow]


@pytest.fixture(scope="module")
def processed():
    from kinect_mocap.core import pipeline
    from kinect_mocap.validation.__main__ import placed_truth
    from kinect_mocap.validation.bvh import load_bvh
    path = shared_path(*CLIP)
    truth = placed_truth(path, load_bvh(path), 30.0)
    return pipeline.process_track(truth.slice(0, 150), filter_name="none")


def _baked(processed):
    from kinect_mocap.blender import bake
    from kinect_mocap.core import timing
    arm, action = bake.build_and_bake(processed)
    plan = timing.plan_frames(processed.time_s, processed.fps)
    return arm, action, timing.resample_motion(processed.motion, processed.time_s, plan)


def test_the_clean_clip_has_length_changes(processed):
    from kinect_mocap.core import joints
    s = processed.motion.stretch
    assert s is not None
    assert np.ptp(s[:, joints.BONE_INDEX["TORSO"]]) > 0.005


def test_baked_length_channels_pose_as_forward_kinematics(blender, processed):
    from kinect_mocap.blender import apply
    from kinect_mocap.core import joints
    from kinect_mocap.core.solve import LENGTH_CHANNEL_BONES, forward_kinematics
    arm, action, motion = _baked(processed)
    assert all(not arm.data.bones[n].use_connect for n in LENGTH_CHANNEL_BONES)
    from kinect_mocap.blender.bake import action_fcurves
    paths = {fc.data_path for fc in action_fcurves(action, arm)}
    assert 'pose.bones["TORSO"].location' in paths
    frames = np.arange(0, len(motion.local_quats), 7)
    heads = apply.sample_heads(arm, list(joints.JOINTS), frames + 1)
    fk = forward_kinematics(processed.fit, motion.local_quats[frames], motion.root_location[frames],
                            stretch=motion.stretch[frames])
    assert np.abs(heads - fk).max() < 1e-4
    rigid = forward_kinematics(processed.fit, motion.local_quats[frames], motion.root_location[frames])
    assert np.abs(heads - rigid).max() > 0.005       # the locations are what moved them


def test_bvh_and_fbx_of_a_take_with_length_channels_reimport_the_same_joints(blender, processed, tmp_path):
    from kinect_mocap.blender import apply, export
    from kinect_mocap.core import joints
    arm, _, motion = _baked(processed)
    scene = blender.context.scene
    frames = np.arange(scene.frame_start, scene.frame_end + 1)
    names = list(joints.JOINTS)
    shift = np.array(export.origin_shift(arm, scene.frame_start).translation)
    truth = apply.sample_heads(arm, names, frames) + shift
    bvh = export.export_bvh(arm, tmp_path / "t.bvh", unit="m")
    fbx = export.export_fbx(arm, tmp_path / "t.fbx")
    text = bvh.read_text()
    torso = text.split("JOINT TORSO", 1)[1].split("JOINT", 1)[0]
    assert "CHANNELS 6 Xposition Yposition Zposition" in torso
    errors = {}
    before = set(blender.data.objects)
    assert blender.ops.import_anim.bvh(filepath=str(bvh)) == {'FINISHED'}   # defaults: Y up
    imported = next(o for o in blender.data.objects if o not in before)
    errors["bvh"] = np.abs(apply.sample_heads(imported, names, frames) - truth).max()
    blender.data.objects.remove(imported)
    before = set(blender.data.objects)
    assert blender.ops.import_scene.fbx(filepath=str(fbx)) == {'FINISHED'}
    imported = next(o for o in blender.data.objects if o not in before and o.type == 'ARMATURE')
    # Blender's FBX importer connects every bone whose head sits on its parent's tail, which it puts
    # at the mean of the children's heads: a single child (the shoulders, HEAD) then drops its
    # animated location. Other readers (Unity, Unreal, Maya) read every bone's translation; with the
    # bones unconnected again the file's own translations pose the same joints.
    connected = [b.name for b in imported.data.bones if b.use_connect]
    blender.context.view_layer.objects.active = imported
    blender.ops.object.mode_set(mode='EDIT')
    for eb in imported.data.edit_bones:
        eb.use_connect = False
    blender.ops.object.mode_set(mode='OBJECT')
    errors["fbx"] = np.abs(apply.sample_heads(imported, names, frames) - truth).max()
    assert max(errors.values()) < 0.001, (errors, connected)


def test_a_rigid_take_keeps_root_only_bvh_channels(blender, processed, tmp_path):
    """Without length channels the BVH is what it was: positions on the root only."""
    from dataclasses import replace

    from kinect_mocap.blender import bake, export
    rigid = replace(processed, motion=replace(processed.motion, stretch=None))
    arm, _ = bake.build_and_bake(rigid)
    text = export.export_bvh(arm, tmp_path / "r.bvh").read_text()
    assert text.count("CHANNELS 6") == 1


def test_the_live_applier_poses_length_channels(blender, processed):
    from kinect_mocap.blender import apply
    from kinect_mocap.blender.armature import build_armature
    from kinect_mocap.core import joints
    from kinect_mocap.core.solve import forward_kinematics
    arm = build_armature(processed.fit)
    applier = apply.PoseApplier(arm)
    m = processed.motion
    f = int(np.argmax(np.abs(m.stretch[:, joints.BONE_INDEX["TORSO"]])))
    applier.apply(m.local_quats[f], m.root_location[f], m.stretch[f])
    blender.context.view_layer.update()
    heads = np.array([tuple(arm.matrix_world @ arm.pose.bones[n].head) for n in joints.JOINTS])
    fk = forward_kinematics(processed.fit, m.local_quats[f], m.root_location[f], stretch=m.stretch[f])[0]
    assert np.abs(heads - fk).max() < 1e-4
    applier.apply(m.local_quats[f], m.root_location[f])      # no stretch given: the locations stay
    blender.context.view_layer.update()
    again = np.array([tuple(arm.matrix_world @ arm.pose.bones[n].head) for n in joints.JOINTS])
    assert np.abs(again - heads).max() < 1e-6

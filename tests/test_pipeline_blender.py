"""The whole pipeline in background Blender: a take made from a real optical mocap clip (truth by
forward kinematics, then Kinect-like noise) is filtered, solved, baked onto the fitted armature,
exported with Blender's BVH exporter, re-imported with Blender's BVH importer, and the re-imported
joints are compared with the truth after one rigid alignment."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import shared_path

CLIP = ("bvh", "bandai_namco", "dataset-1_walk_normal_001.bvh")   # 195 frames, walks 3 m: root travel
# Measured on this clip (noise seed 11, limits on), through export and Blender's re-import (equal to
# the solver's FK to < 1 mm): raw (filter none) 36.0 mm / 6.8 deg, the bake default
# (skeletal_zero_phase) 13.4 mm / 2.7 deg, the live path (skeletal) 21.4 mm, ADWIN 148 mm. The
# bounds sit above the raw figure, so filter tuning cannot trip them, while a broken link (axes,
# root, floor, names, units) gives hundreds of mm.
MEAN_ERROR_BOUND_MM = 45.0
BONE_DIRECTION_BOUND_DEG = 10.0

pytestmark = [pytest.mark.blender, pytest.mark.slow]


@pytest.fixture(scope="module")
def truth_and_noisy():
    from kinect_mocap.validation.__main__ import in_sensor_range
    from kinect_mocap.validation.bvh import mocap_to_nite_track
    from kinect_mocap.validation.noise import KinectNoise, apply_noise
    # The walk starts 2.5 m away and walks through the sensor: the frames behind it are ones the
    # pipeline treats as unseen (core.sensor_range), so the test keeps the frames in front of it.
    truth = in_sensor_range(mocap_to_nite_track(shared_path(*CLIP)))
    return truth, apply_noise(truth, KinectNoise(), seed=11)


@pytest.fixture(scope="module")
def processed(truth_and_noisy):
    from kinect_mocap.core import pipeline
    return pipeline.process_track(truth_and_noisy[1])


def _truth_blender_mm(truth):
    from kinect_mocap.core import joints
    return joints.nite_to_blender(truth.positions_mm, truth.mirrored) * 1000.0


def test_bake_writes_every_key_finite_and_continuous(blender, processed):
    from kinect_mocap.blender import bake
    from kinect_mocap.core import joints
    arm, action = bake.build_and_bake(processed)
    n = len(processed.motion.local_quats)
    curves = bake.action_fcurves(action, arm)
    # Rotations, the root's location, and a location for each length channel the solver kept.
    stretch = processed.motion.stretch
    kept = 0 if stretch is None else int((np.abs(stretch).max(axis=0) > 0).sum())
    assert len(curves) == 4 * joints.BONE_COUNT + 3 + 3 * kept
    for fc in curves:
        assert len(fc.keyframe_points) == n, fc.data_path
        co = np.empty(2 * n, dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        assert np.isfinite(co).all(), fc.data_path
        assert np.all(np.diff(co[0::2]) > 0)
    scene = blender.context.scene
    assert (scene.frame_start, scene.frame_end) == (1, n)
    assert scene.render.fps == 30
    # Continuity: no key-to-key sign flip on any bone (q and -q would swing through 360 degrees).
    q = np.empty((joints.BONE_COUNT, n, 4))
    by_path = {(fc.data_path, fc.array_index): fc for fc in curves}
    for b, bone in enumerate(joints.BONES):
        for c in range(4):
            values = np.empty(2 * n, dtype=np.float32)
            by_path[(f'pose.bones["{bone.name}"].rotation_quaternion', c)].keyframe_points.foreach_get("co", values)
            q[b, :, c] = values[1::2]
    assert (np.einsum("bfi,bfi->bf", q[:, 1:], q[:, :-1]) >= 0).all()


def test_blender_pose_matches_solver_forward_kinematics(blender, processed):
    """Blender's bone axes are the solver's: the baked pose's heads equal solve.forward_kinematics."""
    from kinect_mocap.blender import apply, bake
    from kinect_mocap.core import joints
    from kinect_mocap.core.solve import forward_kinematics
    arm, _ = bake.build_and_bake(processed)
    frames = np.arange(0, len(processed.motion.local_quats), 10)
    heads = apply.sample_heads(arm, list(joints.JOINTS), frames + 1)
    stretch = processed.motion.stretch
    fk = forward_kinematics(processed.fit, processed.motion.local_quats[frames],
                            processed.motion.root_location[frames],
                            stretch=None if stretch is None else stretch[frames])
    assert np.abs(heads - fk).max() < 1e-3  # metres


def test_exported_bvh_reimports_to_the_truth(blender, processed, truth_and_noisy, tmp_path):
    from kinect_mocap.blender import apply, bake, export
    from kinect_mocap.core import joints
    from kinect_mocap.validation.metrics import bone_direction_error_deg, mean_position_error_mm
    truth, _ = truth_and_noisy
    arm, _ = bake.build_and_bake(processed)
    path = export.export_bvh(arm, tmp_path / "walk.bvh", unit="m")   # Y up: Blender's importer defaults
    n = len(processed.motion.local_quats)

    blender.ops.wm.read_factory_settings(use_empty=True)
    result = blender.ops.import_anim.bvh(filepath=str(path), update_scene_fps=True, update_scene_duration=True)
    assert result == {'FINISHED'}
    imported = blender.context.object
    names = [b.name for b in imported.data.bones]
    assert names == [b.name for b in joints.BONES]
    assert set(joints.JOINTS) <= set(names)
    frames_line = next(line for line in path.read_text().splitlines() if line.startswith("Frames:"))
    assert int(frames_line.split()[1]) == n

    heads_mm = apply.sample_heads(imported, list(joints.JOINTS), np.arange(1, n + 1)) * 1000.0
    truth_mm = _truth_blender_mm(truth)
    error = mean_position_error_mm(heads_mm, truth_mm, align=True)
    direction = bone_direction_error_deg(heads_mm, truth_mm, align=True)
    print(f"pipeline on {CLIP[-1]}: mean joint error {error:.1f} mm, bone direction {direction:.1f} deg")
    assert error < MEAN_ERROR_BOUND_MM
    assert direction < BONE_DIRECTION_BOUND_DEG
    # The walk really travels: a frozen root would fail the bound above, check it directly too.
    travel = np.linalg.norm(heads_mm[-1, joints.TORSO] - heads_mm[0, joints.TORSO])
    truth_travel = np.linalg.norm(truth_mm[-1, joints.TORSO] - truth_mm[0, joints.TORSO])
    assert abs(travel - truth_travel) < 0.1 * truth_travel


def test_failed_export_leaves_no_file(blender, processed, tmp_path, monkeypatch):
    """All-or-nothing: when the FBX writer fails after the BVH was written, neither file appears and
    an earlier BVH at that path survives."""
    from kinect_mocap.blender import bake, export
    arm, _ = bake.build_and_bake(processed)
    old = tmp_path / "take.bvh"
    old.write_text("earlier export\n")

    def failing_fbx(*_args, **_kwargs):
        raise export.ExportError(f"{tmp_path / 'take.fbx'}: injected failure")

    monkeypatch.setattr(export, "_write_fbx", failing_fbx)
    with pytest.raises(export.ExportError, match="injected"):
        export.export_all(arm, {"bvh": old, "fbx": tmp_path / "take.fbx"})
    assert old.read_text() == "earlier export\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take.bvh"]


def test_operators_bake_and_export_a_take(blender, truth_and_noisy, tmp_path):
    """The panel's path: registered operators on a take file, undoable, reporting into the panel."""
    import kinect_mocap
    from kinect_mocap.core import take
    _, noisy = truth_and_noisy
    path = tmp_path / "walk.kmt"
    frames = []
    for f in range(len(noisy)):
        ok = noisy.confidence[f] > 0
        user = take.UserSkeleton(1, take.SKELETON_TRACKED, np.nan_to_num(noisy.positions_mm[f]).astype(np.float32),
                                 np.where(ok, noisy.confidence[f], 0).astype(np.float32))
        frames.append(take.SkeletonFrame(int(noisy.time_s[f] * 1e6), f, [user] if ok.any() else []))
    take.write_take(path, frames, take.TakeHeader(source="test"))
    kinect_mocap.register()
    try:
        import importlib.util
        if importlib.util.find_spec("kinect_mocap.blender.ops_rig") is not None:
            assert hasattr(blender.types, "KINECT_MOCAP_PT_rigging")   # the rigging sub-panel
            assert hasattr(blender.ops.kinect_mocap, "auto_rig")
        settings = blender.context.scene.kinect_mocap
        assert blender.ops.kinect_mocap.load_take(filepath=str(path)) == {'FINISHED'}
        assert settings.source == 'FILE' and f"{len(noisy)} frames" in settings.status
        assert blender.ops.kinect_mocap.build_armature() == {'FINISHED'}
        assert settings.armature is not None
        assert blender.ops.kinect_mocap.bake() == {'FINISHED'}
        action = settings.armature.animation_data.action
        assert action is not None and "walk" in action.name
        # Baking onto an armature that was not fitted to this take retargets onto its rest pose.
        from kinect_mocap.blender.armature import build_armature
        from kinect_mocap.core import pipeline
        processed = pipeline.process_track(pipeline.load_input(path))
        character = build_armature(_a_pose_target(processed.fit), name="Character")
        settings.armature = character
        assert blender.ops.kinect_mocap.bake() == {'FINISHED'}
        blender.context.scene.frame_set(40)
        arm_l = np.array(character.pose.bones["LEFT_SHOULDER"].matrix)[:3, 1]
        blender.context.scene.frame_set(40)
        fitted = blender.data.objects["KinectMocap"]
        assert np.allclose(arm_l, np.array(fitted.pose.bones["LEFT_SHOULDER"].matrix)[:3, 1], atol=1e-3)
        settings.armature = fitted
        out = tmp_path / "op.fbx"
        assert blender.ops.kinect_mocap.export(filepath=str(out), format='FBX') == {'FINISHED'}
        assert out.read_bytes()[:18] == b"Kaydara FBX Binary"
        # A joint no sensor can produce (behind the camera): the panel's status counts it, as the CLI does.
        behind = tmp_path / "behind.kmt"
        frames[5].users[0].positions_mm[3, 2] = -40.0
        take.write_take(behind, frames, take.TakeHeader(source="test"))
        assert "treated as unseen" not in settings.status
        settings.take_path = str(behind)
        assert blender.ops.kinect_mocap.bake() == {'FINISHED'}
        assert "1 joint sample treated as unseen (at or behind the sensor" in settings.status, settings.status
        settings.take_path = str(tmp_path / "missing.kmt")
        with pytest.raises(RuntimeError, match="missing.kmt"):
            blender.ops.kinect_mocap.bake()
    finally:
        kinect_mocap.unregister()


def test_live_path_poses_the_armature_frame_by_frame(blender, truth_and_noisy):
    """The capture operator's path without a socket: LivePipeline calibrates on the first frames,
    then PoseApplier poses the armature per frame; the posed joints follow the truth."""
    from kinect_mocap.blender.apply import PoseApplier
    from kinect_mocap.blender.armature import build_armature
    from kinect_mocap.core import joints, pipeline
    from kinect_mocap.validation.metrics import mean_position_error_mm
    truth, noisy = truth_and_noisy
    live = pipeline.LivePipeline(calibration_frames=20)
    arm = applier = None
    posed, expected = [], []
    truth_mm = _truth_blender_mm(truth)
    for f in range(len(noisy)):
        pose = live.push(noisy.time_s[f], noisy.positions_mm[f], noisy.confidence[f])
        if pose is None:
            assert not live.calibrated
            continue
        if applier is None:
            assert f >= 19
            arm = build_armature(live.fit)
            applier = PoseApplier(arm)
        applier.apply(pose.local_quats, pose.root_location)
        blender.context.view_layer.update()
        world = np.array(arm.matrix_world)
        heads = np.array([arm.pose.bones[n].head for n in joints.JOINTS]) @ world[:3, :3].T + world[:3, 3]
        posed.append(heads * 1000.0)
        expected.append(truth_mm[f])
    # A walking performer never stands still: calibrated within 3 s all the same.
    assert len(posed) >= len(noisy) - 3 * 30
    error = mean_position_error_mm(np.array(posed), np.array(expected), align=True)
    print(f"live path: mean joint error {error:.1f} mm over {len(posed)} frames")
    assert error < MEAN_ERROR_BOUND_MM


def test_viewer_background_and_overlay_geometry(blender):
    import kinect_mocap
    from kinect_mocap.blender import viewer
    from kinect_mocap.blender.armature import bone_mesh, build_armature
    kinect_mocap.register()
    try:
        context = blender.context
        settings = context.scene.kinect_mocap
        depth = np.full((48, 64), 2000, np.uint16)
        depth[:, :8] = 0  # no reading: black
        viewer.set_preview(context, 'DEPTH', depth)       # background off: nothing is created
        assert viewer.IMAGE_NAME not in blender.data.images
        settings.background = 'DEPTH'
        viewer.set_preview(context, 'DEPTH', depth)
        image = blender.data.images[viewer.IMAGE_NAME]
        assert tuple(image.size) == (64, 48)
        px = np.empty(64 * 48 * 4, np.float32)
        image.pixels.foreach_get(px)
        px = px.reshape(48, 64, 4)
        assert px[0, 0, 0] == 0.0 and 0.5 < px[0, 20, 0] < 0.7   # 2 m on a 0.5-4.5 m ramp
        empty = blender.data.objects[viewer.EMPTY_NAME]
        assert empty.data == image and not empty.hide_viewport
        settings.background = 'NONE'
        assert empty.hide_viewport

        from kinect_mocap.core import joints
        positions = np.random.default_rng(0).normal(size=(15, 3))
        valid = np.ones(15, bool)
        valid[joints.L_HAND] = False
        pts, cols = viewer.skeleton_segments(positions, valid)
        assert len(pts) == 2 * (len(viewer.SKELETON_LINES) - 1) and cols.shape == (len(pts), 4)

        arm = build_armature(_synthetic_fit())
        pts, _ = viewer.axes_segments(arm)
        assert pts.shape == (6 * joints.BONE_COUNT, 3)
        body = bone_mesh(arm)
        assert len(body.vertex_groups) == joints.BONE_COUNT and body.modifiers[0].object == arm
    finally:
        kinect_mocap.unregister()


def _synthetic_fit():
    """A rest skeleton built straight from joints.BONES (unit-free check of the Blender layer)."""
    from types import SimpleNamespace

    from kinect_mocap.core import joints
    heads = np.zeros((joints.BONE_COUNT, 3))
    tails = np.zeros((joints.BONE_COUNT, 3))
    for i, b in enumerate(joints.BONES):
        if b.parent is None:
            heads[i] = (0, 0, 1.0)
        elif b.connected or b.name.endswith("CLAVICLE"):
            heads[i] = tails[joints.BONE_INDEX["TORSO" if b.name.endswith("CLAVICLE") else b.parent]]
        else:
            heads[i] = heads[0] + (0.1 if b.side == "L" else -0.1, 0, 0)
        tails[i] = heads[i] + np.array(b.rest_direction) * 0.2
    return SimpleNamespace(bone_names=tuple(b.name for b in joints.BONES), parents=joints.BONE_PARENT,
                           rest_heads=heads, rest_tails=tails, rest_frames=joints.REST_FRAMES.copy(),
                           lengths=np.full(joints.BONE_COUNT, 0.2))


def _write_take(path, track, user_id=1, depth_every=0):
    """A take of ``track``; with ``depth_every`` also a small depth preview image every N frames."""
    from kinect_mocap.core import take
    frames = []
    for f in range(len(track)):
        ok = track.confidence[f] > 0
        user = take.UserSkeleton(user_id, take.SKELETON_TRACKED,
                                 np.nan_to_num(track.positions_mm[f]).astype(np.float32),
                                 np.where(ok, track.confidence[f], 0).astype(np.float32))
        frames.append(take.SkeletonFrame(int(round(track.time_s[f] * 1e6)), f, [user] if ok.any() else [],
                                         track.floor_point_mm[f], track.floor_normal[f], 1.0))
    with take.TakeWriter(path, take.TakeHeader(source="test_pipeline_blender")) as writer:
        for f, frame in enumerate(frames):
            if depth_every and f % depth_every == 0:
                depth = np.full((24, 32), 1000 + 10 * f, np.uint16)
                writer.append_image("depth", 32, 24, frame.timestamp_us, depth)
            writer.append(frame)
    return path


def test_capture_session_streams_records_and_poses(blender, truth_and_noisy, tmp_path):
    """The Capture operator's tick, headless, against a real replay server over TCP: every frame is
    recorded to the take, the armature is built after calibration and posed, and the panel's Take
    then points at the recording."""
    import time

    import kinect_mocap
    from kinect_mocap.blender.ops_capture import CaptureSession
    from kinect_mocap.capture.replay import ReplayServer
    from kinect_mocap.core import take
    _, noisy = truth_and_noisy
    from kinect_mocap.blender import viewer
    source = _write_take(tmp_path / "source.kmt", noisy, depth_every=10)
    kinect_mocap.register()
    try:
        with ReplayServer(take.read_take(source, load_images=True), speed=0.0) as server:
            settings = blender.context.scene.kinect_mocap
            settings.source, settings.host, settings.port = 'NETWORK', server.host, server.port
            settings.background = 'DEPTH'   # the stream's depth previews go behind the performer
            settings.record_dir = str(tmp_path / "takes")
            session = CaptureSession(blender.context)
            deadline = time.monotonic() + 60
            while session.step(blender.context):
                assert time.monotonic() < deadline, "stream never ended"
                time.sleep(0.01)
            status = session.stop()
        recorded = take.read_take(session.record)
        assert len(recorded.frames) == len(noisy)
        preview = blender.data.images.get(viewer.IMAGE_NAME)
        assert preview is not None and tuple(preview.size) == (32, 24)
        settings.background = 'NONE'
        assert session.frames == len(noisy) and session.poses_applied >= 1
        assert settings.take_path == str(session.record) and "Recorded" in status
        arm = settings.armature
        assert arm is not None and not settings.is_capturing
        q = np.array([pb.rotation_quaternion for pb in arm.pose.bones])
        assert np.isfinite(q).all() and not np.allclose(q, [1, 0, 0, 0])  # posed, not at rest

        # A second capture onto an armature of another rest pose is retargeted frame by frame.
        from kinect_mocap.blender.armature import build_armature
        character = build_armature(_a_pose_target(session.live.fit), name="Character")
        settings.armature = character
        with ReplayServer(take.read_take(source), speed=0.0) as server:
            settings.port = server.port
            again = CaptureSession(blender.context)
            deadline = time.monotonic() + 60
            while again.step(blender.context):
                assert time.monotonic() < deadline, "stream never ended"
                time.sleep(0.01)
            again.stop()
        assert again.target_rest is not None and again.poses_applied >= 1
        blender.context.view_layer.update()
        for name in ("LEFT_SHOULDER", "RIGHT_KNEE"):
            got = np.array(character.pose.bones[name].matrix)[:3, 1]
            want = np.array(arm.pose.bones[name].matrix)[:3, 1]   # the same last frame, fitted armature
            # At speed 0 each run skips a different part of the backlog (only the newest frames are
            # filtered and shown), so the live filter's history differs a little; an un-retargeted
            # A-pose arm would be off by ~0.6.
            assert np.allclose(got, want, atol=1e-2), name
    finally:
        kinect_mocap.unregister()


def _a_pose_target(fit, arm_drop_deg=40.0, scale=1.15):
    """Another armature of the same tree: bigger, arms dropped into an A-pose, rest frames from the
    new directions (as a rig embedded in a character gets them)."""
    from types import SimpleNamespace

    from kinect_mocap.core import joints
    from kinect_mocap.core.rotations import axis_angle_to_matrix
    heads = np.asarray(fit.rest_heads) * scale
    tails = np.asarray(fit.rest_tails) * scale
    frames = np.asarray(fit.rest_frames).copy()
    for side, sign in (("LEFT", -1.0), ("RIGHT", 1.0)):
        drop = axis_angle_to_matrix(joints.FORWARD, np.radians(sign * arm_drop_deg))
        chain = [f"{side}_SHOULDER", f"{side}_ELBOW", f"{side}_HAND"]
        pivot = heads[joints.BONE_INDEX[chain[0]]].copy()
        for name in chain:
            b = joints.BONE_INDEX[name]
            heads[b] = pivot + drop @ (heads[b] - pivot)
            tails[b] = pivot + drop @ (tails[b] - pivot)
            frames[b] = drop @ frames[b]
    return SimpleNamespace(bone_names=fit.bone_names, parents=fit.parents, rest_heads=heads,
                           rest_tails=tails, rest_frames=frames)


def test_retargeted_character_points_its_bones_like_the_performer(blender, processed):
    """A character armature with its own rest pose, driven through pipeline.retarget_motion and the
    bulk bake: every bone's posed direction in Blender equals the performer's."""
    from kinect_mocap.blender import bake
    from kinect_mocap.blender.armature import build_armature
    from kinect_mocap.core import joints, pipeline
    from kinect_mocap.core.solve import forward_kinematics
    fit, motion = processed.fit, processed.motion
    target = _a_pose_target(fit)
    moved = pipeline.retarget_motion(fit, motion, target.rest_heads, target.rest_frames)
    assert np.isfinite(moved.local_quats).all() and abs(moved.scale - 1.15) < 1e-6
    character = build_armature(target, name="Character")
    bake.bake_motion(character, moved, processed.fps)
    _, delta, heads = forward_kinematics(fit, motion.local_quats, motion.root_location, return_world=True)
    scene = blender.context.scene
    for f in range(0, len(motion.local_quats), 15):
        scene.frame_set(f + 1)
        for b, bone in enumerate(joints.BONES):
            posed = np.array(character.pose.bones[bone.name].matrix)[:3, :3]
            captured = delta[f, b] @ fit.rest_frames[b]
            assert np.allclose(posed, captured, atol=1e-4), (f, bone.name)
        pelvis = np.array(character.pose.bones["PELVIS"].head)
        assert np.allclose(pelvis, heads[f, 0] * 1.15, atol=1e-4)


def test_retarget_keeps_a_characters_own_spine_and_leaf_bones(blender, processed):
    """A character whose rest spine leans (as an embedded rig's does) keeps its lean: the trunk takes the
    performer's change from rest, not the performer's absolute direction (which would tip the whole
    character back); leaf bones keep the character's own rest relation to their parent; limbs still
    point exactly like the performer's."""
    from kinect_mocap.core import joints, pipeline
    from kinect_mocap.core.rotations import axis_angle_to_matrix
    from kinect_mocap.core.solve import forward_kinematics
    fit, motion = processed.fit, processed.motion
    target = _a_pose_target(fit)
    lean = axis_angle_to_matrix(joints.LEFT, np.radians(15.0))     # spine and head tipped forward
    for name in ("TORSO", "NECK", "HEAD"):
        target.rest_frames[joints.BONE_INDEX[name]] = lean @ target.rest_frames[joints.BONE_INDEX[name]]
    foot = joints.BONE_INDEX["LEFT_FOOT"]
    target.rest_frames[foot] = axis_angle_to_matrix(joints.LEFT, np.radians(-30.0)) @ target.rest_frames[foot]
    moved = pipeline.retarget_motion(fit, motion, target.rest_heads, target.rest_frames)
    assert np.isfinite(moved.local_quats).all()
    _, delta, _ = forward_kinematics(fit, motion.local_quats, motion.root_location, return_world=True)
    _, posed, _ = forward_kinematics(target, moved.local_quats, moved.root_location, return_world=True)
    posed = posed @ np.asarray(target.rest_frames)[None]               # the character's posed bone frames
    captured = delta @ np.asarray(fit.rest_frames)[None]
    for b, bone in enumerate(joints.BONES):
        if bone.name in ("PELVIS", "TORSO", "NECK"):
            want = delta[:, b] @ target.rest_frames[b]
        elif bone.tail == joints.LEAF:
            p = joints.BONE_INDEX[bone.parent]
            want = posed[:, p] @ target.rest_frames[p].T @ target.rest_frames[b]
        else:
            want = captured[:, b]
        assert np.allclose(posed[:, b], want, atol=1e-6), bone.name
    # The leaning neck stays leaning by its rest angle relative to the performer's neck.
    neck = joints.BONE_INDEX["NECK"]
    cos = np.einsum("fi,fi->f", posed[:, neck, :, 1], captured[:, neck, :, 1])
    assert np.allclose(np.degrees(np.arccos(np.clip(cos, -1, 1))), 15.0, atol=1e-3)


def test_demo_bakes_the_bundled_take_and_renders_the_skeleton(blender, tmp_path, capsys):
    """`python -m kinect_mocap.demo` minus the character: every output written and named, and the
    rendered frame really shows the (orange) skeleton."""
    from kinect_mocap import demo
    assert demo.DEMO_TAKE.stat().st_size < 200 * 1024
    assert demo.main(["--out", str(tmp_path), "--no-character", "--strip", "0"]) == 0
    printed = capsys.readouterr().out
    for name in ("demo.bvh", "demo.fbx", "demo.blend", "demo_frame.png"):
        assert (tmp_path / name).stat().st_size > 0 and str(tmp_path / name) in printed
    image = blender.data.images.load(str(tmp_path / "demo_frame.png"))
    w, h = image.size
    px = np.empty(w * h * 4, np.float32)
    image.pixels.foreach_get(px)
    rgb = px.reshape(h, w, 4)[..., :3]
    orange = (rgb[..., 0] > 0.35) & (rgb[..., 0] > 1.6 * rgb[..., 2])
    assert orange.mean() > 0.005, "the skeleton is not in the picture"


def test_a_bake_does_not_open_with_rest_pose_limbs(truth_and_noisy):
    """Arms not tracked for the first frames of a take take their first measured pose, not the T-pose."""
    from kinect_mocap.core import joints, pipeline
    _, noisy = truth_and_noisy
    late = noisy.with_positions(noisy.positions_mm.copy(), noisy.confidence.copy())
    arm = [joints.L_ELBOW, joints.L_HAND]
    late.positions_mm[:12, arm] = np.nan
    late.confidence[:12, arm] = 0.0
    processed = pipeline.process_track(late, "none")
    b = joints.BONE_INDEX["LEFT_SHOULDER"]
    first = int(np.argmax(processed.motion.solved[:, b]))
    assert first >= 12
    q = processed.motion.local_quats[:, b]
    assert np.allclose(q[:first], q[first]) and not np.allclose(q[0], [1, 0, 0, 0], atol=1e-3)

"""Exports as other tools read them: Blender's own BVH and FBX importers, at their defaults, bring
the baked motion back upright, on the floor at the origin, within 1 mm, over the same frames and
the same seconds, at every common frame rate; the FBX axis/unit presets for Unity and Unreal
write what they state.

`pytest -s tests/test_export_roundtrip.py` prints the round-trip figures per rate."""
from __future__ import annotations

import numpy as np
import pytest

RATES = (7.5, 15.0, 24.0, 25.0, 29.97, 30.0, 60.0)
TOLERANCE_M = 0.001


@pytest.fixture(scope="module")
def processed():
    from kinect_mocap import demo
    from kinect_mocap.core import pipeline
    track = pipeline.load_input(demo.DEMO_TAKE)
    short = track.slice(0, 60)   # 2 s: every rate still has tens of frames
    return pipeline.process_track(short, filter_name="none")


def _heads(obj, frames, names):
    """World positions (F, B, 3) of the named pose bones' heads at (possibly fractional) frames."""
    import bpy
    scene = bpy.context.scene
    out = np.empty((len(frames), len(names), 3))
    for i, f in enumerate(frames):
        whole = int(np.floor(f))
        scene.frame_set(whole, subframe=float(f - whole))
        world = obj.matrix_world
        out[i] = [tuple(world @ obj.pose.bones[n].head) for n in names]
    return out


def _fbx_unconnected(obj):
    """``obj`` (an FBX import) with every bone unconnected. Blender's FBX importer connects each bone
    whose head sits on its parent's tail, which it puts at the mean of the children's heads, so a
    single child (the shoulders, HEAD) drops the animated location of the solver's length channels
    (solve.STRETCH_BOUNDS) that the file holds; other readers (Unity, Unreal, Maya) read every bone's
    translation. Unconnected again, the file's own translations pose the joints."""
    import bpy
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    for eb in obj.data.edit_bones:
        eb.use_connect = False
    bpy.ops.object.mode_set(mode='OBJECT')
    return obj


def _new_objects(before):
    import bpy
    return [o for o in bpy.data.objects if o not in before]


def _bake(processed, fps):
    import bpy
    from kinect_mocap.blender import bake, export
    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm, action = bake.build_and_bake(processed, fps=fps)
    scene = bpy.context.scene
    frames = np.arange(scene.frame_start, scene.frame_end + 1)
    names = [pb.name for pb in arm.pose.bones]
    shift = np.array(export.origin_shift(arm, scene.frame_start).translation)
    return arm, action, frames, names, _heads(arm, frames, names) + shift


@pytest.mark.parametrize("fps", RATES)
def test_bvh_and_fbx_come_back_upright_on_the_same_frames_and_seconds(blender, processed, fps, tmp_path):
    from kinect_mocap.blender import export
    from kinect_mocap.core import timing
    arm, action, frames, names, truth = _bake(processed, fps)
    plan = timing.plan_frames(processed.time_s, fps)
    assert len(frames) == plan.n_frames and tuple(action.frame_range) == (1.0, float(plan.n_frames))
    # Keys on whole frames only.
    from kinect_mocap.blender.bake import action_fcurves
    keys = np.array([k.co[0] for fc in action_fcurves(action, arm) for k in fc.keyframe_points])
    assert np.all(keys == np.round(keys))
    # On the floor at the origin on the first frame; upright (head above pelvis) throughout.
    pelvis = names.index("PELVIS")
    assert np.allclose(truth[0, pelvis, :2], 0.0, atol=1e-6)
    assert truth[0, :, 2].min() > -0.05

    bvh_cm = export.export_bvh(arm, tmp_path / "t.bvh")
    bvh_m = export.export_bvh(arm, tmp_path / "t_m.bvh", unit="m")
    fbx = export.export_fbx(arm, tmp_path / "t.fbx")
    text = bvh_cm.read_text().splitlines()
    assert f"Frames: {plan.n_frames}" in text
    frame_time = float(next(ln for ln in text if ln.startswith("Frame Time:")).split()[-1])
    assert abs(1.0 / frame_time - fps) / fps < 1e-5

    scene = blender.context.scene
    figures = {}
    for label, path, scale in (("bvh cm", bvh_cm, 0.01), ("bvh m", bvh_m, 1.0)):
        before = set(blender.data.objects)
        assert blender.ops.import_anim.bvh(filepath=str(path)) == {'FINISHED'}   # defaults: Y up
        imported = _new_objects(before)[0]
        got = _heads(imported, frames, names) * scale
        figures[label] = np.abs(got - truth).max()
        assert tuple(imported.animation_data.action.frame_range) == (1.0, float(plan.n_frames))
        blender.data.objects.remove(imported)

    before = set(blender.data.objects)
    assert blender.ops.import_scene.fbx(filepath=str(fbx)) == {'FINISHED'}   # defaults
    imported = _fbx_unconnected(next(o for o in _new_objects(before) if o.type == 'ARMATURE'))
    first, last = imported.animation_data.action.frame_range
    declared = scene.render.fps / scene.render.fps_base
    # The file holds the take's rate and its keys from time 0 at the take's seconds. Blender's
    # importer places keys at seconds x round(rate) (it ignores fps_base), so at a fractional rate
    # its frame numbers are not the rate's: compare in seconds with the rate it used.
    used = scene.render.fps
    assert abs(declared - fps) / fps < 1e-5
    assert first == pytest.approx(1.0, abs=1e-4)
    assert (last - first) / used == pytest.approx(plan.duration_s if fps else 0, abs=0.5 / fps)
    assert (last - first) / used == pytest.approx((plan.n_frames - 1) / fps, abs=1e-4)
    if float(fps).is_integer():
        assert (first, last) == (1.0, float(plan.n_frames))
    got = _heads(imported, 1.0 + (frames - 1) / fps * used, names)
    figures["fbx"] = np.abs(got - truth).max()
    print(f"\n{fps:g} fps: {plan.describe()}; BVH Frame Time {frame_time} (1/{1 / frame_time:.4f}); "
          f"FBX declared {declared:.4f} fps, re-imported range ({first:g}, {last:g}) at Blender's {used} fps "
          f"= {(last - first) / used:.4f} s of {(plan.n_frames - 1) / fps:.4f} s; max error mm: "
          + ", ".join(f"{k} {v * 1000:.3f}" for k, v in figures.items()))
    for label, err in figures.items():
        assert err < TOLERANCE_M, (label, err)


def test_keep_capture_space_leaves_the_performer_where_the_camera_saw_them(blender, processed, tmp_path):
    from kinect_mocap.blender import export
    arm, _, frames, names, truth = _bake(processed, 30.0)
    capture = truth - np.array(export.origin_shift(arm, 1).translation)
    assert np.linalg.norm(capture[0, names.index("PELVIS"), :2]) > 0.5   # the camera is metres away
    path = export.export_bvh(arm, tmp_path / "c.bvh", unit="m", keep_capture_space=True)
    before = set(blender.data.objects)
    blender.ops.import_anim.bvh(filepath=str(path))
    got = _heads(_new_objects(before)[0], frames[:5], names)
    assert np.abs(got - capture[:5]).max() < TOLERANCE_M


def _fbx_global_settings(path) -> dict:
    import addon_utils
    addon_utils.enable("io_scene_fbx", default_set=False)
    from io_scene_fbx import parse_fbx
    root, _version = parse_fbx.parse(str(path))
    out = {}
    for elem in root.elems:
        if elem.id == b"GlobalSettings":
            for sub in elem.elems:
                if sub.id == b"Properties70":
                    for p in sub.elems:
                        out[p.props[0].decode()] = p.props[-1]
    return out


# (UpAxis, UpAxisSign, FrontAxis, FrontAxisSign, UnitScaleFactor) each preset states it writes.
PRESET_AXES = {"blender": (1, 1, 2, 1, 1.0), "unity": (1, 1, 2, 1, 100.0), "unreal": (2, 1, 1, 1, 1.0)}


@pytest.mark.parametrize("preset", sorted(PRESET_AXES))
def test_fbx_presets_write_their_axes_and_come_back_upright(blender, processed, preset, tmp_path):
    from kinect_mocap.blender import export
    arm, _, frames, names, truth = _bake(processed, 30.0)
    path = export.export_fbx(arm, tmp_path / f"{preset}.fbx", preset=preset)
    g = _fbx_global_settings(path)
    got_axes = (g["UpAxis"], g["UpAxisSign"], g["FrontAxis"], g["FrontAxisSign"], g["UnitScaleFactor"])
    print(f"\n{preset}: {export.FBX_PRESETS[preset]} -> UpAxis {got_axes[0]}{'+' if got_axes[1] > 0 else '-'}, "
          f"FrontAxis {got_axes[2]}{'+' if got_axes[3] > 0 else '-'}, UnitScaleFactor {got_axes[4]}")
    assert got_axes == PRESET_AXES[preset]
    before = set(blender.data.objects)
    assert blender.ops.import_scene.fbx(filepath=str(path)) == {'FINISHED'}
    imported = _fbx_unconnected(next(o for o in _new_objects(before) if o.type == 'ARMATURE'))
    got = _heads(imported, frames[::7], names)
    assert np.abs(got - truth[::7]).max() < TOLERANCE_M

"""The live path's cost of retargeting onto the user's own rig: one solved frame -> a 60-bone
character (UE5 mannequin names with fingers) posed, with the depsgraph update, against the issue's
1.5 ms and against posing the capture armature itself (same process, same frames)."""
from __future__ import annotations


import numpy as np

from .bench_live import _per_frame_ms

CLIP = ("bvh", "bandai_namco", "dataset-1_kick_normal_001.bvh")
TARGET_MS = 1.5
FRAMES = 300
BONES = 60


def sixty_bone_rows(preset):
    rows = list(preset["bones"])
    extra = []
    for side in ("l", "r"):
        s = f"{side}_"
        for finger in ("index", "middle", "ring", "pinky", "thumb"):
            first = f"{finger}_01_{side}"
            if not any(r[0] == first for r in rows):
                extra.append([first, f"hand_{side}", f"{s}finger", f"{s}finger>{s}finger_end@0.4"])
            extra.append([f"{finger}_02_{side}", first, f"{s}finger>{s}finger_end@0.4", f"{s}finger>{s}finger_end@0.7"])
            extra.append([f"{finger}_03_{side}", f"{finger}_02_{side}", f"{s}finger>{s}finger_end@0.7", f"{s}finger_end"])
    return rows + extra[:BONES - len(rows)]


def run(report) -> None:
    try:
        import bpy
    except ImportError:
        report.skip("retarget per frame", "bpy missing")
        return
    from kinect_mocap.blender.apply import PoseApplier
    from kinect_mocap.blender.armature import build_armature
    from kinect_mocap.blender.retarget import Retargeter, build_rest_armature
    from kinect_mocap.core import retarget_map as rmap
    from kinect_mocap.core.pipeline import process_track
    from kinect_mocap.validation.__main__ import shared_data_dir
    from kinect_mocap.validation.bvh import mocap_to_nite_track

    path = shared_data_dir().joinpath(*CLIP)
    if not path.exists():
        report.skip("retarget per frame", f"{path} not found")
        return
    processed = process_track(mocap_to_nite_track(path, frame_rate=30.0), filter_name="none")
    motion = processed.motion
    n = min(FRAMES, len(motion.local_quats))

    bpy.ops.wm.read_factory_settings(use_empty=True)
    capture = build_armature(processed.fit, name="BenchCapture")
    applier = PoseApplier(capture)
    layer = bpy.context.view_layer

    def capture_apply(i):
        applier.apply(motion.local_quats[i], motion.root_location[i])
        layer.update()
    capture_ms = _per_frame_ms(capture_apply, n)

    preset = dict(rmap.load_presets()["Unreal mannequin"])
    preset["bones"] = sixty_bone_rows(preset)
    names, parents, heads, tails = rmap.preset_rest(preset, "A")
    rolls = np.random.default_rng(0).uniform(-np.pi, np.pi, len(names))
    character = build_rest_armature("Bench60", names, parents, heads, tails, rolls)
    bones = len(character.data.bones)
    live = Retargeter(processed.fit, character)

    def retarget_apply(i):
        live.apply(motion.local_quats[i], motion.root_location[i])
        layer.update()
    retarget_ms = _per_frame_ms(retarget_apply, n)
    bpy.ops.wm.read_factory_settings(use_empty=True)

    label = f"({n} frames of {path.name}, median, {bones}-bone target)"
    report.add(f"live: retarget + pose + depsgraph update per frame {label}", retarget_ms, "ms",
               "the issue's 1.5 ms", TARGET_MS, better="lower")
    report.add(f"live: retarget + pose per frame vs posing the capture armature {label}", retarget_ms, "ms",
               "capture armature pose + depsgraph update", capture_ms, better="lower")

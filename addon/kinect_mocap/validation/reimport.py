"""The last stage of the validation: bake a processed take in Blender, export it with Blender's own
BVH exporter, re-import the file with Blender's own importer, and read the joints back.

The only module of ``validation/`` that touches Blender; bpy is imported inside the functions so the
rest of the package (and this module's import) stays pure.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..core.joints import JOINTS, blender_to_nite


def _bpy():
    import bpy  # noqa: PLC0415 - lazily: only this stage needs Blender
    return bpy


def available() -> tuple[bool, str]:
    """Whether Blender (bpy) and the add-on's Blender layer can be used, and why not."""
    try:
        _bpy()
    except ImportError as exc:
        return False, f"bpy not importable ({exc})"
    return True, ""


def import_bvh_joint_heads(path, names=JOINTS, frame_start: int = 1, axis_forward: str = "-Z",
                           axis_up: str = "Y") -> np.ndarray:
    """(F, len(names), 3) world-space heads of the named pose bones at every frame of a BVH,
    imported by Blender's own importer (default axes: a Y-up BVH -> Blender Z up). NaN for a name
    the file lacks."""
    bpy = _bpy()
    import addon_utils
    addon_utils.enable("io_anim_bvh", default_set=False)
    before = set(bpy.data.objects)
    result = bpy.ops.import_anim.bvh(filepath=str(path), global_scale=1.0, axis_forward=axis_forward, axis_up=axis_up,
                                     rotate_mode="NATIVE", frame_start=frame_start, use_fps_scale=False,
                                     update_scene_duration=True)
    if "FINISHED" not in result:
        raise RuntimeError(f"{path}: Blender's BVH importer did not finish ({result})")
    ob = next(o for o in bpy.data.objects if o not in before and o.type == "ARMATURE")
    action = ob.animation_data.action if ob.animation_data else None
    if action is None:
        raise RuntimeError(f"{path}: the imported armature has no animation")
    first, last = (int(round(v)) for v in action.frame_range)
    bones = [ob.pose.bones.get(n) for n in names]
    out = np.full((last - first + 1, len(names), 3), np.nan)
    mw = np.array(ob.matrix_world)
    scene = bpy.context.scene
    for i, frame in enumerate(range(first, last + 1)):
        scene.frame_set(frame)
        for j, pb in enumerate(bones):
            if pb is not None:
                out[i, j] = pb.head
    heads = out @ mw[:3, :3].T + mw[:3, 3]
    bpy.data.objects.remove(ob, do_unlink=True)
    return heads


def bake_export_reimport(processed, bvh_path, reset_scene: bool = True) -> dict:
    """Bake a ``pipeline.ProcessedTake`` onto a fitted armature, export BVH, re-import it.

    Returns {'positions_mm': (F, 15, 3) sensor space (the floor transform undone),
    'armature_m': (F, 15, 3) as re-imported, 'bake_s', 'export_s', 'import_s', 'bvh': path}.
    """
    bpy = _bpy()
    from ..blender.bake import build_and_bake
    from ..blender.export import export_bvh

    if reset_scene:
        bpy.ops.wm.read_factory_settings(use_empty=True)
    t0 = time.perf_counter()
    arm_obj, _action = build_and_bake(processed, name="Validation")
    t1 = time.perf_counter()
    # Metres in the capture (floor) space, so the floor transform below undoes exactly; the BVH is
    # Y up, which Blender's importer at its defaults turns back.
    export_bvh(arm_obj, bvh_path, unit="m", keep_capture_space=True)
    t2 = time.perf_counter()
    if reset_scene:
        bpy.ops.wm.read_factory_settings(use_empty=True)
    heads = import_bvh_joint_heads(bvh_path, axis_forward="-Z", axis_up="Y")
    t3 = time.perf_counter()
    floor = np.asarray(processed.floor_matrix, float)
    inv = np.linalg.inv(floor)
    blender_m = heads @ inv[:3, :3].T + inv[:3, 3]
    mirrored = bool(getattr(processed.track_filtered, "mirrored", False))
    return {"positions_mm": blender_to_nite(blender_m, mirrored), "armature_m": heads,
            "bake_s": t1 - t0, "export_s": t2 - t1, "import_s": t3 - t2, "bvh": str(Path(bvh_path))}

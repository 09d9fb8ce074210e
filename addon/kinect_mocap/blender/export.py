"""Write BVH, FBX and .blend files with Blender's own writers, atomically.

Each writer targets a temporary file in the destination's folder (same file system, so the final
``os.replace`` is atomic); a failure removes the temporary and leaves any previous file intact.
"""
from __future__ import annotations

import contextlib
from pathlib import Path

import addon_utils
import bpy

from ..core.atomic import atomic_path


class ExportError(RuntimeError):
    """An export failed; the message names the file and the cause."""


def _enable(module: str) -> None:
    loaded_default, loaded_state = addon_utils.check(module)
    if not loaded_state and addon_utils.enable(module, default_set=False) is None:
        raise ExportError(f"Blender's {module} add-on could not be enabled")


@contextlib.contextmanager
def atomic_target(path):
    """Yields a temporary path next to ``path``; on success moves it into place, on error deletes it."""
    path = Path(path).resolve()
    if not path.parent.is_dir():
        raise ExportError(f"{path}: folder {path.parent} does not exist")
    with atomic_path(path) as tmp:
        yield tmp
        if not tmp.is_file() or tmp.stat().st_size == 0:
            raise ExportError(f"{path}: the writer produced no data")


@contextlib.contextmanager
def _selected_only(obj):
    """Make ``obj`` the only selected, active object in Object mode for the duration."""
    view_layer = bpy.context.view_layer
    previous_active = view_layer.objects.active
    previous_selection = [o for o in view_layer.objects if o.select_get()]
    if previous_active is not None and previous_active.mode != 'OBJECT':
        bpy.ops.object.mode_set(mode='OBJECT')
    for o in previous_selection:
        o.select_set(False)
    obj.select_set(True)
    view_layer.objects.active = obj
    try:
        yield
    finally:
        obj.select_set(False)
        for o in previous_selection:
            if o.name in view_layer.objects:
                o.select_set(True)
        view_layer.objects.active = previous_active


def _check_finished(result, path) -> None:
    if 'FINISHED' not in result:
        raise ExportError(f"{path}: Blender's exporter returned {sorted(result)}")


def _write_bvh(arm_obj, tmp: Path, path, frame_start=None, frame_end=None) -> None:
    if arm_obj is None or arm_obj.type != 'ARMATURE':
        raise ExportError(f"{path}: BVH export needs an armature object")
    _enable("io_anim_bvh")
    scene = bpy.context.scene
    start = scene.frame_start if frame_start is None else frame_start
    end = scene.frame_end if frame_end is None else frame_end
    with _selected_only(arm_obj):
        try:
            result = bpy.ops.export_anim.bvh(
                filepath=str(tmp), check_existing=False, frame_start=start, frame_end=end,
                rotate_mode='NATIVE', root_transform_only=True)
        except RuntimeError as exc:
            raise ExportError(f"{path}: BVH export failed: {exc}") from exc
    _check_finished(result, path)


def _write_fbx(arm_obj, tmp: Path, path, extra_objects=()) -> None:
    if arm_obj is None or arm_obj.type != 'ARMATURE':
        raise ExportError(f"{path}: FBX export needs an armature object")
    _enable("io_scene_fbx")
    with _selected_only(arm_obj):
        for o in extra_objects:
            o.select_set(True)
        try:
            result = bpy.ops.export_scene.fbx(
                filepath=str(tmp), check_existing=False, use_selection=True,
                object_types={'ARMATURE', 'MESH'}, add_leaf_bones=False, bake_anim=True,
                bake_anim_use_all_actions=False, bake_anim_use_nla_strips=False,
                bake_anim_simplify_factor=0.0, primary_bone_axis='Y', secondary_bone_axis='X')
        except RuntimeError as exc:
            raise ExportError(f"{path}: FBX export failed: {exc}") from exc
    _check_finished(result, path)


def _write_blend(tmp: Path, path) -> None:
    try:
        result = bpy.ops.wm.save_as_mainfile(filepath=str(tmp), copy=True, check_existing=False,
                                             compress=False)
    except RuntimeError as exc:
        raise ExportError(f"{path}: saving the .blend failed: {exc}") from exc
    _check_finished(result, path)


def export_bvh(arm_obj, path, frame_start: int | None = None, frame_end: int | None = None) -> Path:
    """BVH of the armature's animation over the scene range (or the given one); returns the path."""
    with atomic_target(path) as tmp:
        _write_bvh(arm_obj, tmp, path, frame_start, frame_end)
    return Path(path)


def export_fbx(arm_obj, path, extra_objects=()) -> Path:
    """FBX of the armature (and e.g. a skinned mesh in ``extra_objects``) with its baked animation."""
    with atomic_target(path) as tmp:
        _write_fbx(arm_obj, tmp, path, extra_objects)
    return Path(path)


def save_blend(path) -> Path:
    """A copy of the current file at ``path``; the session's own file name is not changed."""
    with atomic_target(path) as tmp:
        _write_blend(tmp, path)
    return Path(path)


def export_all(arm_obj, outputs: dict, extra_objects=(), progress=None) -> dict:
    """Write every requested output ({'bvh'|'fbx'|'blend': path}) as one all-or-nothing step.

    All files are written to temporaries first and moved into place only when every writer
    succeeded, so a failing FBX export does not leave a fresh BVH next to a stale FBX.
    """
    targets = {kind: Path(p).resolve() for kind, p in outputs.items()}
    for kind, path in targets.items():
        if kind not in ("bvh", "fbx", "blend"):
            raise ExportError(f"{path}: unknown output kind {kind!r}")
        if not path.parent.is_dir():
            raise ExportError(f"{path}: folder {path.parent} does not exist")
    # Every writer fills its own temporary; they are renamed into place only once all succeeded
    # (the stack unwinds them together: an error deletes every temporary).
    with contextlib.ExitStack() as stack:
        for i, (kind, path) in enumerate(targets.items()):
            tmp = stack.enter_context(atomic_target(path))
            if kind == "bvh":
                _write_bvh(arm_obj, tmp, path)
            elif kind == "fbx":
                _write_fbx(arm_obj, tmp, path, extra_objects)
            else:
                _write_blend(tmp, path)
            if progress is not None:
                progress((i + 1) / len(targets))
    return targets

"""Write BVH, FBX and .blend files with Blender's own writers, atomically, in the conventions the
tools that read them expect.

- **BVH**: Y up, the performer facing +Z (MotionBuilder, Maya, Unity, the CMU files), centimetres
  by default (``unit='m'`` for metres). Blender's BVH writer works in armature space and always
  writes Z up, so it is run on a temporary copy of the armature whose rest pose is turned Y up
  (and moved, see origin): the pose-bone channels mean the same in the turned copy, so the motion
  written is the baked motion, exactly, in the new axes.
- **FBX**: one take holding the baked action, keyed from time 0 (the first scene frame), at the
  scene's rate. Axis and unit presets (``FBX_PRESETS``): ``blender`` (Blender's defaults),
  ``unity`` and ``unreal``; see each preset's comment.
- **Origin**: both put the performer on the floor at the origin on the first frame (the pelvis's
  floor point); ``keep_capture_space=True`` keeps the capture space instead (the performer where
  the camera saw them), for takes that must line up with each other.

Each writer targets a temporary file in the destination's folder (same file system, so the final
``os.replace`` is atomic); a failure removes the temporary and leaves any previous file intact.
Errors are one line naming the destination, never the temporary, and carry none of the writer's
console output (it is captured while it runs).
"""
from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
from pathlib import Path

import addon_utils
import bpy
from mathutils import Matrix

from ..core import joints
from ..core.atomic import OutputError, atomic_path, check_writable, describe_os_error

BVH_UNITS = {"cm": 100.0, "m": 1.0}

# Options of Blender's FBX exporter per target. Every preset writes one take from time 0, no leaf
# bones, bones along +Y (Blender's own convention, which every importer below reads back).
FBX_PRESETS = {
    # Blender's defaults: -Z forward, Y up; lengths in centimetres (the file's UnitScaleFactor 1,
    # FBX's default unit). A Blender import at its defaults gives the scene back exactly.
    "blender": dict(axis_forward='-Z', axis_up='Y', apply_unit_scale=True, apply_scale_options='FBX_SCALE_NONE',
                    bake_space_transform=False),
    # Unity: Y up, -Z forward as Unity's importer expects; the scale applied to the whole file
    # (FBX_SCALE_ALL: UnitScaleFactor 100, one unit = 1 m, so Unity's "Convert Units" imports the
    # armature at scale 1, not 0.01) and the axis change baked into the data (bake_space_transform),
    # so the root carries no -90 degree X rotation.
    "unity": dict(axis_forward='-Z', axis_up='Y', apply_unit_scale=True, apply_scale_options='FBX_SCALE_ALL',
                  bake_space_transform=True),
    # Unreal: Z up and -Y forward, Blender's own axes, which are Unreal's Z-up frame with the
    # performer facing -Y (the file's UpAxis Z, FrontAxis Y), in centimetres (UnitScaleFactor 1),
    # Unreal's unit: imported at scale 1 with no axis conversion.
    "unreal": dict(axis_forward='-Y', axis_up='Z', apply_unit_scale=True, apply_scale_options='FBX_SCALE_NONE',
                   bake_space_transform=False),
}


class ExportError(RuntimeError):
    """An export failed; the message is one line naming the file and the cause."""


def _enable(module: str) -> None:
    loaded_default, loaded_state = addon_utils.check(module)
    if not loaded_state and addon_utils.enable(module, default_set=False) is None:
        raise ExportError(f"Blender's {module} add-on could not be enabled")


# ----------------------------------------------------------------------------------------------
# Console capture and one-line errors

@contextlib.contextmanager
def captured_console():
    """Blender's writers print from Python and from C, to file descriptors 1 and 2 (progress lines,
    and on failure a traceback): both go to a temporary file while they run. Yields a callable
    returning what was captured."""
    sys.stdout.flush()
    sys.stderr.flush()
    log = tempfile.TemporaryFile(mode="w+b")
    saved = [os.dup(1), os.dup(2)]
    captured = {"text": ""}
    try:
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
        with contextlib.redirect_stdout(sys.stderr):
            yield lambda: captured["text"]
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved:
            os.close(fd)
        with contextlib.suppress(OSError):
            log.seek(0)
            captured["text"] = log.read(1 << 20).decode("utf-8", "replace")
        log.close()


_ERRNO = re.compile(r"\[Errno (\d+)\] ([^:'\n]+)")


def one_line(text: str, tmp=None, path=None, limit: int = 240) -> str:
    """The cause in a writer's error text (a Python traceback, Blender's report): its last
    meaningful line, the temporary's name replaced by the destination's, printable, short."""
    text = str(text)
    if tmp is not None and path is not None:
        text = text.replace(str(tmp), str(path)).replace(Path(tmp).name, Path(path).name)
    m = None
    for m in _ERRNO.finditer(text):
        pass
    if m is not None:
        return os.strerror(int(m.group(1))).lower() if int(m.group(1)) else m.group(2).strip().lower()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    lines = [ln for ln in lines if not ln.startswith(("File \"", "Traceback", "^", "~"))] or lines or [""]
    line = lines[-1]
    for prefix in ("Error: ", "RuntimeError: ", "Python: "):
        while line.startswith(prefix):
            line = line[len(prefix):]
    line = "".join(ch if ch.isprintable() else "?" for ch in line)
    return line if len(line) <= limit else line[:limit - 3] + "..."


def _run_writer(what: str, path, tmp, call):
    """Run one of Blender's writers with its console captured; errors become ExportError (one
    line naming ``path``), an interrupt stays KeyboardInterrupt."""
    with captured_console() as console:
        try:
            result = call()
        except KeyboardInterrupt:
            raise
        except RuntimeError as exc:
            failure = str(exc)
        except OSError as exc:
            failure = f"[Errno {exc.errno}] {exc.strerror}" if exc.errno else str(exc)
        else:
            failure = None
    if failure is not None:
        if "KeyboardInterrupt" in failure:
            raise KeyboardInterrupt
        cause = one_line(failure + chr(10) + console(), tmp, path)
        full = _disk_full(path)
        raise ExportError(f"{path}: {what} failed: {full or cause}")
    if 'FINISHED' not in result:
        raise ExportError(f"{path}: {what} failed: {one_line(console(), tmp, path) or sorted(result)}")
    return result


# Blender's .blend writer reports a full disk as "No such file or directory" (the rename of its
# own half-written file fails): after any failure the folder's free space is checked.
_FULL_BELOW_BYTES = 16 << 20


def _disk_full(path) -> str | None:
    import shutil
    try:
        free = shutil.disk_usage(Path(path).parent).free
    except OSError:
        return None
    return f"no space left on device ({free // 1024} KiB free)" if free < _FULL_BELOW_BYTES else None


@contextlib.contextmanager
def atomic_target(path):
    """Yields a temporary path next to ``path``; on success moves it into place, on error deletes it."""
    path = Path(path).resolve()
    if not path.parent.is_dir():
        raise ExportError(f"{path}: folder {path.parent} does not exist")
    try:
        with atomic_path(path) as tmp:
            yield tmp
            if not tmp.is_file() or tmp.stat().st_size == 0:
                raise ExportError(f"{path}: the writer produced no data")
    except OutputError as exc:
        raise ExportError(str(exc)) from None


def check_outputs(paths) -> None:
    """Every output writable, before any work: ``ExportError`` naming the first that is not."""
    for p in paths:
        try:
            check_writable(Path(p).resolve())
        except OutputError as exc:
            raise ExportError(str(exc)) from None


# ----------------------------------------------------------------------------------------------
# Placement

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
        if obj.name in view_layer.objects:
            obj.select_set(False)
        for o in previous_selection:
            if o.name in view_layer.objects:
                o.select_set(True)
        view_layer.objects.active = previous_active


def _frame_range(frame_start=None, frame_end=None) -> tuple[int, int]:
    scene = bpy.context.scene
    return (scene.frame_start if frame_start is None else int(frame_start),
            scene.frame_end if frame_end is None else int(frame_end))


def origin_shift(arm_obj, frame: int) -> Matrix:
    """World translation putting the pelvis's floor point at ``frame`` on the world origin (the
    floor stays at z = 0)."""
    scene = bpy.context.scene
    current = scene.frame_current
    scene.frame_set(frame)
    root = arm_obj.pose.bones.get(joints.ROOT_BONE) or (arm_obj.pose.bones[0] if arm_obj.pose.bones else None)
    head = arm_obj.matrix_world @ root.head if root is not None else arm_obj.matrix_world.translation
    scene.frame_set(current)
    return Matrix.Translation((-head.x, -head.y, 0.0))


def _bvh_axes() -> Matrix:
    """Blender world (Z up, -Y forward) -> BVH (Y up, +Z toward the viewer): the inverse of what
    Blender's BVH importer applies at its defaults (forward -Z, up Y)."""
    from bpy_extras.io_utils import axis_conversion
    return axis_conversion(from_forward='Y', from_up='Z', to_forward='-Z', to_up='Y').to_4x4()


@contextlib.contextmanager
def _turned_copy(arm_obj, matrix: Matrix):
    """A temporary copy of ``arm_obj`` (same action, same pose channels) whose armature-space
    rest pose is ``matrix @ matrix_world`` of the original's; removed afterwards."""
    data = arm_obj.data.copy()
    copy = arm_obj.copy()
    copy.data = data
    bpy.context.scene.collection.objects.link(copy)
    try:
        data.transform(matrix @ arm_obj.matrix_world)
        copy.matrix_world = Matrix.Identity(4)
        if arm_obj.animation_data is not None:
            if copy.animation_data is None:
                copy.animation_data_create()
            copy.animation_data.action = arm_obj.animation_data.action
            if hasattr(arm_obj.animation_data, "action_slot") and arm_obj.animation_data.action_slot is not None:
                copy.animation_data.action_slot = arm_obj.animation_data.action_slot
        for pb in arm_obj.pose.bones:
            copy.pose.bones[pb.name].rotation_mode = pb.rotation_mode
        yield copy
    finally:
        bpy.data.objects.remove(copy, do_unlink=True)
        bpy.data.armatures.remove(data, do_unlink=True)


@contextlib.contextmanager
def _moved(objects, matrix: Matrix):
    """``matrix @ matrix_world`` on each of ``objects`` (parents only: children follow) for the
    duration."""
    objects = [o for o in objects if o is not None]
    tops = [o for o in objects if o.parent not in objects]
    saved = [(o, o.matrix_world.copy()) for o in tops]
    try:
        for o, m in saved:
            o.matrix_world = matrix @ m
        bpy.context.view_layer.update()
        yield
    finally:
        for o, m in saved:
            o.matrix_world = m
        bpy.context.view_layer.update()


@contextlib.contextmanager
def _single_take(arm_obj):
    """The armature's action as the only unmuted NLA strip, so Blender's FBX writer exports it as
    one take keyed from time 0 at its first frame. (Its "scene" take, used when neither all
    actions nor NLA strips are exported, keys from frame 0: the first frame lands at 1/fps and
    every importer reads the take one frame late.)"""
    ad = arm_obj.animation_data
    if ad is None or ad.action is None:
        yield
        return
    action = ad.action
    slot = getattr(ad, "action_slot", None)
    muted = [(t, t.mute) for t in ad.nla_tracks]
    for t, _ in muted:
        t.mute = True
    track = ad.nla_tracks.new()
    try:
        start = int(round(bpy.context.scene.frame_start))
        strip = track.strips.new(action.name, start, action)
        if slot is not None and hasattr(strip, "action_slot"):
            strip.action_slot = slot
        yield
    finally:
        ad.nla_tracks.remove(track)
        for t, m in muted:
            t.mute = m
        if ad.action is None:
            ad.action = action
        if slot is not None and getattr(ad, "action_slot", None) != slot:
            ad.action_slot = slot


# ----------------------------------------------------------------------------------------------
# Writers

def _check_armature(arm_obj, path, what: str) -> None:
    if arm_obj is None or arm_obj.type != 'ARMATURE':
        raise ExportError(f"{path}: {what} export needs an armature object")


def _has_length_channels(arm_obj) -> bool:
    """Whether the armature's action keys the location of a bone other than a root (the
    solver's length channels, solve.STRETCH_BOUNDS). Blender's BVH writer then writes position
    channels for every unconnected bone (6 channels: the length channels and constant offsets
    for the clavicles and hips); a rigid take keeps positions on the root only."""
    ad = arm_obj.animation_data
    if ad is None or ad.action is None:
        return False
    from .bake import action_fcurves
    roots = {f'pose.bones["{bpy.utils.escape_identifier(b.name)}"].location'
             for b in arm_obj.data.bones if b.parent is None}
    return any(fc.data_path.endswith(".location") and fc.data_path not in roots
               for fc in action_fcurves(ad.action, arm_obj))


def _write_bvh(arm_obj, tmp: Path, path, frame_start=None, frame_end=None, unit: str = "cm",
               keep_capture_space: bool = False) -> None:
    _check_armature(arm_obj, path, "BVH")
    if unit not in BVH_UNITS:
        raise ExportError(f"{path}: BVH unit must be one of {', '.join(BVH_UNITS)}, got {unit!r}")
    _enable("io_anim_bvh")
    start, end = _frame_range(frame_start, frame_end)
    shift = Matrix.Identity(4) if keep_capture_space else origin_shift(arm_obj, start)
    with _turned_copy(arm_obj, _bvh_axes() @ shift) as copy, _selected_only(copy):
        _run_writer("BVH export", path, tmp, lambda: bpy.ops.export_anim.bvh(
            filepath=str(tmp), check_existing=False, frame_start=start, frame_end=end,
            global_scale=BVH_UNITS[unit], rotate_mode='NATIVE',
            root_transform_only=not _has_length_channels(arm_obj)))
    _precise_frame_time(tmp)


def _precise_frame_time(tmp: Path) -> None:
    """Blender writes the frame time with 6 decimals (0.033333 s is 30.0003 fps: 36 ms of drift an
    hour); the exact period of the scene rate is written instead."""
    render = bpy.context.scene.render
    period = render.fps_base / render.fps
    with open(tmp, "r+b") as fh:
        head = fh.read(1 << 16)
        at = head.find(b"\nFrame Time:")
        if at < 0:
            return
        end = head.find(b"\n", at + 1)
        rest_at = end if end >= 0 else len(head)
        fh.seek(rest_at)
        rest = fh.read()
        fh.seek(at)
        fh.write(f"\nFrame Time: {period:.10f}".encode() + rest)
        fh.truncate()


def _write_fbx(arm_obj, tmp: Path, path, extra_objects=(), preset: str = "blender",
               keep_capture_space: bool = False) -> None:
    _check_armature(arm_obj, path, "FBX")
    if preset not in FBX_PRESETS:
        raise ExportError(f"{path}: FBX preset must be one of {', '.join(FBX_PRESETS)}, got {preset!r}")
    _enable("io_scene_fbx")
    start, _ = _frame_range()
    shift = Matrix.Identity(4) if keep_capture_space else origin_shift(arm_obj, start)
    with _selected_only(arm_obj), _moved([arm_obj, *extra_objects], shift), _single_take(arm_obj):
        for o in extra_objects:
            o.select_set(True)
        _run_writer("FBX export", path, tmp, lambda: bpy.ops.export_scene.fbx(
            filepath=str(tmp), check_existing=False, use_selection=True,
            object_types={'ARMATURE', 'MESH'}, add_leaf_bones=False, bake_anim=True,
            bake_anim_use_all_actions=False, bake_anim_use_nla_strips=True,
            bake_anim_force_startend_keying=True, bake_anim_simplify_factor=0.0,
            primary_bone_axis='Y', secondary_bone_axis='X', **FBX_PRESETS[preset]))


def _write_blend(tmp: Path, path) -> None:
    _run_writer("saving the .blend", path, tmp, lambda: bpy.ops.wm.save_as_mainfile(
        filepath=str(tmp), copy=True, check_existing=False, compress=False))


def export_bvh(arm_obj, path, frame_start: int | None = None, frame_end: int | None = None,
               unit: str = "cm", keep_capture_space: bool = False) -> Path:
    """BVH of the armature's animation over the scene range (or the given one); returns the path."""
    with atomic_target(path) as tmp:
        _write_bvh(arm_obj, tmp, path, frame_start, frame_end, unit, keep_capture_space)
    return Path(path)


def export_fbx(arm_obj, path, extra_objects=(), preset: str = "blender", keep_capture_space: bool = False) -> Path:
    """FBX of the armature (and e.g. a skinned mesh in ``extra_objects``) with its baked animation."""
    with atomic_target(path) as tmp:
        _write_fbx(arm_obj, tmp, path, extra_objects, preset, keep_capture_space)
    return Path(path)


def save_blend(path) -> Path:
    """A copy of the current file at ``path``; the session's own file name is not changed."""
    with atomic_target(path) as tmp:
        _write_blend(tmp, path)
    return Path(path)


def export_all(arm_obj, outputs: dict, extra_objects=(), progress=None, bvh_unit: str = "cm",
               fbx_preset: str = "blender", keep_capture_space: bool = False) -> dict:
    """Write every requested output ({'bvh'|'fbx'|'blend': path}) as one all-or-nothing step.

    All files are written to temporaries first and moved into place only when every writer
    succeeded, so a failing FBX export does not leave a fresh BVH next to a stale FBX.
    """
    targets = {kind: Path(p).resolve() for kind, p in outputs.items()}
    for kind, path in targets.items():
        if kind not in ("bvh", "fbx", "blend"):
            raise ExportError(f"{path}: unknown output kind {kind!r}")
    check_outputs(targets.values())
    # Every writer fills its own temporary; they are renamed into place only once all succeeded
    # (the stack unwinds them together: an error deletes every temporary).
    with contextlib.ExitStack() as stack:
        for i, (kind, path) in enumerate(targets.items()):
            tmp = stack.enter_context(atomic_target(path))
            if kind == "bvh":
                _write_bvh(arm_obj, tmp, path, unit=bvh_unit, keep_capture_space=keep_capture_space)
            elif kind == "fbx":
                _write_fbx(arm_obj, tmp, path, extra_objects, fbx_preset, keep_capture_space)
            else:
                _write_blend(tmp, path)
            if progress is not None:
                progress((i + 1) / len(targets))
    return targets

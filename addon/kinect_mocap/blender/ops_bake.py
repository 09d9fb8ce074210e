"""Operators for recorded takes: load, build the fitted armature, bake to an action, export."""

from pathlib import Path

import bpy
from bpy.props import BoolProperty, EnumProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..core import pipeline

# (path, mtime, size, user, filter, limits) -> ProcessedTake, so Build then Bake solve only once.
_processed: dict = {}
_MAX_CACHED = 4


def settings_of(context):
    return context.scene.kinect_mocap


def _take_path(context) -> Path:
    raw = settings_of(context).take_path
    if not raw:
        raise pipeline.PipelineInputError("no take chosen: set Take in the panel or use Load Take")
    return Path(bpy.path.abspath(raw))


class _Progress:
    """window_manager progress over the pipeline's stages (0-100)."""
    STAGES = {"filter": (0, 20), "floor": (20, 25), "fit": (25, 35), "solve": (35, 85), "bake": (85, 100)}

    def __init__(self, context):
        self.wm = context.window_manager
        self.wm.progress_begin(0, 100)

    def __call__(self, stage, fraction):
        lo, hi = self.STAGES.get(stage, (0, 100))
        self.wm.progress_update(lo + (hi - lo) * fraction)

    def end(self):
        self.wm.progress_end()


def _unseen_note(result) -> str:
    """The CLI's progress line counts joints no sensor can produce (issue 8 item 5); the panel says it too."""
    n = int(getattr(result, "unseen_joints", 0) or 0)
    return (f"; {n} joint sample{'s' if n != 1 else ''} treated as unseen (at or behind the sensor, beyond 8 m, "
            f"or NaN)") if n else ""


def processed_take(context, progress=None) -> pipeline.ProcessedTake:
    s = settings_of(context)
    path = _take_path(context)
    stat = path.stat() if path.exists() else None
    user = None if s.user_id < 0 else s.user_id
    key = (str(path), stat and stat.st_mtime_ns, stat and stat.st_size, user, s.bake_filter, s.use_limits)
    if key not in _processed:
        track = pipeline.load_input(path, user_id=user)
        if s.mirrored and not track.mirrored:
            track.mirrored = True
        result = pipeline.process_track(track, filter_name=s.bake_filter, limits=s.use_limits,
                                        progress=progress)
        if len(_processed) >= _MAX_CACHED:
            _processed.pop(next(iter(_processed)))
        _processed[key] = result
    return _processed[key]


def _fail(operator, context, exc) -> set:
    """Report an error and show it as the status, so the panel never shows a stale success."""
    message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    settings_of(context).status = f"Error: {message}"
    operator.report({'ERROR'}, message)
    return {'CANCELLED'}


def frame_plan(context, time_s, rate):
    """The scene frames the bake makes (core/timing.py's rule), at the panel's FPS or the take's."""
    from ..core import timing
    return timing.plan_frames(time_s, settings_of(context).fps or rate)


def _target_armature(context):
    from .armature import is_capture_armature
    arm = settings_of(context).armature
    return arm if is_capture_armature(arm) else None


def _character_armature(context):
    """The chosen armature when it is a character of its own (not the capture tree): retargeted."""
    from .armature import is_capture_armature
    arm = settings_of(context).armature
    return arm if arm is not None and arm.type == 'ARMATURE' and not is_capture_armature(arm) else None


class KINECT_MOCAP_OT_load_take(bpy.types.Operator, ImportHelper):
    """Choose a take or skeleton file and read it (frames, users and rate are reported)"""
    bl_idname = "kinect_mocap.load_take"
    bl_label = "Load Take"
    bl_options = {'REGISTER', 'UNDO'}

    filter_glob: StringProperty(default="*.kmt;*.csv;*.txt;*.json", options={'HIDDEN'})

    def execute(self, context):
        from ..core import timing
        s = settings_of(context)
        # The chosen file becomes the take even when it fails to load: Bake then reports its error
        # rather than silently baking the take loaded before.
        s.take_path = self.filepath
        s.source = 'FILE'
        try:
            track = pipeline.load_input(self.filepath, user_id=None if s.user_id < 0 else s.user_id)
            plan = frame_plan(context, track.time_s, timing.take_rate(track.time_s, track.meta.get("nominal_fps")))
        except (pipeline.PipelineInputError, ValueError, OSError) as exc:
            return _fail(self, context, exc)
        seen = int(track.valid.any(axis=1).sum())
        s.status = f"{Path(self.filepath).name}: {plan.describe()}, {seen} samples with a skeleton"
        missing = track.meta.get("missing")
        if missing:
            s.status += f". Warning: {missing}"
            self.report({'WARNING'}, missing)
        self.report({'INFO'}, s.status)
        return {'FINISHED'}


class KINECT_MOCAP_OT_build_armature(bpy.types.Operator):
    """Build an armature whose bone lengths are fitted to the performer of the take"""
    bl_idname = "kinect_mocap.build_armature"
    bl_label = "Build Armature"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        from .armature import build_armature
        progress = _Progress(context)
        try:
            result = processed_take(context, progress)
            obj = build_armature(result.fit, name="KinectMocap")
        except (pipeline.PipelineInputError, ValueError, OSError) as exc:
            return _fail(self, context, exc)
        finally:
            progress.end()
        settings_of(context).armature = obj
        settings_of(context).status = (f"Built {obj.name}: {len(obj.data.bones)} bones fitted to "
                                       f"{Path(settings_of(context).take_path).name}")
        self.report({'INFO'}, settings_of(context).status)
        return {'FINISHED'}


class KINECT_MOCAP_OT_bake(bpy.types.Operator):
    """Filter and solve the whole take, and bake it as a new action on the capture armature"""
    bl_idname = "kinect_mocap.bake"
    bl_label = "Bake to Action"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        from .armature import build_armature
        from ..core import timing
        from .bake import bake_motion
        s = settings_of(context)
        progress = _Progress(context)
        try:
            result = processed_take(context, progress)
            character = _character_armature(context)
            if character is not None:
                # The user's own rig: retargeted through its bone map, baked to an NLA track per take.
                from . import retarget, retarget_ui
                action, _rt = retarget.bake_onto(
                    character, result, Path(s.take_path).stem, fps=s.fps or None,
                    frame_start=context.scene.frame_start, bone_map=retarget_ui.map_for_context(context, character),
                    progress=lambda f: progress("bake", f))
                s.status = (f"Baked {len(result.motion.local_quats)} frames onto {character.name} ({action.name})"
                            + _unseen_note(result))
                self.report({'WARNING'} if _unseen_note(result) else {'INFO'}, s.status)
                return {'FINISHED'}
            obj = _target_armature(context)
            motion = result.motion
            if obj is None:
                obj = build_armature(result.fit, name="KinectMocap")
            else:
                # An armature from another take or a rigged character: its own bone lengths and rest
                # angles, so the motion is retargeted onto its rest pose rather than copied.
                from .armature import rest_pose
                heads, frames = rest_pose(obj)
                motion = pipeline.retarget_motion(result.fit, result.motion, heads, frames)
            plan = frame_plan(context, result.time_s, result.fps)
            motion = timing.resample_motion(motion, result.time_s, plan)
            action = bake_motion(obj, motion, plan.fps, frame_start=context.scene.frame_start,
                                 action_name=f"{Path(s.take_path).stem}_{result.filter_name}",
                                 progress=lambda f: progress("bake", f))
        except (pipeline.PipelineInputError, ValueError, OSError) as exc:
            return _fail(self, context, exc)
        finally:
            progress.end()
        s.armature = obj
        s.status = f"Baked {plan.describe()} into {action.name}" + _unseen_note(result)
        self.report({'WARNING'} if _unseen_note(result) else {'INFO'}, s.status)
        return {'FINISHED'}


class KINECT_MOCAP_OT_export(bpy.types.Operator, ExportHelper):
    """Export the capture armature's animation with Blender's own BVH or FBX exporter"""
    bl_idname = "kinect_mocap.export"
    bl_label = "Export"
    bl_options = {'REGISTER'}

    filename_ext = ".bvh"
    format: EnumProperty(name="Format", items=(('BVH', "BVH", "Biovision hierarchy"),
                                               ('FBX', "FBX", "Autodesk FBX")), default='BVH')
    filter_glob: StringProperty(default="*.bvh;*.fbx", options={'HIDDEN'})
    bvh_unit: EnumProperty(name="BVH Unit", items=(('cm', "Centimetres", "BVH lengths in cm (the usual BVH unit)"),
                                                   ('m', "Metres", "BVH lengths in metres")), default='cm')
    fbx_preset: EnumProperty(name="FBX Axes", items=(
        ('blender', "Blender", "-Z forward, Y up, Blender's exporter defaults"),
        ('unity', "Unity", "-Z forward, Y up, scale applied, axis change baked into the data"),
        ('unreal', "Unreal", "-Y forward, Z up, centimetres")), default='blender')
    keep_capture_space: BoolProperty(name="Keep Capture Space", default=False,
                                     description="Keep the performer where the camera saw them (default: on "
                                                 "the floor at the origin on the first frame)")

    def invoke(self, context, event):
        self.filename_ext = ".fbx" if self.format == 'FBX' else ".bvh"
        return ExportHelper.invoke(self, context, event)

    def check(self, context):
        self.filename_ext = ".fbx" if self.format == 'FBX' else ".bvh"
        return ExportHelper.check(self, context)

    def execute(self, context):
        from . import export
        obj = _target_armature(context) or _character_armature(context)
        if obj is None:
            return _fail(self, context, "No armature: build or pick one in the panel first")
        path = Path(bpy.path.abspath(self.filepath))
        path = path.with_suffix(".fbx" if self.format == 'FBX' else ".bvh")
        try:
            if self.format == 'FBX':
                from .retarget import deformed_meshes
                export.export_fbx(obj, path, extra_objects=deformed_meshes(obj), preset=self.fbx_preset,
                                  keep_capture_space=self.keep_capture_space)
            else:
                export.export_bvh(obj, path, unit=self.bvh_unit, keep_capture_space=self.keep_capture_space)
        except export.ExportError as exc:
            return _fail(self, context, exc)
        settings_of(context).export_path = str(path)
        settings_of(context).status = f"Wrote {path}"
        self.report({'INFO'}, f"Wrote {path}")
        return {'FINISHED'}


CLASSES = (KINECT_MOCAP_OT_load_take, KINECT_MOCAP_OT_build_armature, KINECT_MOCAP_OT_bake,
           KINECT_MOCAP_OT_export)

"""Operators for recorded takes: load, build the fitted armature, bake to an action, export."""

from pathlib import Path

import bpy
from bpy.props import EnumProperty, StringProperty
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
        s = settings_of(context)
        try:
            track = pipeline.load_input(self.filepath, user_id=None if s.user_id < 0 else s.user_id)
        except pipeline.PipelineInputError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        s.take_path = self.filepath
        s.source = 'FILE'
        seen = int(track.valid.any(axis=1).sum())
        s.status = (f"{Path(self.filepath).name}: {len(track)} frames at {track.frame_rate:.1f} Hz, "
                    f"{seen} with a skeleton")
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
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        finally:
            progress.end()
        settings_of(context).armature = obj
        self.report({'INFO'}, f"Built {obj.name}: {len(obj.data.bones)} bones fitted to "
                              f"{Path(settings_of(context).take_path).name}")
        return {'FINISHED'}


class KINECT_MOCAP_OT_bake(bpy.types.Operator):
    """Filter and solve the whole take, and bake it as a new action on the capture armature"""
    bl_idname = "kinect_mocap.bake"
    bl_label = "Bake to Action"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        from .armature import build_armature
        from .bake import bake_motion, key_frames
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
                s.status = f"Baked {len(result.motion.local_quats)} frames onto {character.name} ({action.name})"
                self.report({'INFO'}, s.status)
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
            fps = s.fps or result.fps
            action = bake_motion(obj, motion, fps, frame_start=context.scene.frame_start,
                                 frame_numbers=key_frames(result.time_s, fps, context.scene.frame_start),
                                 action_name=f"{Path(s.take_path).stem}_{result.filter_name}",
                                 progress=lambda f: progress("bake", f))
        except (pipeline.PipelineInputError, ValueError, OSError) as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        finally:
            progress.end()
        s.armature = obj
        s.status = f"Baked {len(result.motion.local_quats)} frames into {action.name}"
        self.report({'INFO'}, s.status)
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
            self.report({'ERROR'}, "No armature: build or pick one in the panel first")
            return {'CANCELLED'}
        path = Path(bpy.path.abspath(self.filepath))
        path = path.with_suffix(".fbx" if self.format == 'FBX' else ".bvh")
        try:
            if self.format == 'FBX':
                from .retarget import deformed_meshes
                export.export_fbx(obj, path, extra_objects=deformed_meshes(obj))
            else:
                export.export_bvh(obj, path)
        except export.ExportError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        settings_of(context).export_path = str(path)
        self.report({'INFO'}, f"Wrote {path}")
        return {'FINISHED'}


CLASSES = (KINECT_MOCAP_OT_load_take, KINECT_MOCAP_OT_build_armature, KINECT_MOCAP_OT_bake,
           KINECT_MOCAP_OT_export)

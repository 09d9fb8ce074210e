"""Retarget onto the user's own armature: read its rest pose, find its bone map, pose it live, bake
it as an NLA strip per take, and load a character file for the command line.

The maths is in ``core.retarget_solve`` (no bpy); the map in ``core.retarget_map``. User maps are
saved as JSON in Blender's user config folder (``kinect_mocap/bone_maps/<signature>.json``), never
inside the add-on, and found again for any armature with the same bone names.
"""
from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np

from ..core import retarget_map as rmap
from ..core.retarget_solve import RetargetPlan

MOCAP_TRACK_PREFIX = "Mocap: "
CHARACTER_SUFFIXES = (".blend", ".fbx", ".gltf", ".glb", ".vrm")


class RetargetError(ValueError):
    """The armature or character cannot be retargeted onto; the message says why."""


def user_maps_folder(create: bool = True) -> Path:
    return Path(bpy.utils.user_resource('CONFIG', path="kinect_mocap/bone_maps", create=create))


def skeleton_of(obj) -> rmap.TargetSkeleton:
    """World-space rest pose of an armature object (bones in ``obj.pose.bones`` order)."""
    if obj is None or obj.type != 'ARMATURE':
        raise RetargetError(f"{getattr(obj, 'name', obj)!r} is not an armature")
    mw = np.array(obj.matrix_world)
    lin = mw[:3, :3]
    scale = float(np.cbrt(abs(np.linalg.det(lin)))) or 1.0
    rot = lin / scale
    u, _, vt = np.linalg.svd(rot)
    rot = u @ vt
    bones = [pb.bone for pb in obj.pose.bones]
    names = [b.name for b in bones]
    index = {n: i for i, n in enumerate(names)}
    parents = [index[b.parent.name] if b.parent is not None else -1 for b in bones]
    local = np.array([np.array(b.matrix_local) for b in bones]).reshape(len(bones), 4, 4)
    heads = local[:, :3, 3] @ lin.T + mw[:3, 3]
    tails = np.array([b.tail_local for b in bones]).reshape(-1, 3) @ lin.T + mw[:3, 3]
    frames = rot[None] @ local[:, :3, :3]
    return rmap.TargetSkeleton(names, parents, heads, tails, frames, object_scale=scale)


def map_for(obj, map_path=None) -> rmap.BoneMap:
    """The bone map for ``obj``: a map file given, else the user's saved map for these bone names,
    else a preset, else a guess from the names, always checked against the tree and geometry."""
    sk = skeleton_of(obj)
    try:
        if map_path:
            return rmap.load_map_file(map_path, sk)
        return rmap.auto_map(sk, user_folder=user_maps_folder(create=False))
    except rmap.BoneMapError as exc:
        raise RetargetError(f"armature {obj.name!r}: {exc}") from None


def editable(obj, context=None):
    """``obj`` itself, or for a linked armature its library override (made here), which can be posed."""
    if obj.library is None:
        return obj
    context = context or bpy.context
    for existing in bpy.data.objects:
        if existing.override_library is not None and existing.override_library.reference == obj:
            return existing
    # The override is made from the hierarchy's root: the linked collection holding the armature.
    root = next((c for c in bpy.data.collections if c.library is not None and obj.name in c.objects), obj)
    try:
        made = root.override_hierarchy_create(context.scene, context.view_layer, do_fully_editable=True)
    except (RuntimeError, TypeError) as exc:
        raise RetargetError(f"armature {obj.name!r} is linked from {obj.library.filepath} and no library "
                            f"override could be made: {exc}") from None
    if made is not None and made != obj and getattr(made, "type", None) != 'ARMATURE':
        made = next((o for o in bpy.data.objects if o.override_library is not None
                     and o.override_library.reference == obj), None)
    if made is None or made.type != 'ARMATURE':
        raise RetargetError(f"armature {obj.name!r} is linked from {obj.library.filepath}: make a library "
                            "override (Object > Library Override > Make) and choose that")
    return made


class Retargeter:
    """One target armature driven by one capture fit: a plan made once, then per-frame poses."""

    def __init__(self, fit, obj, bone_map: rmap.BoneMap | None = None, foot_lock: bool = True):
        self.obj = obj
        self.bone_map = bone_map or map_for(obj)
        self.skeleton = skeleton_of(obj)
        try:
            self.plan = RetargetPlan(fit, self.skeleton, self.bone_map, foot_lock=foot_lock)
        except (KeyError, ValueError) as exc:
            raise RetargetError(f"armature {obj.name!r}: cannot retarget with this map: {exc}") from None
        self.fit = fit
        pose_bones = obj.pose.bones
        for name in self.plan_driven_names():
            pose_bones[name].rotation_mode = 'QUATERNION'
        self._driven = np.array(self.plan.driven, dtype=np.int64)
        self._root = pose_bones[self.plan.root_name]
        self._buffer = np.empty(4 * len(pose_bones), dtype=np.float32)

    def plan_driven_names(self):
        return [self.skeleton.names[b] for b in self.plan.driven]

    def motion(self, motion):
        """The whole take for this armature (``bake.bake_motion`` reads it like a solve.Motion)."""
        moved = self.plan.solve_motion(motion)
        keep = list(self.plan.driven)
        if self.plan.root not in keep:
            keep.insert(0, self.plan.root)  # the root bone carries the travel (its rotation stays at rest)
        return _BakeMotion(tuple(self.skeleton.names[b] for b in keep), moved.local_quats[:, keep],
                           moved.root_location, moved.root_bone, moved.scale)

    def apply(self, local_quats, root_location) -> None:
        """Pose the armature with one solved capture frame (the live path)."""
        q = np.asarray(local_quats, float)[None]
        loc = np.asarray(root_location, float)[None]
        if not (np.isfinite(q).all() and np.isfinite(loc).all()):
            return  # a frame the solver could not pose keeps the previous pose
        delta, heads = self.plan.capture_pose(q, loc)
        moved = self.plan.solve(delta, heads, continuous=False)
        pose_bones = self.obj.pose.bones
        pose_bones.foreach_get("rotation_quaternion", self._buffer)
        buf = self._buffer.reshape(-1, 4)
        buf[self._driven] = moved.local_quats[0, self._driven]
        pose_bones.foreach_set("rotation_quaternion", self._buffer)
        self._root.location = moved.root_location[0]
        self.obj.update_tag()


class _BakeMotion:
    def __init__(self, bone_names, local_quats, root_location, root_bone, scale):
        self.bone_names = bone_names
        self.local_quats = local_quats
        self.root_location = root_location
        self.root_bone = root_bone
        self.scale = scale

    def __len__(self):
        return len(self.local_quats)


def push_to_nla(obj, action, take_name: str, frame_start: int):
    """Make ``action`` the newest strip on its own NLA track (one per take), mute older mocap tracks,
    stash the armature's previous action in a muted track: nothing it had is lost or overwritten."""
    ad = obj.animation_data
    for track in ad.nla_tracks:
        if track.name.startswith(MOCAP_TRACK_PREFIX):
            track.mute = True
    track = ad.nla_tracks.new()
    track.name = f"{MOCAP_TRACK_PREFIX}{take_name}"
    slot = getattr(ad, "action_slot", None)
    ad.action = None
    strip = track.strips.new(action.name, int(frame_start), action)
    if slot is not None and hasattr(strip, "action_slot"):
        try:
            strip.action_slot = slot
        except (TypeError, AttributeError, RuntimeError):
            pass
    return track, strip


def _stash_active(obj) -> None:
    ad = obj.animation_data
    if ad is None or ad.action is None:
        return
    action = ad.action
    track = ad.nla_tracks.new()
    track.name = f"[Stash] {action.name}"
    track.strips.new(action.name, int(action.frame_range[0]), action)
    track.mute = True
    ad.action = None


def bake_onto(obj, processed, take_name: str, fps: float | None = None, frame_start: int = 1,
              bone_map: rmap.BoneMap | None = None, progress=None):
    """Bake a processed take onto ``obj`` (retargeted), as a layered action on an NLA track of its
    own. Returns (action, Retargeter)."""
    from ..core import timing
    from .bake import bake_motion
    obj = editable(obj)
    retargeter = Retargeter(processed.fit, obj, bone_map)
    rate = float(fps) if fps else processed.fps
    # The one frame rule (core/timing.py), as for the capture armature: whole scene frames.
    plan = timing.plan_frames(processed.time_s, rate)
    motion = timing.resample_motion(retargeter.motion(processed.motion), processed.time_s, plan)
    if obj.animation_data is None:
        obj.animation_data_create()
    _stash_active(obj)
    action = bake_motion(obj, motion, rate, frame_start=frame_start, action_name=f"{take_name}_{obj.name}",
                         progress=progress)
    action["kinect_mocap_frames"] = plan.describe()
    push_to_nla(obj, action, take_name, frame_start)
    return action, retargeter


def deformed_meshes(arm_obj) -> list:
    """Meshes an armature deforms (its Armature modifiers), for an FBX that keeps the character."""
    out = []
    for o in bpy.data.objects:
        if o.type == 'MESH' and any(m.type == 'ARMATURE' and m.object == arm_obj for m in o.modifiers):
            out.append(o)
    return out


def load_character(path, armature: str | None = None):
    """Open or import a character (.blend, FBX, glTF/GLB, VRM) into a fresh scene; its armature."""
    from .export import _enable
    path = Path(path).expanduser().resolve()
    suffix = path.suffix.lower()
    if suffix not in CHARACTER_SUFFIXES:
        raise RetargetError(f"{path}: expected a character file ending in {', '.join(CHARACTER_SUFFIXES)}")
    if not path.is_file():
        raise RetargetError(f"{path}: no such file")
    try:
        if suffix == ".blend":
            bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)
        else:
            bpy.ops.wm.read_factory_settings(use_empty=True)
            if suffix == ".fbx":
                _enable("io_scene_fbx")
                result = bpy.ops.import_scene.fbx(filepath=str(path))
            else:  # VRM is glTF (GLB) with its own extensions: the glTF importer reads its armature and mesh
                _enable("io_scene_gltf2")
                result = bpy.ops.import_scene.gltf(filepath=str(path))
            if 'FINISHED' not in result:
                raise RetargetError(f"{path}: Blender's importer returned {sorted(result)}")
    except RuntimeError as exc:
        raise RetargetError(f"{path}: could not be read: {str(exc).strip().splitlines()[-1]}") from None
    arms = [o for o in bpy.context.scene.objects if o.type == 'ARMATURE']
    if armature is not None:
        found = [o for o in arms if o.name == armature]
        if not found:
            raise RetargetError(f"{path}: no armature named {armature!r} (armatures: "
                                f"{', '.join(o.name for o in arms) or 'none'})")
        return found[0]
    if not arms:
        raise RetargetError(f"{path}: the file has no armature to retarget onto")
    if len(arms) > 1:
        raise RetargetError(f"{path}: several armatures ({', '.join(o.name for o in arms)}): choose one "
                            "with --armature NAME")
    return arms[0]


def build_rest_armature(name, bone_names, parent_names, heads, tails, rolls=None, collection=None):
    """An armature object from a rest pose (a preset's, an MPFB rig file's): bones at ``heads`` ->
    ``tails`` (metres, world = armature space) with the given rolls (radians)."""
    context = bpy.context
    collection = collection or context.scene.collection
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    collection.objects.link(obj)
    if context.object is not None and context.object.mode != 'OBJECT':
        bpy.ops.object.mode_set(mode='OBJECT')
    context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    try:
        made = {}
        for i, bone_name in enumerate(bone_names):
            eb = data.edit_bones.new(bone_name)
            eb.head = tuple(heads[i])
            eb.tail = tuple(tails[i])
            if rolls is not None:
                eb.roll = float(rolls[i])
            made[bone_name] = eb
        for bone_name, parent in zip(bone_names, parent_names):
            if parent:
                made[bone_name].parent = made[parent]
    finally:
        bpy.ops.object.mode_set(mode='OBJECT')
    return obj


def bake_character(character_path, processed, take_name: str, armature: str | None = None, map_path=None,
                   fps: float | None = None, progress=None):
    """The command line's ``--onto``: load the character, bake the take onto its armature (a map
    file, else the saved map / preset / guess), set the scene's range. Returns (armature, meshes)."""
    from .bake import set_scene_timing
    obj = load_character(character_path, armature)
    obj = editable(obj)
    bone_map = map_for(obj, map_path)
    action, _rt = bake_onto(obj, processed, take_name, fps=fps, frame_start=1, bone_map=bone_map, progress=progress)
    rate = float(fps) if fps else processed.fps
    last = int(np.ceil(max(fc.keyframe_points[-1].co[0] for fc in _action_curves(action, obj))))
    set_scene_timing(bpy.context.scene, rate, 1, last)
    return obj, deformed_meshes(obj)


def _action_curves(action, obj):
    from .bake import action_fcurves
    curves = action_fcurves(action, None)
    return [c for c in curves if len(c.keyframe_points)]

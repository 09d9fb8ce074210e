"""The bone-map editor: a UI list capture bone -> target bone, auto-filled with the guess, saved as
JSON in Blender's user config folder and offered again for armatures with the same bone names."""
from __future__ import annotations

import bpy
from bpy.props import CollectionProperty, IntProperty, PointerProperty, StringProperty

from ..core import retarget_map as rmap
from . import retarget


class KinectMocapBoneMapItem(bpy.types.PropertyGroup):
    capture: StringProperty(name="Capture bone")
    target: StringProperty(name="Target bone", description="Bone of the armature this capture bone drives "
                                                             "(empty: not driven)")


class KinectMocapRetargetSettings(bpy.types.PropertyGroup):
    items: CollectionProperty(type=KinectMocapBoneMapItem)
    index: IntProperty(default=0)
    armature_name: StringProperty(default="", description="The armature the list was filled for")
    source: StringProperty(default="", options={'SKIP_SAVE'})


def settings(context):
    return context.scene.kinect_mocap_retarget


def _armature(context):
    arm = context.scene.kinect_mocap.armature
    return arm if arm is not None and arm.type == 'ARMATURE' else None


def fill(context, obj, bone_map: rmap.BoneMap) -> None:
    r = settings(context)
    r.items.clear()
    for c in rmap.CAPTURE_BONES:
        item = r.items.add()
        item.capture = c
        item.target = bone_map.bones.get(c) or ""
    r.armature_name = obj.name
    r.source = bone_map.source


def edited_map(context, obj) -> rmap.BoneMap | None:
    """The panel's list as a map, when it was filled for ``obj``."""
    r = settings(context)
    if obj is None or r.armature_name != obj.name or not len(r.items):
        return None
    return rmap.BoneMap({i.capture: (i.target or None) for i in r.items}, source="edited in the panel")


def map_for_context(context, obj) -> rmap.BoneMap:
    """The edited list if it belongs to ``obj`` (checked), else the saved / preset / guessed map."""
    edited = edited_map(context, obj)
    if edited is None:
        return retarget.map_for(obj)
    try:
        return rmap.check_map(retarget.skeleton_of(obj), edited)
    except rmap.BoneMapError as exc:
        raise retarget.RetargetError(f"armature {obj.name!r}: {exc}") from None


class KINECT_MOCAP_UL_bone_map(bpy.types.UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        arm = _armature(context)
        row = layout.row(align=True)
        row.label(text=item.capture.replace("_", " ").title())
        if arm is not None:
            row.prop_search(item, "target", arm.data, "bones", text="")
        else:
            row.prop(item, "target", text="")


class KINECT_MOCAP_OT_guess_map(bpy.types.Operator):
    """Fill the bone map for the chosen armature: your saved map for these bone names, a preset, or a guess"""
    bl_idname = "kinect_mocap.guess_map"
    bl_label = "Auto-Fill Map"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        obj = _armature(context)
        if obj is None:
            self.report({'ERROR'}, "Choose the armature to retarget onto first")
            return {'CANCELLED'}
        sk = retarget.skeleton_of(obj)
        try:
            bone_map = rmap.auto_map(sk, user_folder=retarget.user_maps_folder(create=False))
        except rmap.BoneMapError as exc:
            # A guess that does not pass the checks is still the best start for editing by hand.
            self.report({'WARNING'}, str(exc))
            bone_map = rmap.guess_map(sk, checked=False)
            bone_map.source = "guessed, incomplete: fill in the rest"
        fill(context, obj, bone_map)
        self.report({'INFO'}, f"Bone map for {obj.name}: {bone_map.source}" +
                    (f" ({'; '.join(bone_map.notes)})" if bone_map.notes else ""))
        return {'FINISHED'}


class KINECT_MOCAP_OT_save_map(bpy.types.Operator):
    """Check the bone map and save it in Blender's user config folder, for every armature with these bone names"""
    bl_idname = "kinect_mocap.save_map"
    bl_label = "Save Map"
    bl_options = {'REGISTER'}

    def execute(self, context):
        obj = _armature(context)
        edited = edited_map(context, obj)
        if edited is None:
            self.report({'ERROR'}, "Nothing to save: Auto-Fill the map for the chosen armature first")
            return {'CANCELLED'}
        sk = retarget.skeleton_of(obj)
        try:
            rmap.check_map(sk, edited)
        except rmap.BoneMapError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        path = rmap.save_map_file(retarget.user_maps_folder() / f"{sk.signature()}.json", edited, sk)
        self.report({'INFO'}, f"Saved the bone map to {path}")
        return {'FINISHED'}


def draw_retarget(layout, context):
    r = settings(context)
    obj = _armature(context)
    from .armature import is_capture_armature
    if obj is None or is_capture_armature(obj):
        layout.label(text="Choose your character's armature above to retarget onto it")
        return
    row = layout.row(align=True)
    row.operator("kinect_mocap.guess_map", icon='AUTO')
    row.operator("kinect_mocap.save_map", icon='FILE_TICK')
    if r.armature_name == obj.name and len(r.items):
        if r.source:
            layout.label(text=r.source, icon='INFO')
        layout.template_list("KINECT_MOCAP_UL_bone_map", "", r, "items", r, "index", rows=6)
        if r.source.startswith("preset: Rigify"):
            layout.label(text="Rigify: drives the FK controls; DEF bones follow", icon='INFO')


class KINECT_MOCAP_PT_retarget(bpy.types.Panel):
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Kinect Mocap"
    bl_label = "Retarget"
    bl_parent_id = "KINECT_MOCAP_PT_main"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        draw_retarget(self.layout, context)


CLASSES = (KinectMocapBoneMapItem, KinectMocapRetargetSettings, KINECT_MOCAP_UL_bone_map,
           KINECT_MOCAP_OT_guess_map, KINECT_MOCAP_OT_save_map, KINECT_MOCAP_PT_retarget)


def register_properties() -> None:
    bpy.types.Scene.kinect_mocap_retarget = PointerProperty(type=KinectMocapRetargetSettings)


def unregister_properties() -> None:
    del bpy.types.Scene.kinect_mocap_retarget

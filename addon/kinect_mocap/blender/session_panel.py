"""The Session sub-panel: how several performers are driven, the live session's figures, each
performer's armature and character, and the takes in the record folder (selecting one loads it).

Its settings live in ``scene.kinect_mocap_session``, registered by this module, so the main
settings stay as they are.
"""
from __future__ import annotations

from pathlib import Path

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty,
                       PointerProperty, StringProperty)

from .panel import _Base


def _is_armature(_self, obj):
    return obj.type == 'ARMATURE'


class KinectMocapUserSlot(bpy.types.PropertyGroup):
    user_id: IntProperty(name="User", default=0)
    armature: PointerProperty(name="Capture armature", type=bpy.types.Object, poll=_is_armature,
                              description="This performer's capture armature (built when they are calibrated)")
    target: PointerProperty(name="Character", type=bpy.types.Object, poll=_is_armature,
                            description="The character this performer drives live (retargeted from the capture "
                                        "armature); empty: the capture armature only")


class KinectMocapTakeItem(bpy.types.PropertyGroup):
    path: StringProperty(name="Path")
    label: StringProperty(name="Take")
    frames: IntProperty(name="Frames")
    duration_s: FloatProperty(name="Duration", unit='TIME_ABSOLUTE')
    users: StringProperty(name="Users")
    complete: BoolProperty(name="Closed cleanly")


_loading = {"quiet": False}


def _take_selected(self, context):
    if _loading["quiet"] or not (0 <= self.takes_index < len(self.takes)):
        return
    path = self.takes[self.takes_index].path
    bpy.ops.kinect_mocap.load_take('EXEC_DEFAULT', filepath=path)


class KinectMocapSessionSettings(bpy.types.PropertyGroup):
    multi_user: EnumProperty(
        name="Performers",
        items=(('FOLLOW', "Follow one", "Drive one armature with one performer: the User id, or the first "
                                        "tracked, kept when others enter"),
               ('EACH', "One armature each", "A capture armature per performer, created as they appear; each "
                                             "drives its own character when one is set")),
        default='FOLLOW')
    record_raw: BoolProperty(name="Raw depth beside the take", default=False,
                             description="With a sensor (not an .oni), the capture helper also writes the raw depth "
                                         "and colour to an .oni next to the take, to track it again later")
    users: CollectionProperty(type=KinectMocapUserSlot)
    users_index: IntProperty(default=0)
    takes: CollectionProperty(type=KinectMocapTakeItem)
    takes_index: IntProperty(default=-1, update=_take_selected)


def settings(scene):
    return scene.kinect_mocap_session


def mode_of(scene) -> str:
    ss = getattr(scene, "kinect_mocap_session", None)
    return ss.multi_user if ss is not None else 'FOLLOW'


def record_raw(scene) -> bool:
    ss = getattr(scene, "kinect_mocap_session", None)
    return bool(ss is not None and ss.record_raw)


def user_slot(scene, user_id: int):
    """The panel's slot (capture armature, character) of ``user_id``, created when first seen."""
    ss = settings(scene)
    for slot in ss.users:
        if slot.user_id == user_id:
            return slot
    slot = ss.users.add()
    slot.user_id = user_id
    return slot


def refresh_takes(scene, folder) -> int:
    """Fill the take list from ``folder``; the selection is kept when its take is still there."""
    from ..capture.take_index import list_takes
    ss = settings(scene)
    selected = ss.takes[ss.takes_index].path if 0 <= ss.takes_index < len(ss.takes) else None
    found = list_takes(folder)
    _loading["quiet"] = True
    try:
        ss.takes.clear()
        index = -1
        for i, t in enumerate(found):
            item = ss.takes.add()
            item.path, item.label, item.frames = str(t.path), t.label, t.frames
            item.duration_s, item.users, item.complete = t.duration_s, t.users_text, t.complete
            if str(t.path) == selected:
                index = i
        ss.takes_index = index
    finally:
        _loading["quiet"] = False
    return len(found)


def record_folder(context) -> Path:
    raw = context.scene.kinect_mocap.record_dir or "//takes/"
    if raw.startswith("//") and not bpy.data.filepath:
        return Path(bpy.app.tempdir or "/tmp") / raw[2:]
    return Path(bpy.path.abspath(raw))


class KINECT_MOCAP_OT_refresh_takes(bpy.types.Operator):
    """List the takes in the record folder (duration, frames, users)"""
    bl_idname = "kinect_mocap.refresh_takes"
    bl_label = "Refresh Takes"
    bl_options = {'REGISTER'}

    def execute(self, context):
        n = refresh_takes(context.scene, record_folder(context))
        self.report({'INFO'}, f"{n} takes in {record_folder(context)}")
        return {'FINISHED'}


class KINECT_MOCAP_UL_takes(bpy.types.UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        layout.label(text=item.label, icon='CHECKMARK' if item.complete else 'ERROR')


class KINECT_MOCAP_UL_users(bpy.types.UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        row = layout.row(align=True)
        row.label(text=f"User {item.user_id}")
        row.prop(item, "armature", text="")
        row.prop(item, "target", text="")


class KINECT_MOCAP_PT_session(_Base, bpy.types.Panel):
    bl_label = "Session"
    bl_parent_id = "KINECT_MOCAP_PT_main"

    def draw(self, context):
        from . import ops_capture
        ss = settings(context.scene)
        layout = self.layout
        layout.prop(ss, "multi_user")
        if context.scene.kinect_mocap.source == 'HELPER':
            layout.prop(ss, "record_raw")
        session = ops_capture._running["session"]
        if session is not None:
            box = layout.box()
            for line in session.stats.snapshot().lines():
                box.label(text=line)
        if len(ss.users):
            layout.label(text="Performers (capture armature, character):")
            layout.template_list("KINECT_MOCAP_UL_users", "", ss, "users", ss, "users_index", rows=2)
        row = layout.row()
        row.label(text="Takes in the record folder:")
        row.operator("kinect_mocap.refresh_takes", text="", icon='FILE_REFRESH')
        layout.template_list("KINECT_MOCAP_UL_takes", "", ss, "takes", ss, "takes_index", rows=3)


CLASSES = (KinectMocapUserSlot, KinectMocapTakeItem, KinectMocapSessionSettings, KINECT_MOCAP_OT_refresh_takes,
           KINECT_MOCAP_UL_takes, KINECT_MOCAP_UL_users, KINECT_MOCAP_PT_session)


def register_properties() -> None:
    bpy.types.Scene.kinect_mocap_session = PointerProperty(type=KinectMocapSessionSettings)


def unregister_properties() -> None:
    del bpy.types.Scene.kinect_mocap_session

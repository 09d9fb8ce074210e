"""The N-panel: View3D > Sidebar > Kinect Mocap."""

import bpy

CATEGORY = "Kinect Mocap"


class _Base:
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = CATEGORY


class KINECT_MOCAP_PT_main(_Base, bpy.types.Panel):
    bl_label = "Kinect Mocap"
    bl_idname = "KINECT_MOCAP_PT_main"

    def draw(self, context):
        s = context.scene.kinect_mocap
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        col = layout.column()
        col.prop(s, "source")
        if s.source == 'HELPER':
            col.prop(s, "device")
            col.prop(s, "nite_path")
        elif s.source == 'NETWORK':
            col.prop(s, "host")
            col.prop(s, "port")
        elif s.source == 'TRACKER':
            col.prop(s, "tracker_source")
            col.prop(s, "tracker_python")
            col.prop(s, "tracker_monocular")
            from ..capture import tracker_process
            from .ops_capture import tracker_python
            for line in tracker_process.panel_hint(tracker_python(s)):
                col.label(text=line, icon='ERROR')
        elif s.source == 'FILE':
            row = col.row(align=True)
            row.prop(s, "take_path")
            row.operator("kinect_mocap.load_take", text="", icon='FILEBROWSER')
        if s.source != 'FILE':
            col.prop(s, "record_dir")
        col.prop(s, "user_id")
        col.prop(s, "mirrored")
        if s.status:
            layout.label(text=s.status, icon='ERROR' if s.status.startswith("Error") else 'INFO')


class KINECT_MOCAP_PT_capture(_Base, bpy.types.Panel):
    bl_label = "Capture"
    bl_parent_id = "KINECT_MOCAP_PT_main"

    def draw(self, context):
        s = context.scene.kinect_mocap
        layout = self.layout
        layout.use_property_split = True
        layout.prop(s, "live_filter")
        layout.prop(s, "limits")   # the live solve uses them too (the same setting as the Take panel's)
        layout.prop(s, "armature")
        row = layout.row(align=True)
        row.scale_y = 1.4
        if s.is_capturing:
            row.operator("kinect_mocap.stop", icon='PAUSE')
            layout.label(text=f"{s.frames_received} frames received")
        else:
            row.enabled = s.source != 'FILE'
            row.operator("kinect_mocap.capture", icon='REC')


class KINECT_MOCAP_PT_take(_Base, bpy.types.Panel):
    bl_label = "Take"
    bl_parent_id = "KINECT_MOCAP_PT_main"

    def draw(self, context):
        s = context.scene.kinect_mocap
        layout = self.layout
        layout.use_property_split = True
        layout.operator("kinect_mocap.load_take", icon='FILE_FOLDER')
        layout.prop(s, "bake_filter")
        layout.prop(s, "limits")
        layout.prop(s, "fps")
        col = layout.column(align=True)
        col.operator("kinect_mocap.build_armature", icon='ARMATURE_DATA')
        col.operator("kinect_mocap.bake", icon='ACTION')
        row = layout.row(align=True)
        row.operator("kinect_mocap.export", text="Export BVH", icon='EXPORT').format = 'BVH'
        row.operator("kinect_mocap.export", text="Export FBX", icon='EXPORT').format = 'FBX'


class KINECT_MOCAP_PT_viewer(_Base, bpy.types.Panel):
    bl_label = "Viewer"
    bl_parent_id = "KINECT_MOCAP_PT_main"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        s = context.scene.kinect_mocap
        layout = self.layout
        layout.use_property_split = True
        layout.prop(s, "background")
        layout.prop(s, "show_skeleton")
        layout.prop(s, "show_axes")


def rigging_panel(draw_panel):
    """The Rigging sub-panel, drawn by the rigging module's ``draw_panel(layout, context)``."""

    class KINECT_MOCAP_PT_rigging(_Base, bpy.types.Panel):
        bl_label = "Rigging"
        bl_parent_id = "KINECT_MOCAP_PT_main"

        def draw(self, context):
            draw_panel(self.layout, context)

    return KINECT_MOCAP_PT_rigging


CLASSES = (KINECT_MOCAP_PT_main, KINECT_MOCAP_PT_capture, KINECT_MOCAP_PT_take, KINECT_MOCAP_PT_viewer)

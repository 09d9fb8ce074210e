"""Scene settings of the Kinect Mocap panel (``scene.kinect_mocap``)."""

import os

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty,
                       StringProperty)

_filter_items_cache: list = []


def filter_items(_self=None, _context=None):
    """(identifier, name, description) for every filter, read from the registry once.

    Blender keeps only the strings of the list returned last, so the list lives in a module global.
    """
    if not _filter_items_cache:
        from ..core import pipeline
        descriptions = pipeline.filter_descriptions()
        for name in pipeline.filter_names():
            label = name.replace("_", " ").title() if name != "none" else "None (raw)"
            _filter_items_cache.append((name, label, descriptions.get(name, name)))
    return _filter_items_cache


def _filter_index(name: str) -> int:
    """Dynamic enums take their default as an index into the items."""
    names = [item[0] for item in filter_items()]
    return names.index(name) if name in names else 0


def _default_live_filter() -> str:
    from ..core import filters
    return getattr(filters, "DEFAULT_LIVE_FILTER", "none")


def _default_bake_filter() -> str:
    from ..core import pipeline
    return pipeline.default_bake_filter()


def _is_armature(_self, obj):
    return obj.type == 'ARMATURE'


class KinectMocapSettings(bpy.types.PropertyGroup):
    source: EnumProperty(
        name="Source",
        items=(('HELPER', "Capture helper", "Stream from the native capture helper on this machine"),
               ('NETWORK', "Host:port", "Stream from a helper or a take replay at host:port"),
               ('FILE', "Take / skeleton file", "A recorded take or an importable skeleton file"),
               ('TRACKER', "Open tracker", "The open skeleton tracker (MediaPipe, lifted by depth; no NiTE2) on "
                                          "a depth camera, an .oni, a webcam or video file, or an RGB-D folder")),
        default='HELPER')
    tracker_source: StringProperty(
        name="Tracker source", default="any", subtype='FILE_PATH',
        description="What the open tracker reads: an OpenNI2 device URI or 'any', an .oni recording, a webcam "
                    "index (0, 1...), a video file, or a TUM RGB-D folder (rgb.txt, depth.txt, camera.json)")
    tracker_python: StringProperty(
        name="Tracker Python", subtype='FILE_PATH', default=os.environ.get("KINECT_MOCAP_TRACKER_PYTHON", ""),
        description="A CPython 3.11/3.12 with mediapipe==0.10.21 installed (see the README's tracker section). "
                    "Empty: $KINECT_MOCAP_TRACKER_PYTHON, then this checkout's .venv")
    tracker_monocular: BoolProperty(name="Colour only", default=False,
                                    description="Ignore depth even where the source has it (monocular tracking)")
    device: StringProperty(name="Device", default="any",
                           description="OpenNI2 device URI ('any' for the first sensor, 'Dummy' for OpenNI2's "
                                       "test device) or the path of an .oni recording")
    nite_path: StringProperty(name="NiTE2 library", subtype='FILE_PATH',
                              default=os.environ.get("KINECT_MOCAP_NITE2", ""),
                              description="Path of libNiTE2.so (NiTE2 is not bundled: it is proprietary). "
                                          "Empty: depth previews only, no skeleton")
    host: StringProperty(name="Host", default="127.0.0.1", description="Host of the skeleton stream")
    port: IntProperty(name="Port", default=7878, min=1, max=65535, description="TCP port of the stream")
    take_path: StringProperty(name="Take", subtype='FILE_PATH',
                              description="Take (.kmt) or skeleton file (CSV, MSRC-12, UTKinect, Kinect v2 JSON)")
    record_dir: StringProperty(name="Record to", subtype='DIR_PATH', default="//takes/",
                               description="Folder live captures are recorded into (every frame, as a take)")
    user_id: IntProperty(name="User", default=-1, min=-1,
                         description="Tracked user to use (-1: the one seen in most frames)")
    mirrored: BoolProperty(name="Mirrored source", default=False,
                           description="The stream is mirrored (selfie view): left and right swapped")

    live_filter: EnumProperty(name="Live filter", items=filter_items,
                              default=_filter_index(_default_live_filter()),
                              description="Smoothing applied frame by frame while capturing")
    bake_filter: EnumProperty(name="Bake filter", items=filter_items,
                              default=_filter_index(_default_bake_filter()),
                              description="Smoothing applied to the whole take before baking")
    limits: EnumProperty(
        name="Joint limits",
        items=(('anatomical', "Anatomical", "Published normal ranges of motion (with a margin): catch tracker "
                                            "glitches, never shape real motion (the default)"),
               ('thesis', "Thesis Table 1", "The thesis's DOF limits (ASF Table 1), measured from the take's neutral"),
               ('off', "Off", "No joint limits")),
        default='anatomical',
        description="Joint limits the solver clamps each bone's rotation to")

    @property
    def use_limits(self) -> str:
        """The limits preset, under the name the operators have always passed to the pipeline."""
        return self.limits
    fps: FloatProperty(name="FPS", default=0.0, min=0.0, max=240.0,
                       description="Frame rate of the baked action (0: the take's own rate)")

    armature: PointerProperty(name="Armature", type=bpy.types.Object, poll=_is_armature,
                              description="Capture armature to drive, bake onto and export")
    export_path: StringProperty(name="Export", subtype='FILE_PATH', default="//mocap.bvh",
                                description="Where Export BVH / FBX writes (extension replaced)")

    background: EnumProperty(
        name="Background",
        items=(('NONE', "None", "No sensor image behind the skeleton"),
               ('DEPTH', "Depth", "The depth image, as a grey ramp, behind the skeleton"),
               ('COLOR', "Colour", "The colour image behind the skeleton")),
        default='NONE', update=lambda self, context: _viewer_changed(context))
    show_skeleton: BoolProperty(name="Skeleton overlay", default=True,
                                update=lambda self, context: _viewer_changed(context),
                                description="Draw the measured joints and bones over the viewport")
    show_axes: BoolProperty(name="Axes overlay", default=False,
                            update=lambda self, context: _viewer_changed(context),
                            description="Draw each bone's local axes (X red, Y green, Z blue)")

    # Status, written by the operators and shown in the panel.
    is_capturing: BoolProperty(default=False, options={'SKIP_SAVE'})
    status: StringProperty(default="", options={'SKIP_SAVE'})
    frames_received: IntProperty(default=0, options={'SKIP_SAVE'})


def _viewer_changed(context):
    from . import viewer
    viewer.sync(context)


CLASSES = (KinectMocapSettings,)


def migrate_old_settings(scenes) -> int:
    """Files saved before the limits became a preset hold the old on/off box as a bare ID property
    (``use_limits``); one saved with it off would otherwise open as anatomical without a word.
    Returns how many scenes were changed."""
    changed = 0
    for scene in scenes:
        settings = getattr(scene, "kinect_mocap", None)
        if settings is None or "use_limits" not in settings.keys():
            continue
        if not settings["use_limits"]:
            settings.limits = 'off'
            changed += 1
        del settings["use_limits"]
    return changed


@bpy.app.handlers.persistent
def _migrate_on_load(_dummy=None) -> None:
    if migrate_old_settings(bpy.data.scenes):
        print("Kinect Mocap: a file saved with joint limits off: Joint limits set to Off", flush=True)


def register_properties() -> None:
    bpy.types.Scene.kinect_mocap = PointerProperty(type=KinectMocapSettings)
    if _migrate_on_load not in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.append(_migrate_on_load)


def unregister_properties() -> None:
    if _migrate_on_load in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_migrate_on_load)
    del bpy.types.Scene.kinect_mocap

"""Kinect Mocap: markerless motion capture from one depth camera, in Blender.

Registration only; bpy is imported lazily so the pure layers (core, capture, rig) import anywhere.
"""


def register():
    from .blender import registration
    registration.register()


def unregister():
    from .blender import registration
    registration.unregister()

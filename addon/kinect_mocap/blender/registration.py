"""Register every class of the add-on: properties, operators, panels (and the rigging module's,
when it is present)."""
from __future__ import annotations

import importlib
import sys

import bpy

from . import ops_bake, ops_capture, panel, props, retarget_ui, session_panel, viewer

_registered: list = []


def _rigging_module():
    """``ops_rig`` when it can be imported. Rigging needs scipy (from the bundled wheel); when that
    is unavailable the capture side still registers, and the reason is printed once."""
    try:
        return importlib.import_module(f"{__package__}.ops_rig")
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.endswith("ops_rig"):
            return None
        print(f"Kinect Mocap: rigging disabled: {exc}", file=sys.stderr)
        return None


def classes() -> list:
    found = list(props.CLASSES) + list(ops_bake.CLASSES) + list(ops_capture.CLASSES) + list(panel.CLASSES)
    found += list(retarget_ui.CLASSES)
    found += list(session_panel.CLASSES)
    rig = _rigging_module()
    if rig is not None:
        found += list(getattr(rig, "CLASSES", ()))
        if hasattr(rig, "draw_panel"):
            found.append(panel.rigging_panel(rig.draw_panel))
    return found


def register() -> None:
    # Registering twice (a script reload, an add-on re-enabled without a restart) starts over
    # instead of failing half-way with some classes in and some out.
    if _registered:
        unregister()
    for cls in classes():
        if getattr(cls, "is_registered", False):
            bpy.utils.unregister_class(cls)
        bpy.utils.register_class(cls)
        _registered.append(cls)
    props.register_properties()
    retarget_ui.register_properties()
    session_panel.register_properties()
    viewer.register()


def unregister() -> None:
    viewer.unregister()
    retarget_ui.unregister_properties()
    session_panel.unregister_properties()
    props.unregister_properties()
    for cls in reversed(_registered):
        bpy.utils.unregister_class(cls)
    _registered.clear()

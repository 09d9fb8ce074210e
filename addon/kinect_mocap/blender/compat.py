"""Every Blender-version difference the add-on meets, detected by feature, in one place.

The extension runs on Blender 4.2 LTS to 5.x. What changes across that range, and how it is told apart
(by asking Blender's RNA what exists, never by comparing ``bpy.app.version``):

- Actions: 4.2 and 4.3 have ``action.fcurves`` (legacy). 4.4 introduced layered actions (action -> layer
  -> keyframe strip -> channelbag per slot -> F-curves) and kept ``action.fcurves`` as a proxy; 5.0
  removed the proxy. Detected by ``Action.layers``.
- F-curve groups: ``ActionChannelbagFCurves.new`` takes ``group_name`` only from 5.0; on 4.4/4.5 the
  group is made with ``channelbag.groups.new`` and assigned to ``FCurve.group``. Detected by the RNA
  parameters of ``new``. Legacy actions take ``action_group``.
- Slots: ``Action.slots`` and ``AnimData.action_slot`` exist with layered actions.
- Extensions: ``bpy.ops.extensions.package_install_files`` (4.2+); the user repository of a factory
  setup is ``user_default``; an enabled extension's module is ``bl_ext.<repo>.<id>``.
"""
from __future__ import annotations

import functools

import bpy

ADDON_ID = "kinect_mocap"
USER_REPO = "user_default"


def is_layered(action) -> bool:
    """``action`` is read through layers/channelbags (a 4.4+ action; every action on 5.0+)."""
    return hasattr(action, "layers")


@functools.lru_cache(maxsize=None)
def _function_parameters(type_name: str, function: str) -> frozenset:
    rna_type = getattr(bpy.types, type_name, None)
    if rna_type is None or function not in rna_type.bl_rna.functions:
        return frozenset()
    return frozenset(p.identifier for p in rna_type.bl_rna.functions[function].parameters)


def channelbag_fcurves_take_group_name() -> bool:
    """``channelbag.fcurves.new(..., group_name=...)`` exists (Blender 5.0+)."""
    return "group_name" in _function_parameters("ActionChannelbagFCurves", "new")


def new_channelbag(action, obj, layer_name: str = "Kinect Mocap"):
    """A fresh slot for ``obj`` assigned to it, and the channelbag of a new keyframe strip for that slot;
    ``None`` on a legacy action (its F-curves live on the action itself)."""
    if not is_layered(action):
        return None
    slot = action.slots.new(id_type='OBJECT', name=obj.name)
    obj.animation_data.action_slot = slot
    layer = action.layers.new(layer_name)
    strip = layer.strips.new(type='KEYFRAME')
    return strip.channelbag(slot, ensure=True)


def new_fcurve(action, channelbag, data_path: str, index: int, group: str):
    """A new F-curve in ``group`` (created when missing), on whichever API the action has."""
    if channelbag is None:
        return action.fcurves.new(data_path, index=index, action_group=group)
    if channelbag_fcurves_take_group_name():
        return channelbag.fcurves.new(data_path, index=index, group_name=group)
    fcurve = channelbag.fcurves.new(data_path, index=index)
    found = channelbag.groups.get(group)
    fcurve.group = found if found is not None else channelbag.groups.new(group)
    return fcurve


def action_fcurves(action, obj=None) -> list:
    """The F-curves of ``action``: on a layered action those of the slot ``obj`` uses (every slot's
    when ``obj`` is None or has no slot)."""
    if not is_layered(action):
        return list(action.fcurves)
    slot = None
    if obj is not None and obj.animation_data is not None:
        slot = getattr(obj.animation_data, "action_slot", None)
    curves = []
    for layer in action.layers:
        for strip in layer.strips:
            for bag in getattr(strip, "channelbags", ()):
                if slot is None or bag.slot == slot:
                    curves.extend(bag.fcurves)
    return curves


def extension_module_name(repo: str = USER_REPO, addon_id: str = ADDON_ID) -> str:
    """The module an installed, enabled extension is imported as."""
    return f"bl_ext.{repo}.{addon_id}"


def install_extension_files(filepath: str, repo: str = USER_REPO, enable: bool = True) -> set:
    """Install an extension zip from disk (Blender's *Install from Disk*), enabling it when asked."""
    op = bpy.ops.extensions.package_install_files
    accepted = {p.identifier for p in op.get_rna_type().properties}
    kwargs = {"filepath": str(filepath), "repo": repo}
    if "enable_on_install" in accepted:
        kwargs["enable_on_install"] = enable
    return op(**kwargs)

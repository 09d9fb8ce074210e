"""Moving rigging data between Blender objects and the pure ``rig`` package.

Everything is read and written in *world* space: the embedding and the skin attachment see the
character as the user sees it, whatever its object transform, and an armature built at the world
origin drives the mesh correctly because the Armature modifier composes both objects' transforms.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import bpy
import numpy as np

from ..core import joints

DIFF_ATTRIBUTE = "kinect_mocap_weight_difference"   # colour attribute: per-vertex L1 / 2 as red
DIFF_GROUP = "weight difference"                    # the same value as a vertex group
COMPARE_PREFIX = "kinect_mocap_compare_"            # object custom properties holding the figures


def mesh_arrays(obj, world: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Vertex positions (V,3) and Blender's own triangulation (T,3) of a mesh object."""
    me = obj.data
    n = len(me.vertices)
    co = np.empty(n * 3, np.float64)
    me.vertices.foreach_get("co", co)
    co = co.reshape(n, 3)
    if world:
        m = np.array(obj.matrix_world)
        co = co @ m[:3, :3].T + m[:3, 3]
    me.calc_loop_triangles()
    t = np.empty(len(me.loop_triangles) * 3, np.int64)
    me.loop_triangles.foreach_get("vertices", t)
    return co, t.reshape(-1, 3)


def deform_bones(arm_obj) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Names, world-space heads and tails of the armature's deforming bones, at rest."""
    m = np.array(arm_obj.matrix_world)
    bones = [b for b in arm_obj.data.bones if b.use_deform]
    if not bones:
        raise ValueError(f"armature {arm_obj.name!r} has no deforming bones")
    heads = np.array([b.head_local for b in bones], float) @ m[:3, :3].T + m[:3, 3]
    tails = np.array([b.tail_local for b in bones], float) @ m[:3, :3].T + m[:3, 3]
    return [b.name for b in bones], heads, tails


def read_weights(obj, names) -> np.ndarray:
    """(V,B) weights of the vertex groups named ``names`` (0 where a group or entry is absent)."""
    col = {}
    for j, name in enumerate(names):
        g = obj.vertex_groups.get(name)
        if g is not None:
            col[g.index] = j
    w = np.zeros((len(obj.data.vertices), len(names)), np.float32)
    for v in obj.data.vertices:
        for g in v.groups:
            j = col.get(g.group)
            if j is not None:
                w[v.index, j] = g.weight
    return w


STAGING_PREFIX = ".kinect_mocap_new."


def stage_weights(obj, names, matrix) -> list:
    """Write the columns of ``matrix`` (V,B) into new vertex groups under temporary names; the
    mesh's own groups are not touched yet. Returns what :func:`commit_weights` swaps in."""
    import scipy.sparse as sp
    m = sp.csc_matrix(matrix)
    staged = []
    try:
        for j, name in enumerate(names):
            group = obj.vertex_groups.new(name=STAGING_PREFIX + name)
            staged.append((name, group.name))
            start, end = m.indptr[j], m.indptr[j + 1]
            rows = m.indices[start:end]
            vals = m.data[start:end]
            # exact 1.0 (the bulk of a limb) goes in one call, the blends one by one
            ones = vals >= 1.0 - 1e-7
            if ones.any():
                group.add(rows[ones].tolist(), 1.0, 'REPLACE')
            for r, w in zip(rows[~ones].tolist(), vals[~ones].tolist()):
                group.add([r], w, 'REPLACE')
    except BaseException:
        discard_weights(obj, staged)
        raise
    return staged


def discard_weights(obj, staged) -> None:
    for _, temp in staged:
        g = obj.vertex_groups.get(temp)
        if g is not None:
            obj.vertex_groups.remove(g)


def commit_weights(obj, staged) -> None:
    """Replace the groups named after the bones by the staged ones (removals and renames only)."""
    for name, temp in staged:
        old = obj.vertex_groups.get(name)
        if old is not None:
            obj.vertex_groups.remove(old)
        obj.vertex_groups[temp].name = name


def write_weights(obj, names, matrix) -> None:
    """Replace the vertex groups named ``names`` with the columns of ``matrix`` (V,B, sparse or
    dense); other groups are left alone, and if writing fails the old groups are still there."""
    commit_weights(obj, stage_weights(obj, names, matrix))


def bind(mesh_obj, arm_obj) -> None:
    """Parent the mesh to the armature (keeping its world transform) with one Armature modifier."""
    world = mesh_obj.matrix_world.copy()
    mesh_obj.parent = arm_obj
    mesh_obj.parent_type = 'OBJECT'
    mesh_obj.matrix_parent_inverse = arm_obj.matrix_world.inverted()
    mesh_obj.matrix_world = world
    mods = [m for m in mesh_obj.modifiers if m.type == 'ARMATURE']
    mod = mods[0] if mods else mesh_obj.modifiers.new("Armature", 'ARMATURE')
    for extra in mods[1:]:
        mesh_obj.modifiers.remove(extra)
    mod.object = arm_obj
    mod.use_vertex_groups = True
    mod.use_bone_envelopes = False


def armature_from_segments(name, bone_names, heads, tails, parents=None, deform=None):
    """A new armature object at the world origin with one bone per (head, tail) in world space;
    ``parents`` names each bone's parent ('' or None for a root), ``deform`` flags the deforming
    ones (all by default). For ground-truth skeletons and tests: no rolls are imposed."""
    context = bpy.context
    data = bpy.data.armatures.new(name)
    arm = bpy.data.objects.new(name, data)
    context.scene.collection.objects.link(arm)
    previous = context.view_layer.objects.active
    context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode='EDIT')
    try:
        edit = {}
        for bone, h, t in zip(bone_names, np.asarray(heads, float), np.asarray(tails, float)):
            eb = data.edit_bones.new(bone)
            eb.head, eb.tail = h, t
            edit[bone] = eb
        for bone, parent in zip(bone_names, parents or [None] * len(bone_names)):
            if parent:
                edit[bone].parent = edit[parent]
    finally:
        bpy.ops.object.mode_set(mode='OBJECT')
        if previous is not None:
            context.view_layer.objects.active = previous
    for bone, flag in zip(bone_names, deform if deform is not None else [True] * len(bone_names)):
        data.bones[bone].use_deform = bool(flag)
    return arm


def armature_of(mesh_obj):
    """The armature already driving the mesh (modifier first, then parent), or None."""
    for m in mesh_obj.modifiers:
        if m.type == 'ARMATURE' and m.object is not None:
            return m.object
    if mesh_obj.parent is not None and mesh_obj.parent.type == 'ARMATURE':
        return mesh_obj.parent
    return None


@dataclass
class CaptureFit:
    """The duck type ``blender.armature.build_armature`` expects, from 15 joint positions."""
    bone_names: tuple
    rest_heads: np.ndarray
    rest_tails: np.ndarray
    rest_frames: np.ndarray


def capture_fit(joint_positions, heads=None, tails=None) -> CaptureFit:
    """The capture armature's rest pose from (15,3) world-space joint positions (bones as
    :func:`rig.attach.capture_bones` lays them out unless ``heads``/``tails`` (18,3) are given),
    rest frames from each bone's own direction."""
    from ..rig.attach import capture_bones
    names, h, t = capture_bones(joint_positions)
    heads = h if heads is None else np.asarray(heads, float)
    tails = t if tails is None else np.asarray(tails, float)
    frames = []
    for i, b in enumerate(joints.BONES):
        d = tails[i] - heads[i]
        if np.linalg.norm(d) < 1e-9:
            d = np.asarray(b.rest_direction, float)
        d = d / np.linalg.norm(d)
        hint = np.asarray(b.z_hint, float)
        if abs(float(np.dot(d, hint))) > 0.99:     # the hint along the bone: any perpendicular
            hint = joints.FORWARD if abs(d[1]) < 0.9 else joints.UP
        frames.append(joints.rest_frame(d, hint))
    return CaptureFit(names, heads, tails, np.array(frames))


def blender_auto_weights(mesh_obj, arm_obj, names) -> tuple[np.ndarray, float, str | None]:
    """Blender's Automatic Weights (bone heat) on a temporary copy of the mesh: ``(weights (V,B)
    for ``names``, seconds, Blender's error or None)``. The copy is removed; nothing else changes."""
    context = bpy.context
    data = mesh_obj.data.copy()
    copy = bpy.data.objects.new(mesh_obj.name + ".blender_heat", data)
    copy.matrix_world = mesh_obj.matrix_world.copy()
    context.scene.collection.objects.link(copy)
    copy.vertex_groups.clear()
    prev_active = context.view_layer.objects.active
    prev_selected = [o for o in context.view_layer.objects if o.select_get()]
    error = None
    try:
        for o in prev_selected:
            o.select_set(False)
        copy.select_set(True)
        arm_obj.select_set(True)
        context.view_layer.objects.active = arm_obj
        t0 = time.perf_counter()
        try:
            result = bpy.ops.object.parent_set(type='ARMATURE_AUTO')
            if 'FINISHED' not in result:
                error = f"parent_set returned {sorted(result)}"
        except RuntimeError as exc:       # Blender reports its heat failures as operator errors
            error = str(exc).strip()
        seconds = time.perf_counter() - t0
        w = read_weights(copy, names)
        # Blender reports a failed solve as a warning on the console only; name it here
        if error is None and len(w) and not (w.sum(1) > 0).any():
            error = "Bone Heat Weighting failed: every vertex left unweighted"
    finally:
        bpy.data.objects.remove(copy, do_unlink=True)
        if data.users == 0:
            bpy.data.meshes.remove(data)
        for o in context.view_layer.objects:
            o.select_set(o in prev_selected)
        context.view_layer.objects.active = prev_active
    return w, seconds, error


def write_difference(obj, diff) -> None:
    """Per-vertex difference in [0,1] as a colour attribute (red = differs) and a vertex group."""
    diff = np.clip(np.asarray(diff, float), 0.0, 1.0)
    me = obj.data
    attr = me.color_attributes.get(DIFF_ATTRIBUTE)
    if attr is not None and (attr.domain != 'POINT' or attr.data_type != 'FLOAT_COLOR'):
        me.color_attributes.remove(attr)
        attr = None
    if attr is None:
        attr = me.color_attributes.new(DIFF_ATTRIBUTE, 'FLOAT_COLOR', 'POINT')
    rgba = np.stack([diff, 1.0 - diff, 1.0 - diff, np.ones_like(diff)], 1).astype(np.float32)
    attr.data.foreach_set("color", rgba.ravel())
    me.color_attributes.active_color = attr
    old = obj.vertex_groups.get(DIFF_GROUP)
    if old is not None:
        obj.vertex_groups.remove(old)
    group = obj.vertex_groups.new(name=DIFF_GROUP)
    # quantise to 1/256 so the group is written in at most 256 calls
    q = np.round(diff * 255).astype(int)
    for level in np.unique(q):
        if level == 0:
            continue
        group.add(np.flatnonzero(q == level).tolist(), level / 255.0, 'REPLACE')
    # The difference group must never deform: the Armature modifier ignores groups without a bone.


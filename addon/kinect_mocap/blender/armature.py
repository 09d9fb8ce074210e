"""Build the capture armature from a fitted skeleton.

Each edit bone's matrix is set from the fit's rest frame, so Blender's bone axes are exactly the
axes the solver expresses its local rotations in: a solved quaternion goes into
``pose_bone.rotation_quaternion`` with no conversion.
"""
from __future__ import annotations

import bpy
import numpy as np
from mathutils import Matrix

from ..core import joints
from ..core.solve import LENGTH_CHANNEL_BONES

ARMATURE_TAG = "kinect_mocap_armature"  # custom property marking objects this add-on built


def _rest_matrix(frame_3x3: np.ndarray, head: np.ndarray) -> Matrix:
    m = np.eye(4)
    m[:3, :3] = frame_3x3
    m[:3, 3] = head
    return Matrix(m.tolist())


def _check_fit(fit) -> None:
    names = tuple(fit.bone_names)
    expected = tuple(b.name for b in joints.BONES)
    if names != expected:
        raise ValueError(f"skeleton fit has bones {names}, expected the capture tree {expected}")
    for label in ("rest_heads", "rest_tails", "rest_frames"):
        if not np.isfinite(np.asarray(getattr(fit, label))).all():
            raise ValueError(f"skeleton fit has non-finite {label}")


def build_armature(fit, name: str = "KinectMocap", collection=None) -> bpy.types.Object:
    """A new armature object whose bones are ``joints.BONES`` at the fitted rest pose.

    ``collection`` defaults to the active scene's collection. The object is left active and selected
    in Object mode, every pose bone in QUATERNION rotation mode.
    """
    _check_fit(fit)
    context = bpy.context
    collection = collection or context.scene.collection
    heads = np.asarray(fit.rest_heads, float)
    tails = np.asarray(fit.rest_tails, float)
    frames = np.asarray(fit.rest_frames, float)

    data = bpy.data.armatures.new(name)
    data.display_type = 'OCTAHEDRAL'
    obj = bpy.data.objects.new(name, data)
    obj[ARMATURE_TAG] = 1
    obj.show_in_front = True
    collection.objects.link(obj)

    if context.object is not None and context.object.mode != 'OBJECT':
        bpy.ops.object.mode_set(mode='OBJECT')
    for other in context.view_layer.objects:
        other.select_set(False)
    context.view_layer.objects.active = obj
    obj.select_set(True)

    bpy.ops.object.mode_set(mode='EDIT')
    try:
        edit_bones = {}
        for i, bone in enumerate(joints.BONES):
            eb = data.edit_bones.new(bone.name)
            eb.head = heads[i]
            eb.tail = tails[i]
            # Setting the matrix keeps the length and derives roll, so the bone's X/Z are the fit's.
            eb.matrix = _rest_matrix(frames[i], heads[i])
            edit_bones[bone.name] = eb
        for bone in joints.BONES:
            if bone.parent is not None:
                eb = edit_bones[bone.name]
                eb.parent = edit_bones[bone.parent]
                # A bone with a length channel moves its head: Blender ignores a connected
                # bone's location, so it is not connected (solve.LENGTH_CHANNEL_BONES).
                eb.use_connect = bone.connected and bone.name not in LENGTH_CHANNEL_BONES
    finally:
        bpy.ops.object.mode_set(mode='OBJECT')

    for pb in obj.pose.bones:
        pb.rotation_mode = 'QUATERNION'
    return obj


def bone_order(obj, bone_names) -> np.ndarray:
    """Index into ``bone_names`` for each of ``obj.pose.bones`` in their own order (for foreach_set);
    -1 for a pose bone the motion does not drive (a rig's extra bones keep their rest pose)."""
    index = {n: i for i, n in enumerate(bone_names)}
    return np.array([index.get(pb.name, -1) for pb in obj.pose.bones], dtype=np.int64)


def length_axes(obj, bone_names) -> np.ndarray:
    """(N, 3) per named bone, its parent's rest Y in the bone's own rest axes: the pose-bone
    ``location`` per metre of a ``Motion.stretch`` (zero for a root, a connected or a missing bone)."""
    out = np.zeros((len(bone_names), 3))
    for i, name in enumerate(bone_names):
        bone = obj.data.bones.get(name)
        if bone is None or bone.parent is None or bone.use_connect:
            continue
        own = np.array(bone.matrix_local)[:3, :3]
        parent = np.array(bone.parent.matrix_local)[:3, :3]
        out[i] = own.T @ parent[:, 1]
    return out


def is_capture_armature(obj) -> bool:
    if obj is None or obj.type != 'ARMATURE':
        return False
    names = {b.name for b in obj.data.bones}
    return all(b.name in names for b in joints.BONES)


def bone_mesh(arm_obj, name: str | None = None, width: float = 0.12, collection=None):
    """A mesh of one octahedron per bone, skinned 1:1 to its bone with an Armature modifier.

    Workbench (and any renderer) does not draw armature bones; this stand-in renders the skeleton
    and follows every pose and action of ``arm_obj``.
    """
    collection = collection or bpy.context.scene.collection
    verts, faces, groups = [], [], []
    for bone in arm_obj.data.bones:
        m = np.array(bone.matrix_local)
        head, axes = m[:3, 3], m[:3, :3]
        length = bone.length
        w = width * length
        base = len(verts)
        mid = head + axes[:, 1] * 0.2 * length
        verts += [head, head + axes[:, 1] * length,
                  mid + axes[:, 0] * w, mid + axes[:, 2] * w, mid - axes[:, 0] * w, mid - axes[:, 2] * w]
        ring = [2, 3, 4, 5]
        for k in range(4):
            a, b = base + ring[k], base + ring[(k + 1) % 4]
            faces += [(base, b, a), (base + 1, a, b)]
        groups.append((bone.name, list(range(base, base + 6))))
    mesh = bpy.data.meshes.new(name or f"{arm_obj.name}_bones")
    mesh.from_pydata([tuple(v) for v in verts], [], faces)
    mesh.update()
    obj = bpy.data.objects.new(mesh.name, mesh)
    collection.objects.link(obj)
    obj.matrix_world = arm_obj.matrix_world.copy()
    for bone_name, indices in groups:
        obj.vertex_groups.new(name=bone_name).add(indices, 1.0, 'REPLACE')
    modifier = obj.modifiers.new("Armature", 'ARMATURE')
    modifier.object = arm_obj
    obj.parent = arm_obj
    obj.matrix_parent_inverse = arm_obj.matrix_world.inverted()
    return obj


def rest_pose(obj) -> tuple[np.ndarray, np.ndarray]:
    """Armature-space rest heads (B, 3) and rest frames (B, 3, 3) of ``joints.BONES`` in ``obj``:
    what ``pipeline.retarget_motion`` needs to drive an armature not built from the take's fit."""
    bones = [obj.data.bones[b.name] for b in joints.BONES]
    heads = np.array([b.head_local for b in bones], dtype=np.float64)
    frames = np.array([np.array(b.matrix_local)[:3, :3] for b in bones], dtype=np.float64)
    return heads, frames

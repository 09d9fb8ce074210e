"""The 15-joint capture skeleton, its bone tree, its rest pose, and the one coordinate mapping.

Everything downstream (takes, filters, solver, armature, rigging) indexes joints by the order of
``JOINTS``, which is NiTE2's ``nite::JointType`` order, so a joint index read from the wire is used as is.

Coordinate conventions, written down once
----------------------------------------
*Sensor space* (NiTE2 / OpenNI2 world): millimetres, X to the camera's right, Y up, Z away from the
camera (left-handed). For an unmirrored stream a performer facing the camera has the left hand at
larger X than the right hand.

*Blender space*: metres, right-handed, Z up. We map

    blender = (x, z, y) / 1000

so the camera sits on -Y looking along +Y (Blender's Front view), and a performer facing the camera
faces -Y with their left side at +X: the orientation Blender's own characters (Rigify, MakeHuman) use.
A mirrored source (NiTE's mirror mode, a selfie camera) negates sensor X first; that is a property of
the source (``mirrored=True``), not a second convention.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

JOINTS: tuple[str, ...] = (
    "HEAD", "NECK",
    "LEFT_SHOULDER", "RIGHT_SHOULDER",
    "LEFT_ELBOW", "RIGHT_ELBOW",
    "LEFT_HAND", "RIGHT_HAND",
    "TORSO",
    "LEFT_HIP", "RIGHT_HIP",
    "LEFT_KNEE", "RIGHT_KNEE",
    "LEFT_FOOT", "RIGHT_FOOT",
)
JOINT_COUNT = len(JOINTS)
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINTS)}

HEAD, NECK, L_SHOULDER, R_SHOULDER, L_ELBOW, R_ELBOW, L_HAND, R_HAND, TORSO, \
    L_HIP, R_HIP, L_KNEE, R_KNEE, L_FOOT, R_FOOT = range(JOINT_COUNT)

# The joint each joint is mirrored onto (left <-> right), for symmetric fitting and mirrored sources.
MIRROR_JOINT: tuple[int, ...] = tuple(
    JOINT_INDEX[n.replace("LEFT_", "#").replace("RIGHT_", "LEFT_").replace("#", "RIGHT_")]
    for n in JOINTS
)

# Blender-space unit vectors of the rest pose's anatomical directions (performer faces -Y).
UP = np.array([0.0, 0.0, 1.0])
DOWN = -UP
LEFT = np.array([1.0, 0.0, 0.0])      # the performer's left
RIGHT = -LEFT
FORWARD = np.array([0.0, -1.0, 0.0])  # where the performer faces: toward the camera


@dataclass(frozen=True)
class Bone:
    """One bone of the capture armature.

    ``head``/``tail`` are joint indices, or -1 for a point that is not one of the 15 joints:
    the PELVIS head is the mid-point of the hips; the tail of a leaf bone (HEAD, hands, feet) is
    its head plus ``rest_direction`` times a length derived from its parent.
    The bone is named after the joint at its head, so a BVH exported from the armature names its
    joints exactly like the 15 NiTE joints (PELVIS and the clavicles are the extra joints).
    """
    name: str
    parent: str | None
    head: int
    tail: int
    rest_direction: tuple[float, float, float]
    # Blender bone-space Z of the rest frame before orthogonalisation (Y is the bone direction).
    z_hint: tuple[float, float, float]
    connected: bool
    side: str  # "L", "R" or "C"


PELVIS_HEAD = -1  # the hips' mid-point
LEAF = -1

_F = tuple(FORWARD)
_U = tuple(UP)
BONES: tuple[Bone, ...] = (
    Bone("PELVIS", None, PELVIS_HEAD, TORSO, _U, _F, False, "C"),
    Bone("TORSO", "PELVIS", TORSO, NECK, _U, _F, True, "C"),
    Bone("NECK", "TORSO", NECK, HEAD, _U, _F, True, "C"),
    Bone("HEAD", "NECK", HEAD, LEAF, _U, _F, True, "C"),
    Bone("LEFT_CLAVICLE", "TORSO", NECK, L_SHOULDER, tuple(LEFT), _F, False, "L"),
    Bone("LEFT_SHOULDER", "LEFT_CLAVICLE", L_SHOULDER, L_ELBOW, tuple(LEFT), _F, True, "L"),
    Bone("LEFT_ELBOW", "LEFT_SHOULDER", L_ELBOW, L_HAND, tuple(LEFT), _F, True, "L"),
    Bone("LEFT_HAND", "LEFT_ELBOW", L_HAND, LEAF, tuple(LEFT), _F, True, "L"),
    Bone("RIGHT_CLAVICLE", "TORSO", NECK, R_SHOULDER, tuple(RIGHT), _F, False, "R"),
    Bone("RIGHT_SHOULDER", "RIGHT_CLAVICLE", R_SHOULDER, R_ELBOW, tuple(RIGHT), _F, True, "R"),
    Bone("RIGHT_ELBOW", "RIGHT_SHOULDER", R_ELBOW, R_HAND, tuple(RIGHT), _F, True, "R"),
    Bone("RIGHT_HAND", "RIGHT_ELBOW", R_HAND, LEAF, tuple(RIGHT), _F, True, "R"),
    Bone("LEFT_HIP", "PELVIS", L_HIP, L_KNEE, tuple(DOWN), _F, False, "L"),
    Bone("LEFT_KNEE", "LEFT_HIP", L_KNEE, L_FOOT, tuple(DOWN), _F, True, "L"),
    Bone("LEFT_FOOT", "LEFT_KNEE", L_FOOT, LEAF, _F, _U, True, "L"),
    Bone("RIGHT_HIP", "PELVIS", R_HIP, R_KNEE, tuple(DOWN), _F, False, "R"),
    Bone("RIGHT_KNEE", "RIGHT_HIP", R_KNEE, R_FOOT, tuple(DOWN), _F, True, "R"),
    Bone("RIGHT_FOOT", "RIGHT_KNEE", R_FOOT, LEAF, _F, _U, True, "R"),
)
BONE_COUNT = len(BONES)
BONE_INDEX: dict[str, int] = {b.name: i for i, b in enumerate(BONES)}
BONE_PARENT: tuple[int, ...] = tuple(-1 if b.parent is None else BONE_INDEX[b.parent] for b in BONES)
ROOT_BONE = "PELVIS"


def rest_frame(direction, z_hint) -> np.ndarray:
    """Orthonormal 3x3 rest frame of a bone, columns (X, Y, Z) as Blender's bone axes: Y along the bone."""
    y = np.asarray(direction, float)
    y = y / np.linalg.norm(y)
    z = np.asarray(z_hint, float)
    z = z - y * (z @ y)
    z = z / np.linalg.norm(z)
    x = np.cross(y, z)
    return np.column_stack([x, y, z])


REST_FRAMES: np.ndarray = np.stack([rest_frame(b.rest_direction, b.z_hint) for b in BONES])


def nite_to_blender(points_mm, mirrored: bool = False) -> np.ndarray:
    """Sensor-space millimetres (..., 3) -> Blender-space metres (..., 3). NaNs pass through."""
    p = np.asarray(points_mm, dtype=np.float64)
    x = -p[..., 0] if mirrored else p[..., 0]
    return np.stack([x, p[..., 2], p[..., 1]], axis=-1) * 1e-3


def blender_to_nite(points_m, mirrored: bool = False) -> np.ndarray:
    """Inverse of :func:`nite_to_blender`."""
    p = np.asarray(points_m, dtype=np.float64) * 1e3
    x = -p[..., 0] if mirrored else p[..., 0]
    return np.stack([x, p[..., 2], p[..., 1]], axis=-1)


def nite_direction_to_blender(vectors, mirrored: bool = False) -> np.ndarray:
    """A direction (a floor normal, say) from sensor to Blender axes, without the unit change."""
    return nite_to_blender(vectors, mirrored) * 1e3


def pelvis_point(positions: np.ndarray) -> np.ndarray:
    """Mid-point of the hips, (..., 15, 3) -> (..., 3): the head of the PELVIS root bone."""
    return 0.5 * (positions[..., L_HIP, :] + positions[..., R_HIP, :])

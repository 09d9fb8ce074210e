"""The skeleton Pinocchio embeds: the add-on's capture skeleton (``core.joints.BONES``) as a joint tree.

Joints are the 15 NiTE joints (same indices as ``core.joints.JOINTS``), PELVIS (the hips' mid-point, head
of the root bone) and one TIP joint per leaf bone (head top, hand tips, toes), so every bone of
``joints.BONES`` has a joint at both ends. As in the paper's human skeleton, the tips are what the
embedding anchors at the extremities of the character and the degree-two joints (knees, elbows, wrists,
ankles, hips, shoulders, torso, skull base) are restored by splitting chains in the rest proportions.

Coordinates here are the *canonical frame*: X = the character's left, Y = its back (it faces -Y),
Z = up, the frame of ``core.joints`` (Blender). The rest pose has unit height (toes at 0, head top at 1).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core import joints as J

# Anthropometric proportions (fractions of standing height), after the segment table of Drillis &
# Contini as reproduced by Winter, "Biomechanics and Motor Control of Human Movement": hip joint 0.530,
# knee 0.285, ankle 0.039, shoulder 0.818, chin 0.870, biacromial width 0.259, upper arm 0.186, forearm
# 0.146, hand 0.108, foot length 0.152. The hip-joint centres are taken 0.11 H apart (the usual
# 17-20 cm of an adult) and the skull base a little above the chin.
PELVIS_Z = 0.530
NECK_Z = 0.818
SKULL_BASE_Z = 0.895
SHOULDER_HALF_WIDTH = 0.259 / 2
HIP_HALF_WIDTH = 0.055
UPPER_ARM, FOREARM, HAND = 0.186, 0.146, 0.108
KNEE_Z, ANKLE_Z = 0.285, 0.039
ANKLE_TO_TOE = 0.12
# The embedding's arms hang 35 degrees below horizontal: halfway between the T-pose of the capture rest
# frames and the arms-down poses characters are often modelled in (Pinocchio's demo character holds
# them about 60 degrees down), so an orientation tolerance of about 40 degrees covers both.
ARM_DROP_DEG = 35.0

TIP_NAMES = {"HEAD": "HEAD_TOP", "LEFT_HAND": "LEFT_HAND_TIP", "RIGHT_HAND": "RIGHT_HAND_TIP",
             "LEFT_FOOT": "LEFT_TOE", "RIGHT_FOOT": "RIGHT_TOE"}
PELVIS = J.JOINT_COUNT  # 15


@dataclass(frozen=True)
class ReducedSkeleton:
    """Joints of degree other than two, in embedding order (highest degree first, parents before
    children), and for each non-root one the chain of full-skeleton joints from its reduced parent."""
    joints: np.ndarray          # (R,) full-joint indices
    parent: np.ndarray          # (R,) reduced index of the parent, -1 for the root
    chains: tuple               # chains[r]: full-joint indices from parent's joint to r's joint
    chain_length: np.ndarray    # (R,) rest length of each chain (0 for the root)
    rest: np.ndarray            # (R,3) rest positions
    mirror: np.ndarray          # (R,) reduced index of the mirrored joint (itself on the centre line)
    foot: np.ndarray            # (R,) bool: rests on the ground
    degree: np.ndarray          # (R,) degree in the full skeleton


@dataclass(frozen=True)
class EmbeddingSkeleton:
    names: tuple
    parent: np.ndarray          # (S,) -1 for the root (PELVIS)
    rest: np.ndarray            # (S,3) canonical frame, unit height
    mirror: np.ndarray          # (S,)
    foot: np.ndarray            # (S,) bool
    reduced: ReducedSkeleton = field(repr=False)

    @property
    def size(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def degree(self) -> np.ndarray:
        deg = np.zeros(self.size, np.int64)
        for j, p in enumerate(self.parent):
            if p >= 0:
                deg[j] += 1
                deg[p] += 1
        return deg

    def path(self, a: int, b: int) -> list:
        """Joints on the tree path from a to b, both included."""
        def up(j):
            out = [j]
            while self.parent[out[-1]] >= 0:
                out.append(int(self.parent[out[-1]]))
            return out
        ua, ub = up(a), up(b)
        common = next(j for j in ua if j in ub)
        return ua[:ua.index(common) + 1] + ub[:ub.index(common)][::-1]

    def bone_segments(self):
        """(head joint, tail joint) of every bone of ``joints.BONES``, in that order."""
        out = []
        for bone in J.BONES:
            head = PELVIS if bone.head == J.PELVIS_HEAD else bone.head
            tail = self.index(TIP_NAMES[bone.name]) if bone.tail == J.LEAF else bone.tail
            out.append((head, tail))
        return out


def _rest_positions(names) -> np.ndarray:
    drop = np.radians(ARM_DROP_DEG)
    arm_dir = np.array([np.cos(drop), 0.0, -np.sin(drop)])
    pos = {}
    pos["PELVIS"] = np.array([0, 0, PELVIS_Z])
    pos["NECK"] = np.array([0, 0, NECK_Z])
    pos["TORSO"] = 0.5 * (pos["PELVIS"] + pos["NECK"])
    pos["HEAD"] = np.array([0, 0, SKULL_BASE_Z])
    pos["HEAD_TOP"] = np.array([0, 0, 1.0])
    for side, sx in (("LEFT", 1.0), ("RIGHT", -1.0)):
        mirror = np.array([sx, 1, 1])
        sh = np.array([SHOULDER_HALF_WIDTH, 0, NECK_Z - 0.01])
        pos[f"{side}_SHOULDER"] = sh * mirror
        pos[f"{side}_ELBOW"] = (sh + arm_dir * UPPER_ARM) * mirror
        pos[f"{side}_HAND"] = (sh + arm_dir * (UPPER_ARM + FOREARM)) * mirror
        pos[f"{side}_HAND_TIP"] = (sh + arm_dir * (UPPER_ARM + FOREARM + HAND)) * mirror
        pos[f"{side}_HIP"] = np.array([HIP_HALF_WIDTH, 0, PELVIS_Z]) * mirror
        pos[f"{side}_KNEE"] = np.array([HIP_HALF_WIDTH, 0, KNEE_Z]) * mirror
        pos[f"{side}_FOOT"] = np.array([HIP_HALF_WIDTH, 0, ANKLE_Z]) * mirror
        # the foot points forward (-Y) and slightly down to the toes resting on the ground
        pos[f"{side}_TOE"] = np.array([HIP_HALF_WIDTH, -ANKLE_TO_TOE, 0.0]) * mirror
    return np.stack([pos[n] for n in names]).astype(float)


def _mirror_name(n: str) -> str:
    return n.replace("LEFT_", "#").replace("RIGHT_", "LEFT_").replace("#", "RIGHT_")


def build_skeleton() -> EmbeddingSkeleton:
    names = list(J.JOINTS) + ["PELVIS"] + [TIP_NAMES[b.name] for b in J.BONES if b.tail == J.LEAF]
    idx = {n: i for i, n in enumerate(names)}
    parent = np.full(len(names), -1, np.int64)
    by_name = {b.name: b for b in J.BONES}

    def head_of(bone):
        return idx["PELVIS"] if bone.head == J.PELVIS_HEAD else bone.head

    def tail_of(bone):
        return idx[TIP_NAMES[bone.name]] if bone.tail == J.LEAF else bone.tail

    for bone in J.BONES:
        parent[tail_of(bone)] = head_of(bone)
        if bone.parent is not None:
            pb = by_name[bone.parent]
            if head_of(bone) not in (tail_of(pb), head_of(pb)):
                # a bone not connected to its parent hangs from the parent's head (the hips from PELVIS)
                parent[head_of(bone)] = head_of(pb)
    rest = _rest_positions(names)
    mirror = np.array([idx[_mirror_name(n)] for n in names])
    foot = np.array([n.endswith("_TOE") for n in names])
    sk = EmbeddingSkeleton(tuple(names), parent, rest, mirror, foot, reduced=None)  # type: ignore[arg-type]
    object.__setattr__(sk, "reduced", _reduce(sk))
    return sk


def _reduce(sk: EmbeddingSkeleton) -> ReducedSkeleton:
    deg = sk.degree()
    keep = [j for j in range(sk.size) if deg[j] != 2]
    # adjacency between kept joints: walk each kept joint's tree neighbours through degree-two joints
    nbrs = {j: [] for j in range(sk.size)}
    for j, p in enumerate(sk.parent):
        if p >= 0:
            nbrs[j].append(int(p))
            nbrs[int(p)].append(j)
    root = max(keep, key=lambda j: (deg[j], -j))
    order, parent, chains = [root], [-1], [np.array([root])]
    frontier = [root]
    while frontier:
        nxt = []
        for r in frontier:
            found = []
            for first in nbrs[r]:
                chain = [r, first]
                while deg[chain[-1]] == 2:
                    a, b = nbrs[chain[-1]]
                    chain.append(a if a != chain[-2] else b)
                if chain[-1] not in order:
                    found.append(chain)
            # higher-degree reduced joints are embedded first: they constrain the most chains
            for chain in sorted(found, key=lambda c: (-deg[c[-1]], c[-1])):
                order.append(chain[-1])
                parent.append(order.index(r))
                chains.append(np.array(chain))
                nxt.append(chain[-1])
        frontier = sorted(nxt, key=lambda j: (-deg[j], j))
    order_arr = np.array(order)
    length = np.array([np.linalg.norm(np.diff(sk.rest[c], axis=0), axis=1).sum() if len(c) > 1 else 0.0
                       for c in chains])
    pos = {j: k for k, j in enumerate(order)}
    return ReducedSkeleton(
        joints=order_arr, parent=np.array(parent), chains=tuple(chains), chain_length=length,
        rest=sk.rest[order_arr], mirror=np.array([pos[sk.mirror[j]] for j in order]),
        foot=sk.foot[order_arr], degree=deg[order_arr],
    )


SKELETON = build_skeleton()

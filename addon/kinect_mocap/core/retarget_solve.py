"""Retargeting a solved motion onto any humanoid armature: the maths, no bpy.

Rest-pose compensation, with no manual step. Each mapped capture bone c drives a *segment* of the
target: its mapped bone t and the bones between t and the bone mapped to c's next joint (Mixamo's
Spine, Spine1, Spine2 for TORSO; UE5's neck_01, neck_02 for NECK). A bone's direction is its
*chord*, head to the head of the next mapped bone, never its own Y axis, so rolls and imported
bones pointing along glTF's or FBX's odd axes do not matter. At rest the target chord u_t and the
capture chord u_c differ by the character's rest pose (A-pose arms, a relaxed arm, a bent spine);
S_c = swing(F u_t -> u_c) F takes one onto the other (F turns the character to face like the
performer). Posed, the segment takes the world rotation W = F^T D_c S_c (D_c the captured bone's
rotation from its rest), so the target chord points exactly where the performer's bone did,
whatever the character's rest angles. The bones inside a segment share the rotation from the
parent's (equal slerp steps), then the segment is turned as a whole so its chord is exact.

Leaf bones (head, hands, feet), fingers, face and every unmapped bone keep their rest pose relative
to their parent (identity rotation). Root motion goes onto the bone mapped to PELVIS, the capture
pelvis's travel scaled by leg length; then the root is shifted so the lower foot lands where the
performer's did (scaled): the feet stay on the floor whatever the character's proportions. Bone
lengths never change (only rotations, and the root's location, are written).

Blender poses bone b as P_b = P_parent R_parent^T R_b L_b (rest frames R, pose rotation L); with
world rest frames M and world deltas W (P = W M) the pose rotation is L_b = M_b^T W_par^T W_b M_b.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import joints
from .retarget_map import NEXT_BONE, BoneMap, TargetSkeleton, character_axes
from .rotations import matrix_to_quat, make_sign_continuous

_I3 = np.eye(3)
FOOT_LOCK_SIGMA_M = 0.02  # how fast the body's weight moves to the lower foot, by height difference


def swing(a, b) -> np.ndarray:
    """The smallest rotation taking unit vector a onto unit vector b (3x3)."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1.0 + 1e-9:
        # Opposite: half a turn about any axis perpendicular to a.
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - _I3
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return _I3 + k + k @ k / (1.0 + c)


def swing_batch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3) x (..., 3) unit vectors -> (..., 3, 3) smallest rotations (not for opposite pairs)."""
    from .rotations import cross
    v = cross(a, b)
    c = (a * b).sum(-1)
    k = np.zeros(a.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return _I3 + k + (k @ k) / np.maximum(1.0 + c, 1e-9)[..., None, None]


def _rotation_powers(r: np.ndarray, ts) -> np.ndarray:
    """(F, 3, 3) rotations raised to each power in ``ts`` (slerp from identity): (len(ts), F, 3, 3).
    Rodrigues on the axis and angle read off the matrix; near a half turn (where the axis is ill
    read) through quaternions."""
    cos = np.clip((np.trace(r, axis1=-2, axis2=-1) - 1.0) * 0.5, -1.0, 1.0)
    if (cos < -0.95).any():
        from .rotations import quat_to_matrix
        q = matrix_to_quat(r)
        half = np.arccos(np.clip(q[..., 0], -1.0, 1.0))
        s = np.sin(half)
        axis = q[..., 1:] / np.maximum(s, 1e-12)[..., None]
        h = np.asarray(ts, float)[:, None] * half[None]
        qt = np.concatenate([np.cos(h)[..., None], axis[None] * np.sin(h)[..., None]], axis=-1)
        qt[:, s < 1e-9] = (1.0, 0.0, 0.0, 0.0)
        return quat_to_matrix(qt)
    angle = np.arccos(cos)                                          # (F,)
    skew = 0.5 * (r - np.swapaxes(r, -1, -2))                       # sin(angle) K
    k = skew / np.maximum(np.sin(angle), 1e-12)[..., None, None]    # the unit axis's cross matrix
    k[angle < 1e-9] = 0.0
    k2 = k @ k
    t_angle = np.asarray(ts, float)[:, None] * angle[None]           # (T, F)
    return _I3 + np.sin(t_angle)[..., None, None] * k[None] + (1.0 - np.cos(t_angle))[..., None, None] * k2[None]


@dataclass
class Retargeted:
    bone_names: tuple          # the target's bones, in the order of the skeleton given
    local_quats: np.ndarray    # (F, N, 4) wxyz pose rotations (identity for undriven bones)
    root_location: np.ndarray  # (F, 3) pose-bone location of ``root_bone``
    root_bone: str
    scale: float               # target leg length / performer leg length
    driven: tuple              # names of the bones given a rotation


def _leg_length(heads: np.ndarray, hip: int, knee: int, foot: int) -> float:
    return float(np.linalg.norm(heads[knee] - heads[hip]) + np.linalg.norm(heads[foot] - heads[knee]))


class RetargetPlan:
    """Everything that depends only on the capture fit, the target's rest pose and the map, so each
    frame (live) or each take (bake) is a few batched matrix products."""

    def __init__(self, fit, skeleton: TargetSkeleton, bone_map: BoneMap, foot_lock: bool = True):
        self.fit = fit
        self.skeleton = skeleton
        self.bone_map = bone_map
        self.foot_lock = foot_lock
        sk = skeleton
        ix = sk.index
        cap_index = joints.BONE_INDEX
        mapped = bone_map.mapped()
        cap_heads = np.asarray(fit.rest_heads, float)
        up, forward, _left = character_axes(sk, bone_map)
        # F turns the character about the vertical so its forward is the performer's (-Y).
        fw = forward - np.array([0.0, 0.0, forward[2]])
        fw = fw / np.linalg.norm(fw) if np.linalg.norm(fw) > 1e-6 else np.array([0.0, -1.0, 0.0])
        self.facing = swing(fw, np.array([0.0, -1.0, 0.0])) if fw @ [0.0, -1.0, 0.0] > -0.999 else \
            np.diag([-1.0, -1.0, 1.0])
        F = self.facing

        self.segments: list[tuple[int, list[int], int]] = []   # (capture bone, target bones, next target)
        self.S = {}
        driven: list[int] = []
        for bone in joints.BONES:
            c = cap_index[bone.name]
            t_name = mapped.get(bone.name)
            nxt = NEXT_BONE.get(bone.name)
            if not t_name or nxt is None:
                continue            # unmapped, or a leaf: keeps its rest relation to its parent
            t = ix[t_name]
            nxt_t = ix.get(mapped.get(nxt, ""), -1)
            u_c = cap_heads[cap_index[nxt]] - cap_heads[c]
            seg = sk.path_down(t, nxt_t) if nxt_t >= 0 else None
            if seg is None or np.linalg.norm(sk.heads[nxt_t] - sk.heads[t]) < 1e-5:
                seg, nxt_t = [t], -1
                u_t = sk.frames[t][:, 1]
            else:
                u_t = sk.heads[nxt_t] - sk.heads[t]
            u_t = F @ (u_t / np.linalg.norm(u_t))
            self.S[c] = swing(u_t, u_c / np.linalg.norm(u_c)) @ F
            seg = [b for b in seg if b not in driven]
            if not seg:
                continue
            driven.extend(seg)
            self.segments.append((c, seg, nxt_t))
        self.driven = driven
        slot = {b: i for i, b in enumerate(driven)}
        identity_slot = len(driven)
        self.identity_slot = identity_slot

        def driven_ancestor(b):
            for a in sk.ancestors(b):
                if a in slot:
                    return slot[a]
            return identity_slot

        self.parent_slot = np.array([driven_ancestor(b) for b in driven], dtype=np.int64)
        m = sk.frames[driven]
        self.M = m
        self.MT = np.swapaxes(m, -1, -2)
        # Segments of one bone take their capture bone's W directly, all at once.
        self.single_caps = np.array([c for c, seg, _ in self.segments if len(seg) == 1], dtype=np.int64)
        self.single_slots = np.array([slot[seg[0]] for c, seg, _ in self.segments if len(seg) == 1],
                                     dtype=np.int64)
        self.single_S = np.stack([self.S[c] for c in self.single_caps]) if len(self.single_caps) else \
            np.zeros((0, 3, 3))
        self.multi = []
        for c, seg, nxt_t in self.segments:
            if len(seg) < 2:
                continue
            ends = seg[1:] + [nxt_t]
            offsets = np.stack([sk.heads[e] - sk.heads[b] for b, e in zip(seg, ends)])
            parent_slot = driven_ancestor(seg[0])
            self.multi.append((c, [slot[b] for b in seg], parent_slot, offsets, self.S[c] @ offsets.sum(0)))

        # Root motion goes onto the hips, or onto the rig's root bone when the hips hang under one
        # (UE's root, Rigify's root, CC's BoneRoot): the same motion, since nothing above the hips
        # rotates, and where game engines and BVH (which moves only its root) look for it.
        hips = ix[mapped["PELVIS"]]
        above = sk.ancestors(hips)
        self.root = above[-1] if above else hips
        root_name = sk.names[self.root]
        self.root_name = root_name
        legs = [(mapped.get(f"{s}_HIP"), mapped.get(f"{s}_KNEE"), mapped.get(f"{s}_FOOT")) for s in ("LEFT", "RIGHT")]
        cap_legs, tgt_legs = [], []
        for side, names in zip(("LEFT", "RIGHT"), legs):
            cap_legs.append(_leg_length(cap_heads, cap_index[f"{side}_HIP"], cap_index[f"{side}_KNEE"],
                                        cap_index[f"{side}_FOOT"]))
            if all(names):
                tgt_legs.append(_leg_length(sk.heads, ix[names[0]], ix[names[1]], ix[names[2]]))
        performer = float(np.mean(cap_legs))
        self.scale = float(np.mean(tgt_legs)) / performer if tgt_legs and performer > 1e-6 else 1.0
        self.cap_pelvis_rest = cap_heads[cap_index["PELVIS"]].copy()
        # The root's location is in its rest frame, in armature units.
        self.root_to_loc = sk.frames[self.root].T / max(sk.object_scale, 1e-12)
        # Foot lock: the bones from the root to each mapped foot, for a forward-kinematics of the heads.
        self.feet = []
        for side in ("LEFT", "RIGHT"):
            name = mapped.get(f"{side}_FOOT")
            if name:
                f = ix[name]
                path = sk.path_down(self.root, f)
                if path is not None:
                    self.feet.append((cap_index[f"{side}_FOOT"], path + [f]))
        if not self.foot_lock or len(self.feet) == 0:
            self.feet = []
        self._slot = slot
        # Where each foot is when the performer stands at rest: the target's rest pose compensated
        # (an A-pose's spread legs brought straight), the reference the foot lock measures from.
        rest_delta = np.broadcast_to(_I3, (1, joints.BONE_COUNT, 3, 3)).copy()
        self._foot_ref = [p[0] for p in self._foot_positions(self.world_deltas(rest_delta), np.zeros((1, 3)))]

    # -- per frame / per take ----------------------------------------------------------------

    def world_deltas(self, delta: np.ndarray) -> np.ndarray:
        """(F, B, 3, 3) captured rotations from rest -> (F, len(driven)+1, 3, 3) target world deltas
        (the last slot is the identity, for bones with no driven ancestor)."""
        n_frames = delta.shape[0]
        FT = self.facing.T
        W = np.empty((n_frames, len(self.driven) + 1, 3, 3))
        W[:, self.identity_slot] = _I3
        if len(self.single_caps):
            W[:, self.single_slots] = FT @ delta[:, self.single_caps] @ self.single_S
        for c, slots, parent_slot, offsets, rest_chord in self.multi:
            V = FT @ delta[:, c] @ self.S[c]                    # what the whole segment would take
            Wp = W[:, parent_slot]
            rel = np.swapaxes(Wp, -1, -2) @ V
            n = len(slots)
            shares = Wp[None] @ _rotation_powers(rel, (np.arange(n) + 1.0) / n)   # (n, F, 3, 3)
            chord = np.einsum("nfij,nj->fi", shares, offsets)
            want = V @ (self.S[c].T @ rest_chord)               # = V @ (the target's rest chord)
            a = chord / np.sqrt((chord * chord).sum(-1, keepdims=True))
            b = want / np.sqrt((want * want).sum(-1, keepdims=True))
            C = swing_batch(a, b)
            for s_slot, s in zip(slots, shares):
                W[:, s_slot] = C @ s
        return W

    def local_rotations(self, W: np.ndarray) -> np.ndarray:
        """(F, len(driven), 3, 3) pose-bone rotations L = M^T W_par^T W M."""
        Wb = W[:, :len(self.driven)]
        Wp = W[:, self.parent_slot]
        return self.MT @ np.swapaxes(Wp, -1, -2) @ Wb @ self.M

    def root_travel(self, cap_heads: np.ndarray, W: np.ndarray) -> np.ndarray:
        """(F, 3) world displacement of the target root from its rest head."""
        FT = self.facing.T
        d = (cap_heads[:, joints.BONE_INDEX["PELVIS"]] - self.cap_pelvis_rest) @ FT.T * self.scale
        if not self.feet:
            return d
        cap_rest = np.asarray(self.fit.rest_heads, float)
        errors, heights = [], []
        for (cap_foot, _path), pos, ref in zip(self.feet, self._foot_positions(W, d), self._foot_ref):
            cap = cap_heads[:, cap_foot]
            want = ref + (cap - cap_rest[cap_foot]) @ FT.T * self.scale
            errors.append(want - pos)
            heights.append(cap[:, 2])
        heights = np.stack(heights, axis=1)
        # The lower foot carries the body; the weight moves smoothly to the other as it lands.
        w = np.exp(-(heights - heights.min(axis=1, keepdims=True)) / FOOT_LOCK_SIGMA_M)
        w /= w.sum(axis=1, keepdims=True)
        correction = sum(w[:, i, None] * e for i, e in enumerate(errors))
        return d + correction

    def _foot_positions(self, W: np.ndarray, d: np.ndarray) -> list[np.ndarray]:
        """World heads (F, 3) of the mapped feet for world deltas W and root travel d."""
        sk = self.skeleton
        if not hasattr(self, "_foot_steps"):
            # Per foot: the start head, then each bone's slot in W and its offset to the next head.
            self._foot_steps = []
            for _cap_foot, path in self.feet:
                slots = [self._slot[b] if b in self._slot else self._inherited_slot(b) for b in path[:-1]]
                offsets = np.stack([sk.heads[c] - sk.heads[b] for b, c in zip(path, path[1:])])[..., None]
                self._foot_steps.append((sk.heads[path[0]], np.array(slots), offsets))
        out = []
        for start, slots, offsets in self._foot_steps:
            out.append(start + d + (W[:, slots] @ offsets)[..., 0].sum(axis=1))
        return out

    def _inherited_slot(self, b: int) -> int:
        for a in self.skeleton.ancestors(b):
            if a in self._slot:
                return self._slot[a]
        return self.identity_slot

    def solve(self, delta: np.ndarray, cap_heads: np.ndarray, continuous: bool = True) -> Retargeted:
        """Captured bone rotations from rest (F, B, 3, 3) and bone heads (F, B, 3) (from
        ``solve.forward_kinematics(..., return_world=True)``) -> the target's pose."""
        W = self.world_deltas(delta)
        local = self.local_rotations(W)
        n_frames = delta.shape[0]
        quats = np.zeros((n_frames, len(self.skeleton.names), 4))
        quats[..., 0] = 1.0
        q = matrix_to_quat(local)
        quats[:, self.driven] = make_sign_continuous(q) if continuous and n_frames > 1 else q
        travel = self.root_travel(cap_heads, W)
        root_location = travel @ self.root_to_loc.T
        return Retargeted(tuple(self.skeleton.names), quats, root_location, self.root_name, self.scale,
                          tuple(self.skeleton.names[b] for b in self.driven))

    def capture_pose(self, local_quats, root_location):
        """Captured rotations from rest (F, B, 3, 3) and bone heads (F, B, 3): the capture armature's
        forward kinematics (as ``solve.forward_kinematics``), batched by tree depth."""
        from .rotations import quat_to_matrix
        if not hasattr(self, "_levels"):
            fit = self.fit
            parents = np.asarray(fit.parents)
            depth = np.zeros(len(parents), dtype=np.int64)
            for b, p in enumerate(parents):
                depth[b] = 0 if p < 0 else depth[p] + 1
            self._levels = [np.flatnonzero(depth == d) for d in range(1, depth.max() + 1)]
            self._parents = parents
            self._rest = np.asarray(fit.rest_frames, float)
            self._restT = np.swapaxes(self._rest, -1, -2)
            heads = np.asarray(fit.rest_heads, float)
            self._offsets = heads - heads[np.maximum(parents, 0)]
            self._root_cap = int(np.flatnonzero(parents < 0)[0])
        q = np.asarray(local_quats, float)
        loc = np.asarray(root_location, float)
        rel = self._rest @ quat_to_matrix(q) @ self._restT             # (F, B, 3, 3)
        world = np.empty_like(rel)
        heads = np.empty(q.shape[:-1] + (3,))
        r = self._root_cap
        world[:, r] = rel[:, r]
        heads[:, r] = np.asarray(self.fit.rest_heads[r], float) + loc @ self._rest[r].T
        for level in self._levels:
            par = self._parents[level]
            world[:, level] = world[:, par] @ rel[:, level]
            heads[:, level] = heads[:, par] + (world[:, par] @ self._offsets[level][..., None])[..., 0]
        return world, heads

    def solve_motion(self, motion) -> Retargeted:
        from .solve import forward_kinematics
        _, delta, heads = forward_kinematics(self.fit, motion.local_quats, motion.root_location, return_world=True)
        return self.solve(delta, heads)

    def chord_heads(self, quats: np.ndarray, root_location: np.ndarray) -> np.ndarray:
        """World heads (F, N, 3) of every target bone posed by ``quats``/``root_location``: the
        forward kinematics Blender does, for tests and the measured check."""
        from .rotations import quat_to_matrix
        sk = self.skeleton
        L = quat_to_matrix(quats)
        n_frames = len(quats)
        P = np.empty((n_frames, len(sk.names), 3, 3))
        heads = np.empty((n_frames, len(sk.names), 3))
        order = sorted(range(len(sk.names)), key=lambda b: len(sk.ancestors(b)))
        for b in order:
            p = int(sk.parents[b])
            Mb = sk.frames[b]
            if p < 0:
                P[:, b] = Mb @ L[:, b]
                heads[:, b] = sk.heads[b]
            else:
                Mp = sk.frames[p]
                P[:, b] = P[:, p] @ Mp.T @ Mb @ L[:, b]
                heads[:, b] = heads[:, p] + (P[:, p] @ Mp.T) @ (sk.heads[b] - sk.heads[p])
            if b == self.root:
                # location is in the bone's rest frame (armature units), under its parent's pose.
                Wpar = P[:, p] @ sk.frames[p].T if p >= 0 else np.broadcast_to(_I3, (n_frames, 3, 3))
                heads[:, b] = heads[:, b] + (Wpar @ (Mb @ (root_location[:, :, None] * sk.object_scale)))[..., 0]
        return heads

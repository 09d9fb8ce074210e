"""Joint limits as clamps on our bones: presets ``anatomical`` (the default), ``thesis``, ``off``.

``make_limits(preset, fit)`` builds one. The anatomical preset (published normal ranges of motion
with a margin, its zero at the fitted skeleton's anatomy) is at the end of this module and in
docs/joint_limits.md; what follows first describes the thesis's table and the machinery both use.

The thesis's DOF limits (its Table 1, ASF/AMC convention) as clamps on our bones.

The table, as printed (degrees; ``None`` is the thesis's "null")::

    bone      min (rx, ry, rz)        max (rx, ry, rz)      our bone
    clavicle  (None, -20,    0)       (None, -10,  20)      LEFT_CLAVICLE
    humerus   (-90,  -90,  -90)       (60,    90,  90)      LEFT_SHOULDER  (upper arm)
    radius    (-10,  None, None)      (170, None, None)     LEFT_ELBOW     (forearm)
    hip       (None, -90,  None)      (None,  90, None)     PELVIS         (the root's rotation)
    femur     (-160, -70,  -70)       (20,    70,  60)      LEFT_HIP       (thigh)
    tibia     (-10,  None, None)      (110, None, None)     LEFT_KNEE      (shin)
    foot      (-45,  None, -20)       (90,  None,  70)      LEFT_FOOT

The radian column has unit slips (femur "-160" and "60" are degrees there): we use the degree column.

Meaning of an entry: a range clamps that angle; ``None`` means the DOF is absent in the ASF sense, so
the angle is *locked* at 0. The thesis implemented ry but did not use it ("Kinect and OpenNI only allow
to calculate the x and z rotation"); we do measure twist (hips line, shoulders line, elbow/knee
plane), so ry ranges are applied by default; ``thesis_limits(use_ry=False)`` frees them as the thesis
did. One deviation from the letter of the table: the clavicle's ry range (-20, -10) excludes 0, the
rest pose, so it cannot be a range of motion (it is most likely a transcription slip of the CMU
clavicles' (-20, 10) / (-10, 20)); clamping to it would twist every clavicle 10 degrees on every
frame, so the clavicle's ry is left free. It is kept in ``THESIS_TABLE`` as printed.

The table is stated for the left side. The right side is its mirror image through the sagittal plane:
with the right joint frame built as the mirror of the left one (see below), rx keeps its range and ry,
rz are negated (range (a, b) becomes (-b, -a)).

Joint frames. ASF angles are measured in each joint's own axes, not Blender's bone axes. Our
anatomical frame for a bone is a rotation ``A`` (columns = the ASF x, y, z axes in armature space,
at rest); the parent-relative armature-space rotation ``Q = D_parent^T D_bone`` is expressed there
as ``E = A^T Q A`` and decomposed into Euler angles. For the left side:

* hip (PELVIS), clavicle, femur, tibia, foot: the performer's frame, x = left (lateral), y = up,
  z = forward (ASF/CMU: Y up, actor facing +Z). Then +rx of a leg bone swings it backward: the
  femur's (-160, 20) is 160 degrees of flexion and 20 of extension, and the tibia's +rx is knee
  flexion (0..110, plus 10 of hyperextension), which is exactly what the knee hinge produces.
* radius (forearm): the elbow hinge must be rx (radius has rx only), so its frame is the
  performer's frame rolled about forward until x lies along the T-pose elbow axis: x = down,
  y = left (along the bone), z = forward. +rx is then flexion (the hand comes forward), 0..170.
* humerus (upper arm): the same roll the other way, x = up, y = right, z = forward: +rx swings
  the arm backward, -rx forward (so the printed (-90, 60) allows 90 degrees of forward reach and
  60 backward, the anatomical asymmetry; the opposite sign would cap a punch at 60 degrees),
  ry is the twist about the arm, +rz raises the arm (-90 = hanging at the side, +90 = overhead).

Right-side frames are ``A_R = M A_L diag(-1, 1, 1)`` with ``M = diag(-1, 1, 1)`` the sagittal
mirror in armature space: for the mirrored rotation ``M Q M`` this gives (rx, -ry, -rz). For the
performer's frame ``A_R = A_L``; for the arms it is the arm frame rolled the other way.

Rotation order (Blender naming, first letter applied first): ``XYZ`` (``R = Rz Ry Rx``, the AMC
composition of a ``dof rx ry rz`` line) for every bone except the root, where the only free angle
is ry (yaw): in XYZ the middle angle is confined to +-90 degrees, so a performer turned 120 degrees
would decompose as (180, 60, 180) and lose the yaw when rx and rz are locked. The root uses ``YXZ``
(``R = Rz Rx Ry``, the thesis's BVH channel order "Zrotation Xrotation Yrotation"), which puts yaw
outermost. XYZ keeps the common poses away from gimbal lock for the limbs: the arm hanging at the
side is rz = -90 with the twist ry in the middle at 0, and the femur's wide rx is an outer angle.

Zero of the angles. The table is relative to the subject's own rest bones (ASF gives every subject
its ``direction`` and ``axis``; the CMU clavicles rest 20 degrees up). Our rest is an ideal T-pose,
and on a depth sensor's skeleton some of the difference is fixed by the tracker, not by the pose:
NiTE's NECK sits above the shoulder line, so the clavicles droop about 30 degrees on every frame,
and the pelvis bone (hips' mid-point to TORSO) leans by a constant amount. Measured from the
T-pose those would violate the clavicle's rz (0..20) and the root's locked rx/rz on every frame
and drag the shoulders 10 cm up (measured: MSRC-12 re-FK error 55-70 mm instead of 10-13 mm).
``Limits.calibrated`` therefore shifts chosen angles' ranges (locked ones lock at the value) by
the subject's neutral, which ``solve.calibrate_limits`` measures from the take (an unlimited
solve; the median angle, moved just enough for the box to hold 96 % of the frames): clavicle
ry/rz, the root's rx/rz, the femur's rx on frames standing on that leg. ``PoseSolver(..., calibrate=False)`` applies the table from the T-pose's zero.

The root's locked tilt. The hip row's null rx and rz lock the root's (PELVIS's) tilt: the pelvis
bone (the hips' mid-point to TORSO) only yaws, as the table is printed and as ``thesis_limits()``
applies it by default. A performer's pelvis does tilt (a bow, a kick), so on clean mocap the lock
costs accuracy: the TORSO joint stays above the hips. The solver keeps the chest aimed from there
to the measured NECK, so only the TORSO joint, the hips and the chest's direction pay. Measured
(19 mocap clips, the validation's Kinect noise and seeds; mean joint error after the solver):

    root tilt                      clean truth   noisy, no filter   noisy, skeletal_zero_phase
    locked (default, the table)    7.2 mm        39.4 mm            26.2 mm
    free (lock_root_tilt=False)    3.6 mm        40.0 mm            25.1 mm

Locked, the noisy pelvis direction (a 0.2 m bone between two noisy points) cannot shake the
hips and legs; free, the clean and filtered takes are closer. The default stays the thesis's; the
choice is ``thesis_limits(lock_root_tilt=False)`` passed as ``PoseSolver(fit, limits=...)``.

Clamp = decompose, clamp each angle (locked -> its neutral, 0 by default), recompose. Clamping one angle can change the
bone's direction; the solver therefore clamps top-down and re-solves each child relative to its
parent's clamped rotation, and hinge children (elbow, knee) re-measure their angle about the
parent's clamped hinge axis, so a clamp never fights the hinge logic.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from . import joints as J
from .rotations import axis_angle_to_matrix, euler_to_matrix, matrix_to_euler

# As printed in the thesis (degrees, left side). None = null.
THESIS_TABLE: dict[str, tuple[tuple, tuple]] = {
    "clavicle": ((None, -20, 0), (None, -10, 20)),
    "humerus": ((-90, -90, -90), (60, 90, 90)),
    "radius": ((-10, None, None), (170, None, None)),
    "hip": ((None, -90, None), (None, 90, None)),
    "femur": ((-160, -70, -70), (20, 70, 60)),
    "tibia": ((-10, None, None), (110, None, None)),
    "foot": ((-45, None, -20), (90, None, 70)),
}

# Which table row drives which of our bones (left side and the root; right side mirrored).
BONE_TO_TABLE: dict[str, str] = {
    "LEFT_CLAVICLE": "clavicle", "LEFT_SHOULDER": "humerus", "LEFT_ELBOW": "radius",
    "PELVIS": "hip", "LEFT_HIP": "femur", "LEFT_KNEE": "tibia", "LEFT_FOOT": "foot",
}

FREE = "free"
LOCKED = "locked"
# One-DOF rows in the thesis (rx only): the solver measures their flexion about the parent's hinge
# axis directly, plus, where the table frees rz, the side angle (``solve.HINGE_SIDE``).
HINGE_ROWS = frozenset({"radius", "tibia"})

# Rows whose bone's twist (the rotation about the bone itself) is the noisiest thing the solver
# measures: it comes from the elbow's / knee's hinge plane, which noise spins when the limb is nearly
# straight. In the XYZ decomposition the twist leaks into all three angles, so a noisy twist alone
# can put a well-measured direction outside the box, and clamping the angles then moves the elbow
# or knee (measured on 19 noisy mocap clips: the humerus and femur clamps fired on 3-10x more frames
# than on the clean truth and cost 10 mm of mean joint error). For these rows the clamp first
# changes the twist by the least angle that brings the angles inside (one degree left outside
# weighs as much as 1 / TWIST_COST degrees of twist), and only then clamps what is still outside.
TWIST_FIRST_ROWS = frozenset({"humerus", "femur"})
TWIST_COST = 0.25
_COARSE = np.radians(np.arange(-180.0, 180.0, 15.0))
_FINE = np.radians(np.arange(-7.5, 7.6, 1.5))

_BODY = np.column_stack([J.LEFT, J.UP, J.FORWARD])          # x left, y up, z forward
_HUMERUS_L = np.column_stack([J.UP, J.RIGHT, J.FORWARD])
_RADIUS_L = np.column_stack([J.DOWN, J.LEFT, J.FORWARD])
_MIRROR = np.diag([-1.0, 1.0, 1.0])
_FLIP_X = np.diag([-1.0, 1.0, 1.0])

_LEFT_FRAMES = {
    "clavicle": _BODY, "humerus": _HUMERUS_L, "radius": _RADIUS_L, "hip": _BODY,
    "femur": _BODY, "tibia": _BODY, "foot": _BODY,
}


def mirror_frame(frame_left: np.ndarray) -> np.ndarray:
    """The right-side joint frame whose Euler angles of a mirrored rotation are (rx, -ry, -rz)."""
    return _MIRROR @ frame_left @ _FLIP_X


@dataclass(frozen=True)
class JointLimit:
    """One bone's clamp. ``ranges[i]`` is ``(lo, hi)`` in radians, ``LOCKED`` or ``FREE``."""
    bone: str
    table_row: str
    frame: np.ndarray          # (3, 3) ASF axes in armature space (columns), at rest
    order: str
    ranges: tuple
    # The subject's neutral angles (radians) the table is measured from, see ``Limits.calibrated``.
    neutral: tuple = (0.0, 0.0, 0.0)
    # TWIST_FIRST_ROWS applies (the thesis's table); the anatomical preset clamps plainly, since a
    # searched twist changes frame to frame and a child hinge then cannot reach its far joint.
    twist_first: bool = True
    # Radians: 0 clamps at the bounds; > 0 lets an angle past a bound approach bound + soft along
    # soft * tanh(excess / soft) (slope 1 at the bound, so a trajectory crossing it has no kink).
    soft: float = 0.0

    def bounds(self, with_neutral: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) radians per angle, -inf/inf where free, lo = hi where locked."""
        n = self.neutral if with_neutral else (0.0, 0.0, 0.0)
        lo = np.full(3, -np.inf)
        hi = np.full(3, np.inf)
        for i, r in enumerate(self.ranges):
            if r == LOCKED:
                lo[i] = hi[i] = n[i]
            elif r != FREE:
                lo[i], hi[i] = r[0] + n[i], r[1] + n[i]
        return lo, hi


    def outer_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) radians no output angle passes: ``bounds`` widened by ``soft`` on the ranged angles."""
        lo, hi = self.bounds()
        w = np.array([0.0 if r in (FREE, LOCKED) else self.soft for r in self.ranges])
        return lo - w, hi + w


def _ranges_from_table(row: str, use_ry: bool) -> list:
    mins, maxs = THESIS_TABLE[row]
    out = []
    for axis, (a, b) in enumerate(zip(mins, maxs)):
        if a is None or b is None:
            out.append(LOCKED)
        elif axis == 1 and (not use_ry or row == "clavicle"):
            out.append(FREE)  # see the module docstring: ry unused by the thesis; clavicle ry excludes rest
        else:
            out.append((np.radians(a), np.radians(b)))
    return out


def _mirror_ranges(ranges: list) -> tuple:
    out = [ranges[0]]
    for r in ranges[1:]:
        out.append(r if r in (FREE, LOCKED) else (-r[1], -r[0]))
    return tuple(out)


@dataclass
class Limits:
    """A set of joint clamps keyed by bone index, plus violation counters per bone and angle."""
    joints: dict[int, JointLimit]
    violations: np.ndarray = field(default_factory=lambda: np.zeros((J.BONE_COUNT, 3), np.int64))
    tolerance: float = np.radians(0.01)
    _plans: dict = field(default_factory=dict, repr=False)

    def clamp(self, bone: int, q: np.ndarray, count: np.ndarray | None = None) -> np.ndarray:
        """Clamp parent-relative armature-space rotations ``q`` (N, 3, 3) of ``bone``.

        ``count`` (N,) bool selects which rows are counted as measurements in ``violations``
        (held or invalid frames should not be); default all."""
        c = None if count is None else np.asarray(count, bool)[:, None]
        return self.clamp_bones([bone], q[:, None], c)[:, 0]

    def clamp_bones(self, bones, q: np.ndarray, count: np.ndarray | None = None) -> np.ndarray:
        """:meth:`clamp` for several bones at once: ``q`` (N, K, 3, 3), ``count`` (N, K).
        Bones without limits pass through; all limited bones given must share one Euler order."""
        key = bones if isinstance(bones, tuple) else tuple(int(b) for b in bones)
        plan = self._plans.get(key)
        if plan is None:
            plan = self._plans[key] = self._plan(key)
        if plan is None:
            return q
        limited, rows, order, a, a_t, lo, hi, everyone, twist, soft = plan
        sub = q if everyone else q[:, limited]
        e = a_t @ sub @ a
        ang = matrix_to_euler(e, order)
        clamped = np.minimum(np.maximum(ang, lo), hi)
        if soft is not None:
            clamped = self._soften(ang, clamped, lo, hi, soft)
        excess = np.abs(clamped - ang)
        out_of_range = excess > self.tolerance
        if count is not None:
            count = np.asarray(count, bool)
            out_of_range &= (count if everyone else count[:, limited])[..., None]
        if out_of_range.any():
            self.violations[rows] += out_of_range.sum(axis=0)
        # Locked angles come out of the decomposition as ~1e-17, not 0: not worth recomposing.
        changed = np.any(excess > 1e-12, axis=-1)
        if not changed.any():
            return q
        if twist is not None:
            e = e.copy()
            e[changed] = self._twist_into_range(e, changed, twist, order, lo, hi)
            sub = a @ e @ a_t
            ang = matrix_to_euler(e, order)
            clamped = np.minimum(np.maximum(ang, lo), hi)
            if soft is not None:
                clamped = self._soften(ang, clamped, lo, hi, soft)
            changed = np.any(np.abs(clamped - ang) > 1e-12, axis=-1)
        fixed = sub
        if changed.any():
            fixed = np.where(changed[..., None, None], a @ euler_to_matrix(clamped, order) @ a_t, sub)
        if everyone:
            return fixed
        out = q.copy()
        out[:, limited] = fixed
        return out

    def _plan(self, bones: tuple):
        limited = [k for k, b in enumerate(bones) if b in self.joints]
        if not limited:
            return None
        lims = [self.joints[bones[k]] for k in limited]
        order = lims[0].order
        if any(lim.order != order for lim in lims):
            raise ValueError("clamp_bones: bones with different Euler orders: clamp them separately")
        a = np.stack([lim.frame for lim in lims])                 # (K', 3, 3)
        lo, hi = (np.stack(x) for x in zip(*(lim.bounds() for lim in lims)))
        rows = np.array([bones[k] for k in limited])
        twist = None
        if any(lim.table_row in TWIST_FIRST_ROWS and lim.twist_first for lim in lims):
            # Per bone, twists about its rest direction in its ASF frame (the identity for bones
            # without the search), at the search's angles.
            has = np.array([lim.table_row in TWIST_FIRST_ROWS and lim.twist_first for lim in lims])
            axes = np.stack([lim.frame.T @ np.asarray(J.BONES[bones[k]].rest_direction, float)
                             for k, lim in zip(limited, lims)])[:, None]
            coarse = axis_angle_to_matrix(np.broadcast_to(axes, (len(lims), len(_COARSE), 3)),
                                          np.broadcast_to(_COARSE, (len(lims), len(_COARSE))))
            fine = axis_angle_to_matrix(np.broadcast_to(axes, (len(lims), len(_FINE), 3)),
                                        np.broadcast_to(_FINE, (len(lims), len(_FINE))))
            twist = (has, coarse, fine)
        soft = np.array([[0.0 if r in (FREE, LOCKED) else lim.soft for r in lim.ranges] for lim in lims], float)
        soft = soft if (soft > 0).any() else None
        return (np.array(limited), rows, order, a, np.swapaxes(a, -1, -2).copy(), lo, hi,
                len(limited) == len(bones), twist, soft)

    @staticmethod
    def _soften(ang, clamped, lo, hi, soft) -> np.ndarray:
        """Past a bound, ``bound +- soft * tanh(excess / soft)`` where ``soft`` > 0 (JointLimit.soft)."""
        w = np.maximum(soft, 1e-12)
        past_hi, past_lo = ang > hi, ang < lo
        if not (past_hi.any() or past_lo.any()):
            return clamped
        with np.errstate(invalid="ignore"):
            up = hi + w * np.tanh((ang - hi) / w)
            down = lo - w * np.tanh((lo - ang) / w)
        out = np.where(past_hi, up, np.where(past_lo, down, clamped))
        return np.where(soft > 0, out, clamped)

    @staticmethod
    def _twist_into_range(e, rows, twist, order, lo, hi) -> np.ndarray:
        """For the ``rows`` (N, K) of ASF-frame rotations ``e`` (N, K, 3, 3) that are outside the
        box: the same bone direction with the twist about the bone changed by the least angle that
        brings the Euler angles inside, traded against what is left outside (see
        ``TWIST_FIRST_ROWS``): a 15-degree search, then 1.5 degrees around the best. Rows whose
        bone has no twist axis come back unchanged."""
        has, coarse_t, fine_t = twist
        n_idx, k_idx = np.nonzero(rows)
        sel = e[n_idx, k_idx]                          # (M, 3, 3)
        lo_m, hi_m = lo[k_idx][:, None], hi[k_idx][:, None]
        m = np.arange(len(sel))

        def cost(cand, psi):                           # cand (M, C, 3, 3), psi (C,) radians
            ang = matrix_to_euler(cand, order)
            excess = (np.maximum(lo_m - ang, 0) + np.maximum(ang - hi_m, 0)).sum(-1)
            return excess + TWIST_COST * np.abs(psi)

        # Twists about one axis commute, so a fine step is the coarse one times a fixed small one.
        cand = sel[:, None] @ coarse_t[k_idx]
        best = np.argmin(cost(cand, _COARSE), axis=1)
        cand = cand[m, best][:, None] @ fine_t[k_idx]
        pick = np.argmin(cost(cand, _COARSE[best][:, None] + _FINE[None]), axis=1)
        out = cand[m, pick]
        # (No change is the coarse candidate 0: the pick is never worse than leaving the twist.)
        return np.where(has[k_idx][:, None, None], out, sel)

    def side_range(self, bone: int, axis: np.ndarray):
        """For a hinge bone (:meth:`hinge_range`): its side angle (the rotation about the bone's
        armature-space rest Z ``axis``, what the hinge cannot reach, see ``solve.HINGE_SIDE``) as
        (sign, lo, hi) like :meth:`hinge_range`; False when the table locks it (the thesis's radius
        and tibia: rx only), None when it is free or the bone has no limits."""
        lim = self.joints.get(bone)
        if lim is None or lim.table_row not in HINGE_ROWS:
            return None
        r = lim.ranges[2]
        if r == LOCKED:
            return False
        if r == FREE:
            return None
        c = float(lim.frame[:, 2] @ np.asarray(axis, float))
        if abs(abs(c) - 1) > 1e-9:
            return None
        lo, hi = lim.bounds()
        return (1.0, lo[2], hi[2]) if c > 0 else (-1.0, -hi[2], -lo[2])

    def hinge_range(self, bone: int, axis: np.ndarray) -> tuple[float, float, float] | None:
        """For a one-DOF bone (rx only, ry and rz locked) whose rotation is about the armature-space
        rest ``axis``: (sign, lo, hi) such that the ASF rx = sign * angle about ``axis``, so the
        clamp can act on the hinge angle directly (the same clamp, without decomposing). None when
        the bone has no limits or is not such a hinge."""
        lim = self.joints.get(bone)
        if lim is None or lim.table_row not in HINGE_ROWS or lim.ranges[0] in (FREE, LOCKED):
            return None
        c = float(lim.frame[:, 0] @ np.asarray(axis, float))
        if abs(abs(c) - 1) > 1e-9:
            return None
        lo, hi = lim.bounds()
        return (1.0, lo[0], hi[0]) if c > 0 else (-1.0, -hi[0], -lo[0])

    def clamp_hinge(self, bones, theta: np.ndarray, ranges, count: np.ndarray, axis: int = 0) -> np.ndarray:
        """Clamp hinge angles ``theta`` (N, K) with ``ranges`` from :meth:`hinge_range` (or the
        side angles with :meth:`side_range`, ``axis=2``, counted as rz)."""
        lo = np.array([r[1] for r in ranges])
        hi = np.array([r[2] for r in ranges])
        out = np.minimum(np.maximum(theta, lo), hi)
        self.violations[np.asarray(bones), axis] += ((np.abs(out - theta) > self.tolerance) & count).sum(axis=0)
        return out

    def angles(self, bone: int, q: np.ndarray) -> np.ndarray:
        """ASF Euler angles (N, 3) in radians of parent-relative rotations ``q`` (N, 3, 3)."""
        lim = self.joints[bone]
        return matrix_to_euler(lim.frame.T @ q @ lim.frame, lim.order)

    def violation_report(self) -> dict[str, dict[str, int]]:
        """{bone name: {"rx": n, "ry": n, "rz": n}} for bones with at least one clamped angle."""
        rep = {}
        for b, row in enumerate(self.violations):
            if row.any():
                rep[J.BONES[b].name] = {k: int(v) for k, v in zip(("rx", "ry", "rz"), row)}
        return rep

    def reset_counts(self) -> None:
        self.violations[:] = 0

    def calibrated(self, neutrals: dict[int, np.ndarray]) -> "Limits":
        """A copy whose ranges are measured from the subject's neutral angles instead of the T-pose.

        ASF limits are relative to each subject's own calibrated bones (its ``direction`` and
        ``axis``: the CMU clavicles rest 20 degrees up, for instance), while our rest is an ideal
        T-pose. On a depth sensor's skeleton some of that geometry is fixed by the tracker, not by
        the pose: NiTE's NECK sits above the shoulder line, so the clavicles droop some 30 degrees
        in every frame, and the pelvis bone (hips mid-point to TORSO) leans by a constant amount.
        Clamping those to the T-pose's zero would drag the shoulders 10 cm up on every frame.
        ``neutrals`` maps bone index -> (3,) radians; ranges shift by it, locked angles lock at it."""
        out = {}
        for b, jl in self.joints.items():
            n = neutrals.get(b)
            out[b] = jl if n is None else replace(jl, neutral=tuple(float(x) for x in n))
        return Limits(out, tolerance=self.tolerance)

    def neutral_report(self) -> dict[str, tuple]:
        """{bone: (rx, ry, rz) degrees} of the non-zero neutrals."""
        return {jl.bone: tuple(np.round(np.degrees(jl.neutral), 2)) for jl in self.joints.values()
                if any(jl.neutral)}


def thesis_limits(use_ry: bool = True, lock_root_tilt: bool = True) -> Limits:
    """Table 1 mapped onto our bones, left as printed, right mirrored. ``lock_root_tilt=False``
    keeps only the hip row's yaw range on the root and lets the pelvis tilt (see the module
    docstring, "The root's locked tilt")."""
    out: dict[int, JointLimit] = {}
    for left_name, row in BONE_TO_TABLE.items():
        ranges = _ranges_from_table(row, use_ry)
        if row == "hip" and not lock_root_tilt:
            ranges = [FREE, ranges[1], FREE]
        order = "YXZ" if row == "hip" else "XYZ"
        frame = _LEFT_FRAMES[row]
        out[J.BONE_INDEX[left_name]] = JointLimit(left_name, row, frame, order, tuple(ranges))
        if left_name.startswith("LEFT_"):
            right = left_name.replace("LEFT_", "RIGHT_")
            out[J.BONE_INDEX[right]] = JointLimit(right, row, mirror_frame(frame), order,
                                                  _mirror_ranges(ranges))
    return Limits(out)


# -- the anatomical preset (the default) --------------------------------------------------------
#
# Published normal ranges of motion (degrees; docs/joint_limits.md gives the sources and how each
# clinical movement maps onto these ASF angles): AAOS (Greene & Heckman 1994), the neutral-0
# method (Ryf & Weymann 1999) and Soucie et al. 2011. Each range is widened by
# ANATOMICAL_MARGIN_DEG: normal values are population means, not extremes (athletes, dancers and
# hypermobile performers exceed them), and a depth sensor's joints are not the bones' pivots. The
# limits are there to catch tracker glitches (a knee bent backwards, an arm through the chest), not
# to shape motion. Left side; the right side is mirrored as for the thesis's table. FREE: a DOF
# the joint has but no published range bounds within what this decomposition can express (the
# humerus's twist, the middle Euler angle, which XYZ confines to +-90 anyway), or one the solver
# never sets (the forearm's pronation: the hand is a leaf bone).
ANATOMICAL_MARGIN_DEG = 15.0
ANATOMICAL_TABLE: dict[str, tuple] = {
    # row: (rx, ry, rz) each (min, max) published, FREE or LOCKED; and what they are
    "clavicle": (LOCKED, (-30, 25), (-10, 40)),    # axial (not measured), protraction/retraction, depression/elevation
    "humerus": ((-135, 45), FREE, (-140, 90)),      # horizontal flexion/extension, twist, adduction..abduction
    "radius": ((-10, 150), FREE, (-15, 15)),        # elbow extension..flexion, pronation/supination, carrying angle
    "hip": (FREE, FREE, FREE),                      # the root: the pelvis's orientation in the world
    "spine": ((-30, 80), (-45, 45), (-35, 35)),     # thoracolumbar extension..flexion, rotation, lateral bend
    "neck": ((-45, 45), FREE, (-45, 45)),           # cervical extension..flexion, rotation (min-twist: 0), lateral
    "femur": ((-120, 30), (-45, 45), (-30, 45)),    # flexion..extension, internal/external rotation, adduction..abduction
    "tibia": ((-10, 160), FREE, (-15, 15)),         # hyperextension..flexion (deep squat), tibial rotation, varus/valgus
    "foot": ((-20, 50), FREE, (-35, 25)),           # dorsiflexion..plantarflexion, -, eversion..inversion
}
ANATOMICAL_BONE_TO_TABLE = dict(BONE_TO_TABLE, TORSO="spine", NECK="neck")
# The solver's own DOFs that have no clinical counterpart get this (a hinge's side angle, which
# takes up what the hinge cannot reach while the upper arm's / thigh's twist is carried: up to the
# bend angle at which the twist starts to follow the hinge plane, solve.BEND_FULL_DEG).
HINGE_SIDE_DEG = 35.0

ANATOMICAL_CLAMPED_ROWS = frozenset({"radius", "tibia", "clavicle"})

LIMIT_PRESETS = ("anatomical", "thesis", "off")
DEFAULT_LIMITS = "anatomical"


def _anatomical_ranges(row: str) -> list:
    out = []
    for axis, r in enumerate(ANATOMICAL_TABLE[row]):
        if r in (FREE, LOCKED):
            out.append(r)
            continue
        m = ANATOMICAL_MARGIN_DEG
        lo, hi = r
        if row in HINGE_ROWS and axis == 2:
            lo, hi, m = -HINGE_SIDE_DEG, HINGE_SIDE_DEG, 0.0
        out.append((np.radians(lo - m), np.radians(hi + m)))
    return out


def _clavicle_neutral(fit, lim: JointLimit) -> np.ndarray | None:
    """The clavicle's rest angles on the fitted skeleton: NiTE's NECK sits above the shoulder line,
    so a clavicle (NECK to shoulder, length L) of a skeleton whose shoulders are 2w apart droops by
    acos(w / L) in every pose; the range is measured from there, not from the T-pose."""
    side = J.LEFT if lim.bone.startswith("LEFT_") else J.RIGHT
    fitted = getattr(fit, "clavicle_direction", None)
    if fitted is not None:      # measured from the fitted pivot (solve.fit_clavicle_pivots)
        d = np.asarray(fitted, float) * ((1.0, 1.0, 1.0) if side[0] > 0 else (-1.0, 1.0, 1.0))
    else:
        w = float(getattr(fit, "shoulder_half_width", 0.0) or 0.0)
        length = float(fit.lengths[J.BONE_INDEX[lim.bone]])
        if not (w > 0 and length > 0):
            return None
        c = min(w / length, 1.0)
        d = side * c + J.DOWN * np.sqrt(max(1.0 - c * c, 0.0))
    rest = np.asarray(J.BONES[J.BONE_INDEX[lim.bone]].rest_direction, float)
    axis = np.cross(rest, d)
    ang = np.arctan2(np.linalg.norm(axis), rest @ d)
    if ang < 1e-9:
        return np.zeros(3)
    q = axis_angle_to_matrix(axis / np.linalg.norm(axis), ang)
    return matrix_to_euler(lim.frame.T @ q @ lim.frame, lim.order)


# The clavicle's range also holds what the sensor's noise adds to a real shoulder's angle: a short
# clavicle (NiTE's NECK to shoulder, 10-18 cm) between two joints each off by 1-4 cm measures a
# still shoulder 5-20 degrees off, so a range of motion alone, clamped, moved noisy but real
# shoulders (walk-back at 1.5x noise, bake filter: jitter +9.5 % against off) instead of catching
# only what no shoulder does. The allowance is CLAVICLE_NOISE_SIGMAS of the angle's noise on the
# fitted take, the clavicle length's spread over its length (for isotropic noise the across-bone
# noise equals the along-bone one), capped at CLAVICLE_MAX_ALLOWANCE_DEG so a garbage take keeps a limit;
# clean motion leaves it near 0 (its spread is the pose's own, a few millimetres).
CLAVICLE_NOISE_SIGMAS = 3.0
CLAVICLE_MAX_ALLOWANCE_DEG = 30.0
CLAVICLE_SOFT_DEG = 25.0


def clavicle_noise_allowance(fit, bone: str) -> float:
    """Radians added to both ends of ``bone``'s (a clavicle's) range: see ``CLAVICLE_NOISE_SIGMAS``."""
    stats = getattr(fit, "stats", None) or {}
    spread = float((stats.get(bone) or {}).get("spread_m", 0.0) or 0.0)
    length = float(fit.lengths[J.BONE_INDEX[bone]])
    if not (np.isfinite(spread) and spread > 0 and length > 0):
        return 0.0
    return float(min(CLAVICLE_NOISE_SIGMAS * np.arctan2(spread, length), np.radians(CLAVICLE_MAX_ALLOWANCE_DEG)))


def _widened(ranges: tuple, by: float) -> tuple:
    return tuple(r if r in (FREE, LOCKED) else (r[0] - by, r[1] + by) for r in ranges)


def anatomical_limits(fit=None) -> Limits:
    """Published normal ranges of motion with a margin (``ANATOMICAL_TABLE``), zero at the fitted
    skeleton's anatomy (the clavicles' droop, ``_clavicle_neutral``) when ``fit`` is given."""
    out: dict[int, JointLimit] = {}
    for left_name, row in ANATOMICAL_BONE_TO_TABLE.items():
        if row not in ANATOMICAL_CLAMPED_ROWS:
            continue
        ranges = _anatomical_ranges(row)
        # Hinges: flexion after the side angle (R = Rx Rz), as the solver composes them.
        order = "YXZ" if row == "hip" else "ZYX" if row in HINGE_ROWS else "XYZ"
        frame = _BODY if row in ("spine", "neck") else _LEFT_FRAMES[row]
        soft = np.radians(CLAVICLE_SOFT_DEG) if row == "clavicle" else 0.0
        out[J.BONE_INDEX[left_name]] = JointLimit(left_name, row, frame, order, tuple(ranges), soft=soft)
        if left_name.startswith("LEFT_"):
            right = left_name.replace("LEFT_", "RIGHT_")
            out[J.BONE_INDEX[right]] = JointLimit(right, row, mirror_frame(frame), order,
                                                  _mirror_ranges(ranges), soft=soft)
    if fit is not None:
        for b, jl in out.items():
            if jl.table_row == "clavicle":
                out[b] = replace(jl, ranges=_widened(jl.ranges, clavicle_noise_allowance(fit, jl.bone)))
    lim = Limits(out)
    if fit is not None:
        neutrals = {}
        for b, jl in lim.joints.items():
            if jl.table_row == "clavicle":
                n = _clavicle_neutral(fit, jl)
                if n is not None:
                    n = np.asarray(n, float)
                    n[0] = 0.0
                    neutrals[b] = n
        lim = lim.calibrated(neutrals)
    return lim


def make_limits(preset, fit=None) -> Limits | None:
    """``"anatomical"`` (the default), ``"thesis"`` (Table 1) or ``"off"`` (None); a ``Limits``
    passes through; True means the default, False / None off."""
    if isinstance(preset, Limits):
        return preset
    if preset is True:
        preset = DEFAULT_LIMITS
    if preset is False or preset is None or preset == "off":
        return None
    if preset == "anatomical":
        return anatomical_limits(fit)
    if preset == "thesis":
        return thesis_limits()
    raise ValueError(f"unknown limits {preset!r}; choose one of {', '.join(LIMIT_PRESETS)}")

"""Embedding, step 3: the joints the sphere graph is too coarse for, from the volume: the hips, knees
and ankles (``place_hips``), the centre line (``place_centre_line``: neck base, skull base, head
top, torso) and the shoulders and elbows (``place_shoulders``: from the armpit). Run after the
refinement, before the joints are symmetrized.

The discrete embedding puts the NECK on a sphere of the sphere graph big enough for a branching joint,
which on a realistic body is the top of the chest, not the base of the neck (the neck is thin), and
the head top on the highest sphere centre, which lies a head-radius below the top of the head (or on
the face). Both errors come from the graph's coarseness, not from a wrong reading of the limbs, and
the distance field settles them: on the character's mid-plane (or the plane through the embedded neck
when it is not symmetric), the depth of the volume along the up axis, ``profile(z)`` (the deepest
point of each horizontal line), narrows from the chest to the neck and widens again into the head.

* head top: where the centre line, going up from the neck, leaves the volume;
* NECK: the narrowest point of the profile between the chest and the head's widest point (the neck's
  waist), when the head is clearly wider than it (else the embedding's neck is kept);
* HEAD (the skull base): the rest skeleton's fraction of the way from the neck to the head top (a
  caricature's head is scaled about its neck base, so the fraction holds for big heads too);
* TORSO: half-way between the hips' mid-point and the neck, as in the rest skeleton.

Likewise the PELVIS, a branching joint, sits on a big sphere: on a wide or short-legged body the
belly, and the hips split off it come out high and close together. The crotch (where the mid-plane
line leaves the volume going down) fixes the hips' height, the legs' cross-sections their spread,
and the knee and ankle go at the rest skeleton's fractions of the hip height (every figure in
``docs/rigging.md``).
"""
from __future__ import annotations

import numpy as np

from ..core import joints as J
from .skeleton import PELVIS, SKELETON

# the head must be at least this much deeper than the neck's waist for the waist to count as the neck
NECK_WAIST_CONTRAST = 0.85
# how far below the embedded neck (and the shoulders) the waist is looked for, over the height
SEARCH_BELOW = 0.1
# the sampled half-width (front-back) of the mid-plane around the embedded neck, over the height
HALF_DEPTH = 0.25


def _profile(field, rotation, x0, y_centre, z_lo, z_hi, height):
    step = max(float(getattr(field, "h", 0.0)) * 0.5, 0.002 * height)
    zs = np.arange(z_lo, z_hi + step, step)
    ys = np.arange(y_centre - HALF_DEPTH * height, y_centre + HALF_DEPTH * height + step, step)
    Z, Y = np.meshgrid(zs, ys, indexing="ij")
    pts = np.stack([np.full(Z.size, x0), Y.ravel(), Z.ravel()], 1)
    depth = -field.evaluate(pts @ rotation).reshape(Z.shape)
    k = depth.argmax(1)
    return zs, depth[np.arange(len(zs)), k], ys[k]


def place_centre_line(field, rotation, joints: np.ndarray, height: float, ground: float,
                      mid: float | None = None) -> tuple[np.ndarray, dict]:
    """``joints`` (S,3) canonical frame (unit-cube scale) with NECK, HEAD, HEAD_TOP and TORSO
    re-placed from the volume; and what was found (for the diagnostics)."""
    out = joints.copy()
    top_j = SKELETON.index("HEAD_TOP")
    neck = joints[J.NECK]
    x0 = float(mid) if mid is not None else float(neck[0])
    z_lo = min(neck[2], joints[J.L_SHOULDER, 2], joints[J.R_SHOULDER, 2]) - SEARCH_BELOW * height
    zs, prof, yc = _profile(field, rotation, x0, float(neck[1]), z_lo, ground + 1.02 * height, height)
    info = {}
    start = int(np.searchsorted(zs, neck[2]))
    above = np.flatnonzero(prof[start:] <= 0)
    if start >= len(zs) or prof[min(start, len(zs) - 1)] <= 0 or not len(above) or above[0] < 2:
        info["centre_line"] = "kept the embedding's (the neck is not inside the volume's mid-plane)"
        return out, info
    i_top = start + int(above[0])          # first sample outside, going up from the neck
    # the top where the depth crosses zero, between the last sample inside and the first outside
    z_top = float(np.interp(0.0, [prof[i_top], prof[i_top - 1]], [zs[i_top], zs[i_top - 1]]))
    i_head = start + int(np.argmax(prof[start:i_top]))    # the head's widest point, above the neck
    out[top_j] = [x0, yc[i_top - 1], z_top]
    info["head_top_moved"] = float(np.linalg.norm(out[top_j] - joints[top_j]) / height)
    if i_head > 0:
        i_waist = int(np.argmin(prof[:i_head + 1]))
        if 0 < i_waist < i_head and prof[i_waist] < NECK_WAIST_CONTRAST * prof[i_head] \
                and prof[i_waist] < NECK_WAIST_CONTRAST * prof[:i_waist].max():
            out[J.NECK] = [x0, yc[i_waist], zs[i_waist]]
            info["neck_moved"] = float(np.linalg.norm(out[J.NECK] - neck) / height)
    rest = SKELETON.rest
    frac = (rest[J.HEAD, 2] - rest[J.NECK, 2]) / (rest[top_j, 2] - rest[J.NECK, 2])
    z_head = out[J.NECK, 2] + frac * (out[top_j, 2] - out[J.NECK, 2])
    # the skull base sits above the neck's axis (the depth peaks forward there, in the jaw)
    out[J.HEAD] = [x0, out[J.NECK, 1], z_head]
    out[J.TORSO] = 0.5 * (0.5 * (out[J.L_HIP] + out[J.R_HIP]) + out[J.NECK])
    return out, info


# the hip joints sit this fraction of their height above the crotch (MakeHuman 0.106, the TUNE
# caricatures 0.102-0.117: the ratio survives any scaling of the legs about the hips)
HIP_ABOVE_CROTCH = 0.107
# the crotch is looked for on the mid-plane within this front-back distance of the pelvis (over the
# height): wider, a tail from the lower back hides the gap between the legs
CROTCH_HALF_DEPTH = 0.06
# the legs' cross-section is measured this far below the crotch (over the height)
LEG_SECTION_BELOW = 0.02


def _deepest_along(field, rotation, fixed_axis, fixed, line_axis, line, y_centre, half, step):
    ys = np.arange(y_centre - half, y_centre + half + step, step)
    A, Y = np.meshgrid(line, ys, indexing="ij")
    pts = np.zeros((A.size, 3))
    pts[:, fixed_axis] = fixed
    pts[:, line_axis] = A.ravel()
    pts[:, 1] = Y.ravel()
    return (-field.evaluate(pts @ rotation)).reshape(A.shape).max(1)


def place_hips(field, rotation, joints: np.ndarray, height: float, ground: float,
               mid: float | None = None, graph=None, resplit_legs: bool = True) -> tuple[np.ndarray, dict]:
    """The hips from the crotch: going down the mid-plane from the pelvis, the first point outside
    the volume is the crotch (the top of the gap between the legs); the hips sit ``HIP_ABOVE_CROTCH``
    of their height above it, each over the middle of its leg's cross-section just below the crotch.
    With ``graph``, each leg is then re-split from its new hip to the embedded toe along the graph's
    shortest path in the rest proportions. The discrete embedding puts the pelvis on a sphere big
    enough for a branching joint: on a wide or short-legged body that is the belly, far above the
    legs' true top, and the hips come out high and close together."""
    out = joints.copy()
    info = {}
    pel = joints[PELVIS]
    x0 = float(mid) if mid is not None else float(pel[0])
    step = max(float(getattr(field, "h", 0.0)) * 0.5, 0.002 * height)
    zs = np.arange(pel[2], ground - step, -step)
    depth = _deepest_along(field, rotation, 0, x0, 2, zs, float(pel[1]), CROTCH_HALF_DEPTH * height, step)
    if not len(depth) or depth[0] <= 0:
        return out, info
    gap = np.flatnonzero(depth <= 0)
    if not len(gap):
        return out, info
    z_crotch = float(zs[gap[0]])
    z_hip = ground + (z_crotch - ground) / (1.0 - HIP_ABOVE_CROTCH)
    z_sec = z_crotch - LEG_SECTION_BELOW * height
    if z_sec <= ground or z_hip >= pel[2] + 0.1 * height:
        return out, info
    info["crotch_height"] = float((z_crotch - ground) / height)
    for hip, sign in ((J.L_HIP, 1.0), (J.R_HIP, -1.0)):
        xs = x0 + sign * np.arange(0.0, 0.4 * height, step)
        d = _deepest_along(field, rotation, 2, z_sec, 0, xs, float(pel[1]), CROTCH_HALF_DEPTH * height, step)
        inside = np.flatnonzero(d > 0)
        if not len(inside):
            return joints.copy(), {}
        a = inside[0]
        b = a
        while b + 1 < len(d) and d[b + 1] > 0:
            b += 1
        out[hip] = [0.5 * (xs[a] + xs[b]), joints[hip, 1], z_hip]
    if graph is not None and resplit_legs:
        rest = SKELETON.rest
        for side in ("LEFT", "RIGHT"):
            chain = [SKELETON.index(f"{side}_{n}") for n in ("HIP", "KNEE", "FOOT", "TOE")]
            start = int(np.argmin(np.linalg.norm(graph.centers - out[chain[0]], axis=1)))
            tip = int(np.argmin(np.linalg.norm(graph.centers - joints[chain[-1]], axis=1)))
            try:
                path = graph.path(start, tip)
            except ValueError:
                continue
            pts = np.concatenate([out[chain[0]][None], graph.centers[path[1:]]])
            arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
            if arc[-1] <= 0:
                continue
            # knee and ankle at the rest skeleton's heights over the hip's (the ratio a scaling of
            # the legs about the hips keeps), where the path down the leg first reaches them
            z_hip_leg = out[chain[0], 2] - ground
            for j in chain[1:-1]:
                z = ground + rest[j, 2] / rest[chain[0], 2] * z_hip_leg
                below = np.flatnonzero(pts[:, 2] <= z)
                if not len(below) or below[0] == 0:
                    continue
                i = below[0]
                t = (pts[i - 1, 2] - z) / max(pts[i - 1, 2] - pts[i, 2], 1e-12)
                out[j] = pts[i - 1] + t * (pts[i] - pts[i - 1])
    out[PELVIS] = 0.5 * (out[J.L_HIP] + out[J.R_HIP])
    return out, info


# the arm's cross-section is measured perpendicular to the arm (in the frontal plane), scanning from
# the wrist towards the mid-plane; the armpit is where the section's lower half first grows past
# ARMPIT_JUMP times the forearm's (the trunk's side below the arm)
ARMPIT_JUMP = 3.0
# the shoulder joint lies this far (over the height) inwards of the armpit along the arm, and this
# fraction of the arm's thickness there up from its lower side (the truth's: MakeHuman 0.031 / 0.58,
# the TUNE caricatures 0.027-0.034 / 0.49-0.62, the arm's length and the trunk's width change
# neither; 0.020-0.030 / 0.50-0.65 scored within 0.05% on TUNE, 0.025 / 0.57 best)
SHOULDER_IN_FROM_ARMPIT = 0.025
SHOULDER_UP_IN_ARM = 0.57
# a forearm thicker than this below its axis (over the height) is not an arm (the embedding's hand is
# in the trunk; MakeHuman and the caricatures: 0.015-0.025)
FOREARM_MAX_HALF = 0.035
# the sampled reach of the section above the arm's axis and front-back, over the height (below it:
# just past ARMPIT_JUMP times the thickest forearm)
ARM_SECTION_ABOVE = 0.06
ARM_SECTION_HALF_DEPTH = 0.05
# the found shoulder may move at most this far (over the height) from the embedded one
SHOULDER_MAX_MOVE = 0.12


def _arm_shoulder(field, rotation, shoulder, hand, height, x_mid, step):
    """The shoulder of one arm from its cross-sections, or None (see ``place_shoulders``)."""
    u = hand - shoulder
    u[1] = 0.0
    n_u = np.linalg.norm(u)
    if n_u <= 1e-9 or abs(u[0]) <= 1e-9:
        return None
    u /= n_u
    up = np.array([-u[2], 0.0, u[0]])
    up *= np.sign(up[2]) or 1.0
    # s: along the arm from the wrist inwards to the mid-plane; t: across it in the frontal plane
    ss = np.arange(0.0, abs(hand[0] - x_mid) / abs(u[0]), step)
    ts = np.arange(-(ARMPIT_JUMP * FOREARM_MAX_HALF * height + 2 * step), ARM_SECTION_ABOVE * height + step, step)
    # front-back only finds the arm wherever it lies: sampled at twice the step
    ys = np.arange(-ARM_SECTION_HALF_DEPTH * height, ARM_SECTION_HALF_DEPTH * height + step, 2 * step)
    i0 = int(np.argmin(np.abs(ts)))
    ts = ts - ts[i0]
    pts = (hand[None, None, None, :] - ss[:, None, None, None] * u + ts[None, :, None, None] * up
           + ys[None, None, :, None] * np.array([0.0, 1.0, 0.0]))
    depth = -field.evaluate(pts.reshape(-1, 3) @ rotation).reshape(len(ss), len(ts), len(ys))
    depth = depth.max(2)
    inside_axis = depth[:, i0] > 0
    # the first sample outside going down (up) from the axis, per section; the reach when none
    down = depth[:, i0::-1] <= 0
    below = np.where(down.any(1), down.argmax(1), down.shape[1]) * step
    upw = depth[:, i0:] <= 0
    above = np.where(upw.any(1), upw.argmax(1), upw.shape[1]) * step
    arm = np.flatnonzero(inside_axis)
    if len(arm) < 4:
        return None
    ref = float(np.median(below[arm[:max(4, len(arm) // 8)]]))
    if ref <= 0 or ref > FOREARM_MAX_HALF * height:
        return None
    jump = np.flatnonzero(inside_axis & (below > ARMPIT_JUMP * ref))
    if not len(jump) or jump[0] < 2:
        return None
    k = int(jump[0]) - 1            # the last section of the arm alone, at the armpit
    if not inside_axis[k]:
        return None
    s = ss[k] + SHOULDER_IN_FROM_ARMPIT * height
    t = -below[k] + SHOULDER_UP_IN_ARM * (below[k] + above[k])
    p = hand - s * u + t * up
    p[1] = shoulder[1]     # front-back: the refined joint's (the sections' deepest point is forward)
    return p


def place_shoulders(field, rotation, joints: np.ndarray, height: float, mid: float | None = None,
                    graph=None, resplit_arms: bool = True) -> tuple[np.ndarray, dict]:
    """The shoulders from the arms' cross-sections: scanning each arm (perpendicular to it, in the
    frontal plane) from the wrist towards the mid-plane, the armpit is the first section whose lower
    side drops far below the forearm's (the trunk's flank under the arm); the shoulder joint sits
    ``SHOULDER_IN_FROM_ARMPIT`` of the height further in, ``SHOULDER_UP_IN_ARM`` of the arm's
    thickness there up from its lower side. An arm where this finds nothing takes the other's mirror
    image (on a symmetric character) or keeps the embedding's shoulder. With ``graph``, each elbow
    is then re-split at the rest proportions along the graph path from the new shoulder to the hand.
    The embedding puts the shoulder where the neck->hand path's spheres first shrink, which on long
    arms and wide trunks lies out on the arm and low."""
    out = joints.copy()
    info = {}
    x_mid = float(mid) if mid is not None else float(joints[J.NECK, 0])
    step = max(float(getattr(field, "h", 0.0)) * 0.5, 0.004 * height)
    found = {}
    for side, sh, hand in (("LEFT", J.L_SHOULDER, J.L_HAND), ("RIGHT", J.R_SHOULDER, J.R_HAND)):
        p = _arm_shoulder(field, rotation, joints[sh].copy(), joints[hand].copy(), height, x_mid, step)
        if p is not None and np.linalg.norm(p - joints[sh]) <= SHOULDER_MAX_MOVE * height:
            found[side] = p
    if mid is not None and len(found) == 1:
        (side, p), = found.items()
        q = p.copy()
        q[0] = 2 * x_mid - p[0]
        found["RIGHT" if side == "LEFT" else "LEFT"] = q
    for side, p in found.items():
        sh = J.L_SHOULDER if side == "LEFT" else J.R_SHOULDER
        info[f"shoulder_moved_{side.lower()}"] = float(np.linalg.norm(p - joints[sh]) / height)
        out[sh] = p
        if graph is None or not resplit_arms:
            continue
        chain = [SKELETON.index(f"{side}_{n}") for n in ("SHOULDER", "ELBOW", "HAND")]
        start = int(np.argmin(np.linalg.norm(graph.centers - p, axis=1)))
        tip = int(np.argmin(np.linalg.norm(graph.centers - joints[chain[-1]], axis=1)))
        try:
            path = graph.path(start, tip)
        except ValueError:
            continue
        pts = np.concatenate([p[None], graph.centers[path[1:-1]], joints[chain[-1]][None]])
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        if arc[-1] <= 0:
            continue
        rest = SKELETON.rest[chain]
        seg = np.linalg.norm(np.diff(rest, axis=0), axis=1)
        target = seg[0] / seg.sum() * arc[-1]
        out[chain[1]] = [np.interp(target, arc, pts[:, k]) for k in range(3)]
    return out, info

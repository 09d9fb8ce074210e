"""Angular kinematics: joint positions -> local bone rotations + root translation, and back (FK).

Per bone, the thesis's method (§2.2): the rotation taking the bone's anatomical rest vector to the
measured vector. The measured vector starts at the bone's *solved* head (the parent's pose applied
to the rest offset), not at its measured head joint, and ends at the measured tail joint, so the
noise of every joint above does not add up down the chain (see ``FK_HEAD_AIMING``). A direction
leaves the twist about the bone free; we fix it so it never flips:

* PELVIS: aimed at TORSO, twist from the hips line (L_HIP - R_HIP is the bone's X).
* TORSO (chest): aimed at NECK, twist from the shoulders line; a NECK far from the shoulders'
  mid-point (a glitch) is replaced by that mid-point, smoothly (``NECK_TRUST_M``).
* NECK: aimed at HEAD, minimal twist relative to TORSO (the swing alone, as the thesis computes it).
* clavicles: aimed at the shoulder, no twist about the clavicle in its ASF frame (the table's rx is
  null), i.e. ry and rz of ``limits.py`` solved in closed form.
* upper arm / thigh: aimed at the elbow / knee; when the limb is bent, the twist puts the elbow /
  knee hinge axis (the bone's X) perpendicular to the shoulder-elbow-hand (hip-knee-foot) plane,
  with the sign that makes the bend a flexion. When the limb is near straight that plane is
  undefined (noise would spin it), so the twist is carried from the parent: the twist angle
  relative to the parent-carried frame (the minimal-twist swing of the parent's frame) is kept
  from the last fully bent frame, and is 0 (the minimal twist) until a bend has been seen. In
  between, it is blended toward the hinge plane by a smoothstep of the bend angle, so nothing
  jumps and a limb that straightens and bends again in the same plane keeps its twist.
* forearm / shin: hinges, the angle about the parent's (possibly clamped) X axis.
* HEAD, hands, feet: no measured tail, kept at rest relative to their parent.

Length channels (``STRETCH_BOUNDS``): a real body is not rigid between the 15 joints (the lower back,
the neck, the collar), so offline (``solve_track``) the TORSO, NECK, HEAD, shoulder and hip bones may
move their head along their parent's Y, bounded, by the part of each measured length change that stands
above the take's noise (``_wiener_shift``); ``Motion.stretch`` holds it, ``forward_kinematics`` and
the armature's pose-bone locations (``stretch_locations``) apply it. The live ``solve_frame`` keeps
rigid bones.

DOF limits (``limits.py``) are clamps applied top-down: each bone's parent-relative rotation is
clamped in its ASF frame and the children are solved relative to the clamped parent, so an
unlimited child (TORSO) still reaches its measured tail (NECK) from where the clamped parent put
its head, and a hinge re-measures its angle about its parent's clamped axis. The humerus and femur
clamps turn the twist back before they move the direction (``limits.TWIST_FIRST_ROWS``). ``solve_track`` first measures the subject's neutral
(:func:`calibrate_limits`) unless ``calibrate=False``.

Missing, NaN, coincident or degenerate joints make a bone unsolved for that frame; it then holds its
last good parent-relative rotation (the rest pose before the first good one), so the output is never
NaN. A twist whose reference is missing (hand lost, elbow still seen) holds the last twist angle.
An elbow or knee that has not been seen yet in the take (the start of a take, before a filter or
the tracker delivers it) is stood in for by two-bone IK from the solved shoulder / hip to the seen
hand / foot, so the limb is not held in the T-pose.

Output conventions (what Blender's pose bones take):
``local_quats[f, b]`` (w, x, y, z) is ``pose_bone.rotation_quaternion``: with D_b the bone's
armature-space rotation from rest to now and R_b its rest frame (columns = bone X, Y, Z),
``basis_b = R_b^T D_parent^T D_b R_b``. ``root_location[f]`` is the PELVIS pose bone's
``location``: the pelvis head's offset from its rest head ``(0, 0, pelvis_height)`` in armature
space, expressed in the PELVIS bone's rest axes: ``root_location = R_pelvis^T (p - rest_head)``
(for our rest frame that is (dx, dz, -dy)). ``Motion.armature_space_pelvis`` holds ``p`` itself.
Armature space is the level floor frame of :func:`floor_transform`: metres, the floor at z = 0, so
the root translation is real metres (the thesis's rule of three is gone).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import joints as J
from .limits import Limits, make_limits, thesis_limits
from .rotations import (axis_angle_to_matrix, cross, dot, euler_to_matrix, make_sign_continuous,
                        matrix_to_quat, normalize, quat_to_matrix, rot_x, rotate_about, signed_angle,
                        swing_vector)
from .skeleton_fit import (ANKLE_HEIGHT_PER_LEG, JOINT_BONE, STANCE_PERCENTILE, SkeletonFit,
                           build_rest_skeleton, stance_foot_heights)

# A segment shorter than this is two coincident joints, not a direction.
MIN_SEGMENT_M = 0.01
# Bend angles (degrees) between which the limb twist moves from "carried" to "hinge plane". The
# plane's normal is as noisy as sigma * sqrt(2) / (L sin(bend)): for Kinect's 1-2 cm on a 25 cm
# forearm that is 7-13 degrees of twist at a 32-degree bend. A wider band steadies raw Kinect
# limbs but projects more small bends onto a carried hinge (measured: raw MSRC-12/kinectron limb
# steps > 45 degrees 22 -> 15 going from 10..25 to 12..32; clean BVH re-FK 2.3 -> 2.7 mm).
# The chest aims at the measured NECK while it is within NECK_TRUST_M of the shoulders' mid-point,
# at that mid-point beyond NECK_DISTRUST_M (a glitch), smoothly in between. NiTE's NECK is a few
# centimetres above the mid-point (a 30-degree clavicle droop on a 17 cm clavicle is 8.5 cm); the
# validation's Kinect noise puts 99.9 % of the distances under 0.15 m.
NECK_TRUST_M = 0.15
NECK_DISTRUST_M = 0.30
BEND_FREE_DEG = 12.0
BEND_FULL_DEG = 32.0
_BEND_FREE, _BEND_FULL = np.radians(BEND_FREE_DEG), np.radians(BEND_FULL_DEG)

# How each bone is solved (see the module docstring).
_ROOT, _AIM_HINT, _AIM_MIN, _AIM_EULER, _AIM_HINGE, _HINGE, _LEAF = range(7)
# The pelvis point (the hips' mid-point, PELVIS's head) is appended to the 15 joints at this index.
_PELVIS16 = J.JOINT_COUNT
# FK_HEAD_AIMING. Every bone but the root is aimed from its solved (forward-kinematics) head, the parent's pose
# applied to the rest offset, not from its measured head joint. From the measured head each joint's
# error is the sum of every segment's sideways noise above it (a random walk down the chain: a hand
# carried the noise of the pelvis, TORSO, NECK, shoulder and elbow); from the solved head a joint
# keeps only its own sideways noise and the along-the-bone part of its parent's error. It also lets
# the chest reach the measured NECK when the root's tilt is locked (Table 1's hip row): aimed from
# the measured TORSO, the chest's lean was added to a TORSO held above the hips, so everything above
# it was off by the pelvis's tilt (measured on 19 noisy mocap clips, no filter: 53.7 -> 39.6 mm).

# LENGTH CHANNELS. A body is not a rigid 15-joint chain: the lower back bends about a pivot above and
# behind the hips' mid-point (the hips-to-TORSO distance of CMU 131_01 changes by 25 mm), the neck bends
# below the joint NiTE and the mocap mappings call NECK, and the collar's own motion moves the shoulder
# joint against the NECK (22-66 mm on the CMU clips), so no rotation of rigid bones reaches every joint.
# The bones named here may move their head along their parent's Y (a pose-bone ``location``, so they
# are unconnected bones in the armature), by at most the fraction of the parent's fitted length
# given. Bounds: the lumbar span lengthens by a third in full flexion at the skin (modified Schober
# test, Macrae & Wright 1969: 15 cm -> >= 20 cm) and much less between joint centres, the thoracic
# span about half as much; the head's centre moves about 15 % of the neck's length in full
# flexion/extension; the shoulder joint moves on the clavicle about the sternoclavicular joint, a
# few centimetres from NiTE's NECK, through 30-45 degrees of elevation and 15-30 degrees of
# protraction / retraction (Ludewig et al. 2009), i.e. up to a third of the NECK-shoulder distance.
# The clavicles and the shoulder girdle stay on the chest: a TORSO length change moves the NECK only.
# The hips are the one exception to "length": the PELVIS bone is aimed at TORSO with the hips' line as
# its twist, so the lower back's side bend (thoracolumbar lateral flexion: 35 degrees each way in
# AAOS's norms, the lumbar span between the hips and TORSO a part of it) tilts the hips' line against
# it; each hip moves along the pelvis by up to 0.35 of the hips' half width (sin 20 degrees), so the
# legs hang from where the hips are. The hips' mid-point is the PELVIS's head, so the two move
# opposite ways.
STRETCH_BOUNDS = {"TORSO": 0.15, "NECK": 0.10, "HEAD": 0.15, "LEFT_SHOULDER": 0.33, "RIGHT_SHOULDER": 0.33,
                  "LEFT_HIP": 0.35, "RIGHT_HIP": 0.35}
# How much of each length change is believed (_wiener_shift): a take's noise along a bone is read
# off its rigid bones, band by band (zero-phase Gaussian splits at these widths): the upper arms,
# forearms, thighs and shins (one bone each in the body and in every mocap skeleton) and the hips'
# width (the pelvis is one bone; a filter that smooths the trunk's joints more than the limbs'
# ends, as the bake default does, leaves the trunk's noise in slower bands than the limbs'), the
# larger of the two per band; each band of a length change keeps the Wiener gain 1 - k noise / power
# it has there. Clean mocap (rigid limbs) keeps every length change; a noisy take keeps only what
# stands above its noise, so its along-bone noise, which rigid bones remove, does not come back.
# k asks a band estimated from few independent samples to stand further above the noise
# (_wiener_shift); STRETCH_SIGNIFICANCE was chosen on the Bandai clips, where the true lengths do
# not change (every gain there is noise): at 4, against rigid bones, the solve of the noisy clips
# (1x-2x noise, with and without the bake filter) moves every metric's mean by at most 0.3 % and
# one clip's by at most 2.6 % (at 0: 0.9 % and 10.8 %); on the CMU clips, held out for it, by at
# most 0.01 %.
NOISE_REFERENCE_BONES = ("LEFT_SHOULDER", "RIGHT_SHOULDER", "LEFT_ELBOW", "RIGHT_ELBOW",
                         "LEFT_HIP", "RIGHT_HIP", "LEFT_KNEE", "RIGHT_KNEE")
STRETCH_BAND_SIGMAS_S = (0.05, 0.15, 0.5)
STRETCH_SIGNIFICANCE = 4.0
DEFAULT_RATE_HZ = 30.0
# Rounding, not noise: a length change below this is kept at no gain.
NOISE_FLOOR_M = 1e-6
# The bones that carry a length channel: unconnected in the armature, keyed ``location``.
LENGTH_CHANNEL_BONES = tuple(STRETCH_BOUNDS)


def _gaussian(x: np.ndarray, sigma: float) -> np.ndarray:
    """Zero-phase Gaussian smoothing along axis 0 of (F, K), mirrored at the ends."""
    if sigma <= 0 or len(x) < 2:
        return x.copy()
    r = int(np.ceil(3 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    pad = np.pad(x, ((r, r), (0, 0)), mode="symmetric" if r <= len(x) else "edge")
    out = np.empty_like(x)
    for c in range(x.shape[1]):
        out[:, c] = np.convolve(pad[:, c], k, mode="valid")
    return out


def _bands(x: np.ndarray, sigmas_frames) -> list[np.ndarray]:
    """(F, K) split into len(sigmas) + 1 bands, fastest first, that add up to ``x``."""
    out, rest = [], x
    for s in sigmas_frames:
        low = _gaussian(rest, s)
        out.append(rest - low)
        rest = low
    return out + [rest]


def _fill(x: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """(F, K) with the samples where not ``ok`` interpolated from the ok ones (held at the ends; 0
    for a column with none)."""
    out = np.where(ok, x, 0.0)
    t = np.arange(len(x))
    for c in np.flatnonzero(~ok.all(axis=0)):
        good = ok[:, c]
        out[:, c] = np.interp(t, t[good], x[good, c]) if good.any() else 0.0
    return out


def _robust_power(bands, ok: np.ndarray) -> np.ndarray:
    """(bands, K) each band's power over the ok frames, robustly: the squared MAD about zero
    scaled to a standard deviation, so a few glitched frames (a tracker's swapped or snapped joint,
    hundreds of millimetres) do not pass for a length change."""
    out = np.zeros((len(bands), ok.shape[1]))
    for c in range(ok.shape[1]):
        if ok[:, c].any():
            out[:, c] = [(1.4826 * np.median(np.abs(b[ok[:, c], c]))) ** 2 for b in bands]
    return out


def _band_power(x: np.ndarray, ok: np.ndarray, sigmas_frames) -> np.ndarray:
    return _robust_power(_bands(_fill(x, ok), sigmas_frames), ok)


def _length_noise(p16: np.ndarray, v16: np.ndarray, rules, sigmas_frames) -> np.ndarray:
    """(bands,) the take's noise power along a bone, per band: the larger of the median over the
    rigid limb bones and the hips' width, each its length's power about its median (see
    NOISE_REFERENCE_BONES)."""
    def column(head, tail):
        ok = v16[:, head] & v16[:, tail]
        if ok.sum() < 2:
            return None
        d = np.linalg.norm(p16[:, tail] - p16[:, head], axis=-1)
        return d - np.median(d[ok]), ok

    limbs = [c for c in (column(rules[J.BONE_INDEX[n]].head, rules[J.BONE_INDEX[n]].tail)
                         for n in NOISE_REFERENCE_BONES) if c is not None]
    hips = column(J.L_HIP, J.R_HIP)
    out = np.full(len(sigmas_frames) + 1, NOISE_FLOOR_M ** 2)
    if not limbs and hips is None:
        return np.full(len(sigmas_frames) + 1, np.inf)
    if limbs:
        power = _band_power(np.stack([c for c, _ in limbs], 1), np.stack([k for _, k in limbs], 1), sigmas_frames)
        out = np.maximum(out, np.median(power, axis=1))
    if hips is not None:
        out = np.maximum(out, _band_power(hips[0][:, None], hips[1][:, None], sigmas_frames)[:, 0])
    return out


def _independent_samples(n: np.ndarray, sigmas_frames) -> np.ndarray:
    """(bands, K) about how many independent samples ``n`` (K,) frames hold in each band: twice
    its bandwidth in cycles per frame (a Gaussian of width s passes up to 0.1325 / s) times n."""
    edges = [0.5] + [0.1325 / s for s in sigmas_frames] + [0.0]
    width = np.array([max(edges[k] - edges[k + 1], 1e-6) for k in range(len(edges) - 1)])
    return np.maximum(2.0 * width[:, None] * n[None], 1.0)


def _wiener_shift(raw: np.ndarray, ok: np.ndarray, noise: np.ndarray, sigmas_frames):
    """The believed part of measured length changes ``raw`` (F, K): each band scaled by its gain
    max(0, 1 - k noise / power), k = 1 + STRETCH_SIGNIFICANCE sqrt(2 / independent samples): a
    band's power estimated from a few independent samples (a slow band of a short take) must stand
    further above the noise. Returns (shift (F, K), gains (K, bands))."""
    bands = _bands(_fill(raw, ok), sigmas_frames)
    power = _robust_power(bands, ok)
    k = 1.0 + STRETCH_SIGNIFICANCE * np.sqrt(2.0 / _independent_samples(ok.sum(axis=0), sigmas_frames))
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = np.where(power > 0, np.maximum(0.0, 1.0 - k * noise[:, None] / power), 0.0)
    gain[:, ~ok.any(axis=0)] = 0.0
    shift = sum(g[None] * b for g, b in zip(gain, bands))
    return shift, gain.T


def stretch_limits(fit: SkeletonFit) -> np.ndarray:
    """(B,) metres: how far each bone's head may move along its parent (STRETCH_BOUNDS times the
    rest distance from the parent's head: the parent's length, or the hips' half width); 0 for
    the bones without a channel."""
    out = np.zeros(len(fit.parents))
    for name, frac in STRETCH_BOUNDS.items():
        b = J.BONE_INDEX[name]
        out[b] = frac * float(np.linalg.norm(fit.rest_heads[b] - fit.rest_heads[fit.parents[b]]))
    return out


def stretch_locations(fit: SkeletonFit, stretch) -> np.ndarray | None:
    """(F, B, 3) pose-bone locations (each bone's rest axes) that move each bone's head by
    ``stretch`` (F, B) along its parent's Y; None for None."""
    if stretch is None:
        return None
    s = np.asarray(stretch, float)
    frames = np.asarray(fit.rest_frames, float)
    axes = np.zeros((len(fit.parents), 3))
    for b, parent in enumerate(fit.parents):
        if parent >= 0:
            axes[b] = frames[b].T @ frames[parent][:, 1]
    return s[..., None] * axes


@dataclass
class Motion:
    bone_names: tuple
    local_quats: np.ndarray            # (F, B, 4) w, x, y, z, sign-continuous along frames
    root_location: np.ndarray          # (F, 3) PELVIS pose-bone location (its rest axes), metres
    solved: np.ndarray                 # (F, B) bool: measured this frame (False = held)
    armature_space_pelvis: np.ndarray  # (F, 3) pelvis head in armature (= floor) space, metres
    limit_violations: dict = field(default_factory=dict)  # {bone: {"rx": n, "ry": n, "rz": n}}
    limit_neutral: dict = field(default_factory=dict)     # {bone: (rx, ry, rz) degrees}, see calibrate_limits
    # (F, B) metres: how far each bone's head sits from its rest offset along its parent's Y (the
    # parent's length change, see STRETCH_BOUNDS); None = a rigid skeleton (the live path).
    stretch: np.ndarray | None = None
    stretch_gain: dict = field(default_factory=dict)      # {bone: per-band Wiener gains}, see _wiener_shift

    def __len__(self) -> int:
        return len(self.local_quats)

    def bone_locations(self, fit: SkeletonFit) -> np.ndarray | None:
        """(F, B, 3) the pose bones' ``location`` the stretch needs (each bone's rest axes; the
        root's own row is zero: its travel is ``root_location``), or None for a rigid motion."""
        return stretch_locations(fit, self.stretch)


@dataclass
class _BoneRule:
    kind: int
    head: int             # index into the 16 points (15 joints + pelvis point)
    tail: int             # index into the 16 points (= head for leaves)
    ref: tuple = (_PELVIS16, _PELVIS16)   # hint bones: X along ref[0] - ref[1]
    child: int = _PELVIS16                # limb bones: the far joint (hand / foot)
    sign: float = 1.0     # limb bones: hinge axis = sign * (bone dir x far segment dir)


def _p16(j: int) -> int:
    return _PELVIS16 if j == J.PELVIS_HEAD else j


def _rules() -> list[_BoneRule]:
    rules = []
    for i, b in enumerate(J.BONES):
        head = _p16(b.head)
        tail = head if b.tail == J.LEAF else b.tail
        if b.parent is None:
            rules.append(_BoneRule(_ROOT, head, tail, ref=(J.L_HIP, J.R_HIP)))
        elif b.tail == J.LEAF:
            rules.append(_BoneRule(_LEAF, head, tail))
        elif b.name == "TORSO":
            rules.append(_BoneRule(_AIM_HINT, head, tail, ref=(J.L_SHOULDER, J.R_SHOULDER)))
        elif b.name.endswith("CLAVICLE"):
            rules.append(_BoneRule(_AIM_EULER, head, tail))
        elif b.name.endswith(("_SHOULDER", "_HIP")):
            far = J.BONES[J.BONE_INDEX[b.name.replace("SHOULDER", "ELBOW").replace("HIP", "KNEE")]].tail
            # Flexion carries the far segment forward (elbow) or backward (knee); the sign makes the
            # hinge axis the bone's X with flexion the rotation the rest frame gives it.
            flex = J.FORWARD if b.name.endswith("_SHOULDER") else -J.FORWARD
            rest = J.REST_FRAMES[i]
            sign = float(np.sign(cross(rest[:, 1], flex) @ rest[:, 0]))
            rules.append(_BoneRule(_AIM_HINGE, head, tail, child=far, sign=sign))
        elif b.name.endswith(("_ELBOW", "_KNEE")):
            rules.append(_BoneRule(_HINGE, head, tail))
        else:
            rules.append(_BoneRule(_AIM_MIN, head, tail))
    return rules


@dataclass
class _Group:
    """Bones at one depth of the tree solved the same way, all at once (the live path's cost is
    numpy call overhead, so fewer, wider calls)."""
    hinge: bool
    bones: np.ndarray        # (K,)
    parents: np.ndarray      # (K,) into the world array, whose last slot is the identity
    rest: np.ndarray         # (K, 3, 3)
    rest_t: np.ndarray
    is_root: np.ndarray      # (K,) bool
    euler: np.ndarray        # positions within the group of the clavicles
    euler_frames: np.ndarray  # (E, 3, 3) their ASF frames
    euler_sign: np.ndarray   # (E,) +1 if the rest direction is the ASF +x, -1 if -x
    key: tuple = ()          # the bones as a tuple (the limits' cache key)
    hinge_ranges: list | None = None   # hinge groups: (sign, lo, hi) per bone, see Limits.hinge_range
    side_ranges: list | None | bool = False   # hinge groups: the side angle's (sign, lo, hi) per bone;
    #                                          None = free, False = locked at 0 (see HINGE_SIDE)
    twists: bool = True      # some bone of the group takes its twist from a reference
    offsets: np.ndarray | None = None   # (K, 3) rest head offset from the parent's head (armature space)
    head: np.ndarray | None = None      # (K,) head point index into the 16 points
    tail: np.ndarray | None = None
    length: np.ndarray | None = None    # (K,) fitted bone length
    hint: tuple = ()         # (positions in group, ref a, ref b) of the hint bones
    limb: tuple = ()         # (positions in group, far joint, sign) of the limb bones
    chest: int = -1          # position of the TORSO bone in the group (its aim is made robust)
    has_children: bool = True  # some bone of the group is the parent of a solved bone
    euler_frames_t: np.ndarray | None = None   # (E, 3, 3) their transposes
    parent_y: np.ndarray | None = None  # (K, 3) the parent's rest Y: where a length channel moves the head
    stretch: tuple = ()      # the length channels the group's bones carry, see _groups


def _groups(fit: SkeletonFit, rules: list[_BoneRule], frames_from: Limits,
            limited: bool = True) -> list[_Group]:
    nb = len(rules)
    depth = []
    for b in range(nb):
        d, p = 0, fit.parents[b]
        while p >= 0:
            d, p = d + 1, fit.parents[p]
        depth.append(d)
    keys = sorted({(depth[b], rules[b].kind == _HINGE, rules[b].kind == _ROOT)
                   for b in range(nb) if rules[b].kind != _LEAF})
    limits_m = stretch_limits(fit)
    channels = [J.BONE_INDEX[c] for c in STRETCH_BOUNDS]
    groups = []
    for d, hinge, root in keys:
        bones = np.array([b for b in range(nb) if rules[b].kind != _LEAF and depth[b] == d
                          and (rules[b].kind == _HINGE) == hinge and (rules[b].kind == _ROOT) == root])
        rest = fit.rest_frames[bones]
        euler = np.array([k for k, b in enumerate(bones) if rules[b].kind == _AIM_EULER], int)
        # The clavicles' ASF frames do not depend on which limits apply.
        table = frames_from.joints if all(int(bones[k]) in frames_from.joints for k in euler) \
            else thesis_limits().joints
        ef = np.stack([table[bones[k]].frame for k in euler]) if len(euler) else np.zeros((0, 3, 3))
        es = np.array([np.sign(ef[i][:, 0] @ J.BONES[bones[k]].rest_direction) for i, k in enumerate(euler)])
        ranges = None
        side = False
        if hinge:
            ranges = [frames_from.hinge_range(int(b), fit.rest_frames[b][:, 0]) for b in bones]
            ranges = None if any(r is None for r in ranges) else ranges
            if limited:
                side = [frames_from.side_range(int(b), fit.rest_frames[b][:, 2]) for b in bones]
                side = False if all(r is False for r in side) else (
                    None if any(r is None for r in side) else [(1.0, 0.0, 0.0) if r is False else r for r in side])
            else:
                side = None
        parents = np.asarray(fit.parents)[bones]
        offsets = np.array([fit.rest_heads[b] - fit.rest_heads[p] if p >= 0 else np.zeros(3)
                            for b, p in zip(bones, parents)])
        hint = [k for k, b in enumerate(bones) if rules[b].kind in (_ROOT, _AIM_HINT)]
        limb = [k for k, b in enumerate(bones) if rules[b].kind == _AIM_HINGE]
        # Length channels this group's bones carry: (position of the parent in the group, the
        # channel's bone, the joint its head is measured at (-1: the parent's own target, the chest's
        # robust NECK), its rest offset from the parent's head, its bound in metres).
        sk = [(k, c) for k, b in enumerate(bones) for c in channels if fit.parents[c] == int(b)]
        groups.append(_Group(hinge, bones, np.array([p if p >= 0 else nb for p in parents]),
                             rest, np.swapaxes(rest, -1, -2),
                             np.array([rules[b].kind == _ROOT for b in bones]), euler, ef, es,
                             tuple(int(b) for b in bones), ranges, side,
                             any(rules[b].kind in (_ROOT, _AIM_HINT, _AIM_HINGE) for b in bones),
                             offsets,
                             np.array([rules[b].head for b in bones]),
                             np.array([rules[b].tail for b in bones]),
                             np.asarray(fit.lengths)[bones],
                             (np.array(hint, int), np.array([rules[bones[k]].ref[0] for k in hint], int),
                              np.array([rules[bones[k]].ref[1] for k in hint], int)),
                             (np.array(limb, int), np.array([rules[bones[k]].child for k in limb], int),
                              np.array([rules[bones[k]].sign for k in limb])),
                             chest=next((k for k, b in enumerate(bones) if b == J.BONE_INDEX["TORSO"]), -1),
                             euler_frames_t=np.swapaxes(ef, -1, -2).copy(),
                             parent_y=np.array([fit.rest_frames[p][:, 1] if p >= 0 else np.zeros(3)
                                                for p in parents]),
                             stretch=(np.array([k for k, _ in sk], int), np.array([c for _, c in sk], int),
                                      np.array([-1 if rules[c].head == rules[bones[k]].tail else rules[c].head
                                                for k, c in sk], int),
                                      np.array([fit.rest_heads[c] - fit.rest_heads[bones[k]] for k, c in sk]).reshape(-1, 3),
                                      np.array([limits_m[c] for _, c in sk])),
                             has_children=any(fit.parents[c] in set(bones.tolist()) and rules[c].kind != _LEAF
                                              for c in range(nb))))
    return groups


def _rot_z(a) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    m = np.zeros(np.shape(a) + (3, 3))
    m[..., 0, 0] = c
    m[..., 0, 1] = -s
    m[..., 1, 0] = s
    m[..., 1, 1] = c
    m[..., 2, 2] = 1.0
    return m


def _smoothstep(x, lo, hi):
    t = np.minimum(np.maximum((x - lo) / (hi - lo), 0.0), 1.0)   # (np.clip costs twice this)
    return t * t * (3 - 2 * t)


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _ffill(ok: np.ndarray, values: np.ndarray, seed) -> np.ndarray:
    """Along axis 0: values[f] where ok[f], else the last ok value before f, else ``seed``.
    ``ok`` (F, K), ``values`` (F, K, ...), ``seed`` (K, ...)."""
    if ok.all():
        return values
    f = len(ok)
    idx = np.where(ok, np.arange(f)[:, None], -1)
    np.maximum.accumulate(idx, axis=0, out=idx)
    extra = values.ndim - 2
    take = np.maximum(idx, 0).reshape(idx.shape + (1,) * extra)
    held = np.take_along_axis(values, take, axis=0)
    seeded = (idx < 0).reshape(idx.shape + (1,) * extra)
    return np.where(seeded, np.asarray(seed)[None], held)


@dataclass
class _State:
    local: np.ndarray     # (B, 3, 3) last parent-relative rotation per bone
    twist: np.ndarray     # (B,) last twist angle relative to the carried frame
    anchor: np.ndarray    # (B,) twist of the last fully bent frame (limbs)
    pelvis: np.ndarray    # (3,) last pelvis head, armature space
    quat: np.ndarray      # (B, 4) last output, for sign continuity
    seen: np.ndarray = None   # (15,) bool: the joint has been valid in some frame so far

    @classmethod
    def rest(cls, fit: SkeletonFit) -> "_State":
        b = len(fit.bone_names)
        q = np.zeros((b, 4))
        q[:, 0] = 1
        return cls(np.tile(np.eye(3), (b, 1, 1)), np.zeros(b), np.zeros(b), fit.rest_heads[0].copy(), q,
                   np.zeros(J.JOINT_COUNT, bool))


class PoseSolver:
    """Joint positions -> pose. ``limits``: ``"anatomical"`` (published ranges of motion, zero at the
    fitted skeleton's anatomy; also True), ``"thesis"`` (Table 1, measured from the take's neutral,
    see :func:`calibrate_limits`), ``"off"`` (also False / None), or a ``Limits``.
    ``floor``: a 4x4 from :func:`floor_transform` applied to every input (None = the inputs are
    already in the level floor frame)."""

    def __init__(self, fit: SkeletonFit, limits: bool | str | Limits = True, floor: np.ndarray | None = None,
                 calibrate: bool = True, stretch: bool = True):
        self.fit = fit
        # Length channels (STRETCH_BOUNDS) in solve_track; the live solve_frame keeps rigid bones.
        self.stretch = bool(stretch)
        self._rules = _rules()
        self.limits: Limits | None = make_limits(limits, fit)
        anatomical = limits is True or limits == "anatomical"
        # The thesis's table (and a Limits given as is) is measured from the subject's neutral in
        # the take (calibrate_limits) and keeps it for later live frames; the table itself stays in
        # _table. The anatomical limits' zero is the fitted skeleton's anatomy: nothing to measure.
        self.calibrate = calibrate and not anatomical
        self._table = self.limits
        self.floor = None if floor is None else np.asarray(floor, float)
        rules = self._rules
        self._groups = _groups(fit, rules, self.limits or thesis_limits(), self.limits is not None)
        leaves = [b for b, r in enumerate(rules) if r.kind == _LEAF]
        self._leaves = (np.array(leaves), np.array([fit.parents[b] for b in leaves]))
        # Per limb bone (upper arm, thigh): its child (forearm, shin), and the solved bone and the
        # rest direction its middle joint's IK pole comes from (see _ik_middle).
        self._middle_child = np.zeros(len(rules), int)
        self._pole_bone = np.zeros(len(rules), int)
        self._pole_dir = np.zeros((len(rules), 3))
        for b, r in enumerate(rules):
            if r.kind == _AIM_HINGE:
                arm = J.BONES[b].name.endswith("_SHOULDER")
                self._middle_child[b] = next(c for c in range(len(rules)) if fit.parents[c] == b)
                self._pole_bone[b] = J.BONE_INDEX["TORSO" if arm else "PELVIS"]
                self._pole_dir[b] = J.DOWN if arm else J.FORWARD
        self._head = np.array([r.head for r in rules])
        self._tail = np.array([r.tail for r in rules])
        self._needs_twist = np.array([r.kind in (_ROOT, _AIM_HINT, _AIM_HINGE) for r in rules])
        self._state = _State.rest(fit)
        self._frames = fit.rest_frames
        self._frames_t = np.swapaxes(fit.rest_frames, -1, -2)

    def _segments_ok(self, p16, v16):
        """(F, B): both ends of the bone are seen and apart (coincident joints are a tracking
        failure, whatever the solved head says; a missing head holds the bone)."""
        seg = p16[:, self._tail] - p16[:, self._head]
        return v16[:, self._tail] & v16[:, self._head] & (dot(seg, seg) > MIN_SEGMENT_M ** 2)

    def _ik_middle(self, g: _Group, p16, v16, fill, root, world, dp) -> None:
        """Put the unseen middle joints (elbow, knee) of the group's limbs where two-bone IK from
        the solved shoulder / hip to the seen hand / foot puts them, in place, for the ``fill``
        (F, L) frames: the bend in the plane of the limb and a pole, backward for the elbows (they
        flex forward) and forward for the knees (of the chest and the pelvis bones, which are solved)."""
        lk, far, _ = g.limb
        bones = g.bones[lk]
        l1 = g.length[lk]
        l2 = np.asarray(self.fit.lengths)[self._middle_child[bones]]
        to_far, d = normalize(p16[:, far] - root)
        d = np.clip(d, np.abs(l1 - l2) + 1e-6, l1 + l2 - 1e-6)
        cos_a = np.clip((l1 ** 2 + d ** 2 - l2 ** 2) / (2 * l1 * d), -1.0, 1.0)
        trunk = world[:, self._pole_bone[bones]]                      # (F, L, 3, 3)
        pole = (trunk @ self._pole_dir[bones][..., None])[..., 0]
        side, sn = normalize(pole - to_far * dot(pole, to_far)[..., None])
        middle = root + l1[None, :, None] * (to_far * cos_a[..., None] + side * np.sqrt(1 - cos_a ** 2)[..., None])
        ok = fill & (sn > 1e-6)
        mid = g.tail[lk]
        p16[:, mid] = np.where(ok[..., None], middle, p16[:, mid])
        v16[:, mid] |= ok

    def _neck_target(self, p16, v16):
        """Where the chest aims: the measured NECK, unless it is far from the shoulders' mid-point
        (a glitch: NiTE's NECK sits between the shoulders, a few centimetres above), then drawn
        toward that mid-point, so one glitched joint cannot swing the chest and everything on it.
        Returns (target (F, 3), the frames it is the NECK itself (None: all))."""
        neck = p16[:, J.NECK]
        both = v16[:, J.L_SHOULDER] & v16[:, J.R_SHOULDER]
        if not both.any():
            return neck, None
        mid = 0.5 * (p16[:, J.L_SHOULDER] + p16[:, J.R_SHOULDER])
        d = neck - mid
        r2 = (d * d).sum(-1)
        if not (both & (r2 > NECK_TRUST_M ** 2)).any():
            return neck, None
        w = np.where(both, 1.0 - _smoothstep(np.sqrt(r2), NECK_TRUST_M, NECK_DISTRUST_M), 1.0)
        return w[:, None] * neck + (1 - w[:, None]) * mid, w >= 1.0

    def reset(self) -> None:
        """Forget the held pose (a new performer or a new take)."""
        self._state = _State.rest(self.fit)

    def calibrate_from(self, positions_m, valid) -> None:
        """Measure the subject's neutral for the limits from some frames (the live path: the frames
        the skeleton was fitted on, or a few seconds of warm-up); solve_track does it by itself."""
        if self._table is not None and self.calibrate:
            self.limits = calibrate_limits(self.fit, positions_m, valid, self._table, floor=self.floor)

    # -- public API ------------------------------------------------------------------------------
    def solve_frame(self, positions_m, valid) -> tuple[np.ndarray, np.ndarray]:
        """One live frame: (local_quats (B, 4) wxyz, root_location (3,)). Holds the last good pose."""
        q, loc, _, _ = self._solve(np.asarray(positions_m, float)[None], np.asarray(valid, bool)[None],
                                   self._state)
        return q[0], loc[0]

    def solve_track(self, positions_m, valid, rate_hz: float | None = None) -> Motion:
        """A whole take, vectorised over frames, from the rest pose (the live state is untouched).
        ``rate_hz`` (default DEFAULT_RATE_HZ) sets the length channels' bands in frames."""
        p = np.asarray(positions_m, float)
        v = np.asarray(valid, bool)
        if p.ndim != 3 or p.shape[1:] != (J.JOINT_COUNT, 3) or v.shape != p.shape[:2]:
            raise ValueError(f"solve_track: expected positions (F, 15, 3) and valid (F, 15), "
                             f"got {p.shape} and {v.shape}")
        if self.limits is not None and self.calibrate:
            self.limits = calibrate_limits(self.fit, p, v, self._table, floor=self.floor)
        if self.limits is not None:
            self.limits.reset_counts()
        rate = float(rate_hz) if rate_hz else DEFAULT_RATE_HZ
        q, loc, solved, pelvis = self._solve(p, v, _State.rest(self.fit), stretch_rate=rate if self.stretch else None)
        report = self.limits.violation_report() if self.limits is not None else {}
        neutral = self.limits.neutral_report() if self.limits is not None else {}
        shift, gains = self._last_stretch
        return Motion(self.fit.bone_names, q, loc, solved, pelvis, report, neutral, shift, gains)

    # -- the kernel --------------------------------------------------------------------------------
    def _solve(self, p: np.ndarray, v: np.ndarray, st: _State, stretch_rate: float | None = None):
        f = len(p)
        nb = len(self.fit.bone_names)
        if self.floor is not None:
            p = p @ self.floor[:3, :3].T + self.floor[:3, 3]
        v = v & np.isfinite(p).all(axis=-1)
        p = np.where(v[..., None], p, 0.0)
        pelvis = 0.5 * (p[:, J.L_HIP] + p[:, J.R_HIP])
        pelvis_ok = v[:, J.L_HIP] & v[:, J.R_HIP]
        p16 = np.concatenate([p, pelvis[:, None]], axis=1)
        v16 = np.concatenate([v, pelvis_ok[:, None]], axis=1)

        pel = _ffill(pelvis_ok[:, None], pelvis[:, None], st.pelvis[None])[:, 0]
        # Coincident measured joints are a tracking failure, whatever the solved head says.
        seg_ok = self._segments_ok(p16, v16)
        # Elbows / knees not seen yet in the take: until they are, the limb is solved through them
        # by two-bone IK to the hand / foot (holding the rest pose would hold a T-pose arm).
        unseen = None
        if not st.seen.all():
            unseen = ~(st.seen[None] | np.logical_or.accumulate(v, axis=0))
            st.seen = st.seen | v.any(axis=0)
            if not unseen.any():
                unseen = None
        shift = gains = noise = None
        if stretch_rate is not None:
            sigmas = [sg * stretch_rate for sg in STRETCH_BAND_SIGMAS_S]
            noise = _length_noise(p16, v16, self._rules, sigmas)
            shift = np.zeros((f, nb))
            gains = {}
            chain = np.zeros((f, nb + 1), bool)   # the bone and every bone above it solved this frame
            chain[:, nb] = True
        else:
            chain = None
        world = np.empty((f, nb + 1, 3, 3))
        world[:, nb] = np.eye(3)
        heads = np.empty((f, nb, 3))
        local = np.empty((f, nb, 3, 3))
        solved = np.zeros((f, nb), bool)
        for g in self._groups:
            bones = g.bones
            dp = world[:, g.parents]
            carried = dp @ g.rest
            if g.is_root.all():
                head = pel[:, None]
            elif shift is None:
                head = heads[:, g.parents] + (dp @ g.offsets[..., None])[..., 0]
            else:
                off = g.offsets[None] + shift[:, bones, None] * g.parent_y[None]
                head = heads[:, g.parents] + (dp @ off[..., None])[..., 0]
            if g.has_children:
                heads[:, bones] = head
            lk = g.limb[0]
            if unseen is not None and len(lk):
                fill = unseen[:, g.tail[lk]] & v16[:, g.limb[1]]
                if fill.any():
                    self._ik_middle(g, p16, v16, fill, head[:, lk], world, dp[:, lk])
                    seg_ok = self._segments_ok(p16, v16)
            target = p16[:, g.tail]
            trusted = None
            if g.chest >= 0:
                target = target.copy()
                target[:, g.chest], neck_ok = self._neck_target(p16, v16)
                if neck_ok is not None:
                    trusted = np.ones((f, len(bones)), bool)
                    trusted[:, g.chest] = neck_ok
            yg, n = normalize(target - head)
            ok = seg_ok[:, bones] & (n > MIN_SEGMENT_M)
            if g.hinge:
                a = dot(yg, carried[..., 1])
                c = dot(yg, carried[..., 2])
                ok = ok & (np.hypot(a, c) > 0.3)   # a segment along the hinge axis has no angle
                theta = np.arctan2(c, a)
                if self.limits is not None and g.hinge_ranges is not None:
                    theta = self.limits.clamp_hinge(bones, theta, g.hinge_ranges, ok)
                q = g.rest @ rot_x(theta) @ g.rest_t
                if g.side_ranges is not False:
                    # The side angle (HINGE_SIDE): what the hinge cannot reach while the parent's
                    # twist is carried, so a clean limb ends exactly at its measured far joint.
                    b = dot(yg, carried[..., 0])
                    side = np.arctan2(-b, np.hypot(a, c))
                    if self.limits is not None and g.side_ranges is not None:
                        side = self.limits.clamp_hinge(bones, side, g.side_ranges, ok, axis=2)
                    q = q @ g.rest @ _rot_z(side) @ g.rest_t
            elif not g.twists:
                q, ok = self._aim(g, dp, carried, yg, ok, None, None, None, st)
            else:
                k = len(bones)
                x_ref = np.zeros((f, k, 3))
                w_ref = np.zeros((f, k))
                tw_ok = np.repeat(~self._needs_twist[bones][None], f, axis=0)
                hk, ha, hz = g.hint
                if len(hk):
                    h = p16[:, ha] - p16[:, hz]
                    hn = np.sqrt(dot(h, h))
                    yh = yg[:, hk]
                    hp, hpn = normalize(h - yh * dot(h, yh)[..., None])
                    x_ref[:, hk] = hp
                    w_ref[:, hk] = 1.0
                    tw_ok[:, hk] = v16[:, ha] & v16[:, hz] & (hn > MIN_SEGMENT_M) & (hpn > 0.3 * hn)
                lk, lc, ls = g.limb
                if len(lk):
                    yl = yg[:, lk]
                    # The far segment from the solved tail, so the hinge plane holds the solved
                    # shoulder and elbow and the measured hand.
                    tail = head[:, lk] + yl * g.length[lk, None]
                    d2, n2 = normalize(p16[:, lc] - tail)
                    cr = cross(yl, d2)
                    sin_b = np.sqrt(dot(cr, cr))
                    x_ref[:, lk] = cr * (ls / np.maximum(sin_b, 1e-12))[..., None]
                    w_ref[:, lk] = _smoothstep(np.arctan2(sin_b, dot(yl, d2)), _BEND_FREE, _BEND_FULL)
                    tw_ok[:, lk] = v16[:, lc] & v16[:, g.tail[lk]] & (n2 > MIN_SEGMENT_M)
                q, ok = self._aim(g, dp, carried, yg, ok, x_ref, w_ref, tw_ok, st)
            if self.limits is not None and not (g.hinge and g.hinge_ranges is not None):
                q = self.limits.clamp_bones(g.key, q, ok)
            q = _ffill(ok, q, st.local[bones])
            st.local[bones] = q[-1]
            local[:, bones] = q
            world[:, bones] = dp @ q
            solved[:, bones] = ok
            if chain is not None:
                chain[:, bones] = ok & chain[:, g.parents]
            if shift is not None and g.stretch and len(g.stretch[0]):
                sk, child, joint, offset, lim = g.stretch
                # How far the measured joint lies along the solved parent beyond where its rest
                # offset puts it (a clamped parent is not lengthened toward where it could not
                # turn), its believed part, bounded.
                y = (world[:, bones[sk]] @ g.rest[sk])[..., 1]
                at = np.where((joint < 0)[None, :, None], target[:, sk], p16[:, np.maximum(joint, 0)])
                pred = head[:, sk] + (world[:, bones[sk]] @ offset[..., None])[..., 0]
                raw = dot(at - pred, y)
                # Only where the head itself was solved this frame: a held bone above puts it elsewhere.
                # Nor where the chest aims at the shoulders' mid-point instead of a glitched NECK.
                meas = chain[:, bones[sk]] & np.where(joint < 0, True, v16[:, np.maximum(joint, 0)])
                if trusted is not None:
                    meas &= trusted[:, sk]
                s, gk = _wiener_shift(raw, meas, noise, sigmas)
                shift[:, child] = np.minimum(np.maximum(s, -lim), lim)
                for c, gain in zip(child, gk):
                    gains[J.BONES[c].name] = tuple(float(x) for x in gain)
        self._last_stretch = (shift, gains or {})
        leaves, leaf_parents = self._leaves
        local[:, leaves] = np.eye(3)
        world[:, leaves] = world[:, leaf_parents]
        solved[:, leaves] = solved[:, leaf_parents]

        st.pelvis = pel[-1].copy()
        basis = self._frames_t[None] @ local @ self._frames[None]
        quats = make_sign_continuous(matrix_to_quat(basis), st.quat)
        st.quat = quats[-1].copy()
        root_loc = (pel - self.fit.rest_heads[0]) @ self._frames[0]
        return quats, root_loc, solved, pel

    @staticmethod
    def _aim(g: _Group, dp, carried, y, ok, x_ref, w, tw_ok, st: _State):
        """Aimed bones: the swing from the parent-carried rest frame to the measured direction, then
        the twist about it (see the module docstring)."""
        cx, cy = carried[..., 0], carried[..., 1]
        xm = swing_vector(cx, cy, y)
        opposite = dot(cy, y) < -0.99
        if opposite.any():
            xm = np.where(opposite[..., None], cx, xm)
        xm, xn = normalize(xm - y * dot(xm, y)[..., None])
        ok = ok & (xn > 1e-6)
        if g.is_root.any():
            # Without the hips line there is no pelvis orientation worth having: hold it whole.
            ok = np.where(g.is_root, ok & tw_ok, ok)
        if g.twists:
            tw = tw_ok & ok
            phi_ref = signed_angle(xm, x_ref, y)
            # The twist of the last frame whose reference was fully trusted is carried while the
            # reference fades (a straightening limb) and blended toward it as it returns; hint
            # bones have w = 1 (the reference itself), minimal-twist bones w = 0 (anchor stays 0).
            anchor = _ffill(tw & (w >= 1.0), phi_ref, st.anchor[g.bones])
            st.anchor[g.bones] = anchor[-1]
            phi = _ffill(tw, anchor + w * _wrap(phi_ref - anchor), st.twist[g.bones])
            st.twist[g.bones] = phi[-1]
            x = rotate_about(xm, y, phi)
        else:
            x = xm   # minimal twist (and the clavicles, solved in closed form below)
        m = np.empty(x.shape + (3,))
        m[..., 0], m[..., 1], m[..., 2] = x, y, cross(x, y)
        q = np.swapaxes(dp, -1, -2) @ m @ g.rest_t
        if len(g.euler):
            # Clavicles: rx (the twist about the clavicle) is null in the table, so the aim is
            # solved directly for (0, ry, rz) in the ASF frame: closed form, no twist to choose.
            e = g.euler
            a = g.euler_frames
            d = (g.euler_frames_t @ (np.swapaxes(dp[:, e], -1, -2) @ y[:, e][..., None]))[..., 0]
            d = d * g.euler_sign[:, None]
            ok[:, e] &= np.hypot(d[..., 0], d[..., 1]) > 0.2   # pointing straight ahead: no answer
            ry = np.arcsin(np.minimum(np.maximum(-d[..., 2], -1.0), 1.0))
            rz = np.arctan2(d[..., 1], d[..., 0])
            rot = euler_to_matrix(np.stack([np.zeros_like(ry), ry, rz], -1), "XYZ")
            q[:, e] = a @ rot @ np.swapaxes(a, -1, -2)
        return q, ok


# Angles whose zero the sensor's skeleton fixes rather than the pose (see Limits.calibrated):
# table row -> ASF axes (0 = rx, 1 = ry, 2 = rz) measured from the take.
CALIBRATED_DOFS = {"clavicle": (1, 2), "hip": (0, 2), "femur": (0,)}
MAX_NEUTRAL_DEG = {"clavicle": 45.0, "hip": 45.0, "femur": 30.0}
# The femur's neutral is measured standing: that knee straight and the thigh near vertical.
STANDING_DEG = 15.0


def _neutral(samples: np.ndarray, lo: float, hi: float) -> float:
    """The shift of the box [lo, hi] that fits the subject's samples: the median when the box can
    be put around it, else the nearest shift that still holds 96 % of the samples (a relaxed
    clavicle is at the bottom of its range, not in the middle), else the box centred on them."""
    med = float(np.median(samples))
    if lo == hi:                     # locked: lock at the subject's value
        return med
    p2, p98 = np.percentile(samples, [2, 98])
    low, high = p98 - hi, p2 - lo    # shifts that keep the 2..98 % band inside
    if low <= high:
        return float(np.clip(med, low, high))
    return float(0.5 * (p2 + p98) - 0.5 * (lo + hi))


def calibrate_limits(fit: SkeletonFit, positions_m, valid, limits: Limits | None = None,
                     floor: np.ndarray | None = None) -> Limits:
    """The table measured from this subject's neutral: an unlimited solve of the take, then for each
    ``CALIBRATED_DOFS`` angle the shift of its range that fits the frames that measured it (see
    :func:`_neutral`; for the femur only frames standing on that leg), capped
    (``MAX_NEUTRAL_DEG``) so a garbage take cannot switch a limit off. Other angles keep the
    T-pose's zero."""
    base = limits if limits is not None else thesis_limits()
    p = np.asarray(positions_m, float)
    v = np.asarray(valid, bool)
    free = PoseSolver(fit, limits=False, floor=floor, stretch=False).solve_track(p, v)
    rel = fit.rest_frames[None] @ quat_to_matrix(free.local_quats) @ np.swapaxes(fit.rest_frames, -1, -2)[None]
    if floor is not None:
        p = apply_transform(floor, p)
    neutrals = {}
    for b, jl in base.joints.items():
        axes = CALIBRATED_DOFS.get(jl.table_row)
        if not axes:
            continue
        use = free.solved[:, b].copy()
        if jl.table_row == "femur":
            name = J.BONES[b].name
            hip, knee, foot = (J.JOINT_INDEX[name.replace("HIP", k)] for k in ("HIP", "KNEE", "FOOT"))
            d1, _ = normalize(p[:, knee] - p[:, hip])
            d2, _ = normalize(p[:, foot] - p[:, knee])
            bend = np.degrees(np.arccos(np.clip(dot(d1, d2), -1, 1)))
            tilt = np.degrees(np.arccos(np.clip(-d1[:, 2], -1, 1)))
            use &= v[:, hip] & v[:, knee] & v[:, foot] & (bend < STANDING_DEG) & (tilt < STANDING_DEG)
        if use.sum() < 10:
            continue
        ang = base.angles(b, rel[use, b])
        lo, hi = jl.bounds(with_neutral=False)
        n = np.zeros(3)
        cap = np.radians(MAX_NEUTRAL_DEG[jl.table_row])
        for a in axes:
            n[a] = np.clip(_neutral(ang[:, a], lo[a], hi[a]), -cap, cap)
        neutrals[b] = n
    return base.calibrated(neutrals)


def forward_kinematics(fit: SkeletonFit, local_quats, root_location, return_world: bool = False,
                       stretch=None):
    """Joint positions (F, 15, 3) in armature space from pose-bone rotations and the root location,
    exactly as Blender poses the armature (see the module docstring). ``stretch`` (F, B), a
    ``Motion.stretch``: each bone's head moved along its parent's Y, as the pose-bone locations of
    :func:`stretch_locations` move it in Blender; None = rigid. With ``return_world`` also the
    bones' armature-space rotations D (F, B, 3, 3) and heads (F, B, 3)."""
    q = np.asarray(local_quats, float)
    loc = np.asarray(root_location, float)
    st = None if stretch is None else np.asarray(stretch, float)
    if q.ndim == 2:
        q, loc = q[None], loc[None]
        st = None if st is None else st.reshape(1, -1)
    basis = quat_to_matrix(q)
    frames = fit.rest_frames
    nb = len(fit.bone_names)
    f = len(q)
    world = np.empty((f, nb, 3, 3))
    heads = np.empty((f, nb, 3))
    for b in range(nb):
        parent = fit.parents[b]
        rel = frames[b] @ basis[:, b] @ frames[b].T
        if parent < 0:
            world[:, b] = rel
            heads[:, b] = fit.rest_heads[b] + loc @ frames[b].T
        else:
            world[:, b] = world[:, parent] @ rel
            offset = fit.rest_heads[b] - fit.rest_heads[parent]
            if st is not None:
                offset = offset + st[:, b, None] * frames[parent][:, 1]
                heads[:, b] = heads[:, parent] + (world[:, parent] @ offset[..., None])[..., 0]
            else:
                heads[:, b] = heads[:, parent] + world[:, parent] @ offset
    joints = heads[:, JOINT_BONE]
    if return_world:
        return joints, world, heads
    return joints


# -- the floor ---------------------------------------------------------------------------------

@dataclass
class FloorEstimate:
    matrix: np.ndarray      # (4, 4) Blender-space sensor coordinates -> level floor frame
    method: str             # "floor plane", "feet plane", "feet line", "feet level", "pelvis", "none"
    normal: np.ndarray      # the floor's up normal in sensor (Blender-axes) coordinates
    offset: float           # n . x of the floor's points, metres
    tilt_deg: float         # angle between the camera's up and the floor normal

    @property
    def camera_height(self) -> float:
        return -self.offset


def _level_transform(n: np.ndarray, offset: float) -> np.ndarray:
    """Rotate ``n`` onto +Z by the minimal rotation (keeps the camera's heading) and drop the floor to z = 0."""
    z = np.array([0.0, 0.0, 1.0])
    axis = cross(n, z)
    ang = np.arctan2(np.linalg.norm(axis), n @ z)
    r = axis_angle_to_matrix(axis, ang) if np.linalg.norm(axis) > 1e-12 else np.eye(3)
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = (0.0, 0.0, -offset)
    return t


def _robust_normal(normals: np.ndarray) -> np.ndarray:
    n, _ = normalize(np.median(normals, axis=0))
    close = normals @ n > np.cos(np.radians(5))
    if close.any():
        n, _ = normalize(normals[close].mean(axis=0))
    return n


def _fit_plane(points: np.ndarray, up: np.ndarray):
    """Least-squares plane through points, trimmed of outliers: (normal toward ``up``, centroid, spreads)."""
    keep = np.ones(len(points), bool)
    for _ in range(3):
        c = points[keep].mean(axis=0)
        _, s, vt = np.linalg.svd(points[keep] - c, full_matrices=False)
        n = vt[2] if vt[2] @ up >= 0 else -vt[2]
        r = (points - c) @ n
        mad = 1.4826 * np.median(np.abs(r[keep]))
        new = np.abs(r) <= max(3 * mad, 0.02)
        if new.sum() < 10 or (new == keep).all():
            break
        keep = new
    spreads = s / np.sqrt(max(keep.sum(), 1))
    return n, c, spreads, vt


def _leg_length(p: np.ndarray, v: np.ndarray) -> float | None:
    lens = []
    for hip, knee, foot in ((J.L_HIP, J.L_KNEE, J.L_FOOT), (J.R_HIP, J.R_KNEE, J.R_FOOT)):
        ok = v[:, hip] & v[:, knee] & v[:, foot]
        if ok.any():
            lens.append(np.linalg.norm(p[ok, hip] - p[ok, knee], axis=-1)
                        + np.linalg.norm(p[ok, knee] - p[ok, foot], axis=-1))
    if not lens:
        return None
    return float(np.median(np.concatenate(lens)))


# Feet must cover this much floor (standard deviation along a principal direction, metres) before
# their plane is trusted for the camera's tilt; below it the camera is assumed level about that axis.
MIN_FOOT_SPREAD_M = 0.12
MAX_FOOT_TILT_DEG = 35.0


def estimate_floor(positions_m, valid, floor_point_m=None, floor_normal=None,
                   foot_joint_height: float | None = None) -> FloorEstimate:
    """See :func:`floor_transform`; also says how the floor was found."""
    p = np.asarray(positions_m, float)
    v = np.asarray(valid, bool) & np.isfinite(p).all(axis=-1)
    up = np.array([0.0, 0.0, 1.0])

    if floor_point_m is not None and floor_normal is not None:
        fp = np.asarray(floor_point_m, float).reshape(-1, 3)
        fn = np.asarray(floor_normal, float).reshape(-1, 3)
        nn, nlen = normalize(fn)
        ok = np.isfinite(fp).all(-1) & np.isfinite(fn).all(-1) & (nlen > 1e-6)
        if ok.any():
            nn = nn[ok]
            nn = np.where((nn @ up)[:, None] < 0, -nn, nn)  # the floor's normal points up
            n = _robust_normal(nn)
            off = float(np.median(fp[ok] @ n))
            return FloorEstimate(_level_transform(n, off), "floor plane", n, off,
                                 float(np.degrees(np.arccos(np.clip(n @ up, -1, 1)))))

    leg = _leg_length(p, v)
    ankle = foot_joint_height if foot_joint_height is not None else (
        ANKLE_HEIGHT_PER_LEG * leg if leg is not None else 0.07)
    n = up
    method = "feet level"
    pts = None
    for _ in range(3):
        heights, pts = stance_foot_heights(p, v, n)
        if pts is None or len(pts) < 10:
            pts = None
            break
        normal, _, spread, vt = _fit_plane(pts, n)
        tilt_ok = np.degrees(np.arccos(np.clip(normal @ up, -1, 1))) < MAX_FOOT_TILT_DEG
        if spread[1] >= MIN_FOOT_SPREAD_M and tilt_ok:
            n, method = normal, "feet plane"
        elif spread[0] >= MIN_FOOT_SPREAD_M:
            # The feet moved along one line on the floor: the floor contains that direction, so
            # correct the tilt along it and assume none across it.
            e1 = vt[0]
            cand, _ = normalize(up - e1 * (up @ e1))
            if np.degrees(np.arccos(np.clip(cand @ up, -1, 1))) < MAX_FOOT_TILT_DEG:
                n, method = cand, "feet line"
    if pts is not None:
        heights, _ = stance_foot_heights(p, v, n)
        off = float(np.percentile(heights, STANCE_PERCENTILE)) - ankle
    elif (v[:, J.L_HIP] & v[:, J.R_HIP]).any():
        # No feet: a standing performer's trunk is vertical on average, so its median direction
        # stands in for the floor normal, and the hips are a leg's length above the floor.
        ok = v[:, J.L_HIP] & v[:, J.R_HIP]
        pel = J.pelvis_point(p[ok])
        trunk_ok = v[ok, J.NECK]
        if trunk_ok.sum() >= 10:
            cand, _ = normalize(np.median(normalize(p[ok][trunk_ok, J.NECK] - pel[trunk_ok])[0], axis=0))
            if np.degrees(np.arccos(np.clip(cand @ up, -1, 1))) < MAX_FOOT_TILT_DEG:
                n = cand
        if leg is None:
            thighs = [np.linalg.norm(p[m, h] - p[m, k], axis=-1)
                      for h, k in ((J.L_HIP, J.L_KNEE), (J.R_HIP, J.R_KNEE))
                      for m in [v[:, h] & v[:, k]] if m.any()]
            # Thigh and shin are about equal (Winter 0.245 H and 0.246 H); else a 1.75 m adult.
            leg = 2 * float(np.median(np.concatenate(thighs))) if thighs else 0.53 * 1.75 - 0.07
            ankle = foot_joint_height if foot_joint_height is not None else ANKLE_HEIGHT_PER_LEG * leg
        off = float(np.median(pel @ n)) - leg - ankle
        method = "pelvis"
    else:
        return FloorEstimate(np.eye(4), "none", up, 0.0, 0.0)
    return FloorEstimate(_level_transform(n, off), method, n, off,
                         float(np.degrees(np.arccos(np.clip(n @ up, -1, 1)))))


def floor_transform(positions_m, valid, floor_point_m=None, floor_normal=None,
                    foot_joint_height: float | None = None) -> np.ndarray:
    """4x4 mapping Blender-space sensor coordinates (metres) to a level world, floor at z = 0.

    ``floor_point_m`` / ``floor_normal`` (F, 3): the stream's floor plane per frame, already in
    Blender axes (``joints.nite_to_blender`` / ``nite_direction_to_blender``), NaN rows where the
    stream had none; the robust normal is the mean of the normals within 5 degrees of their median,
    the offset the median over frames. Without a plane the floor comes from the feet: per frame the
    lower foot (the stance foot), a trimmed plane fit through those points gives the camera's tilt
    when they cover the floor in two directions (a line of steps fixes the tilt along it only; a
    performer standing still leaves the camera assumed level), and the 10th percentile of their
    heights minus the foot joint's own height above the floor (``foot_joint_height``, by default
    in proportion to the leg, see ``skeleton_fit.ANKLE_HEIGHT_PER_LEG``) gives the floor.

    The rotation is the minimal one taking the floor normal to +Z, so the camera keeps its heading
    and sits at (0, 0, camera height). Distances are untouched: real metres, no rescaling.
    """
    return estimate_floor(positions_m, valid, floor_point_m, floor_normal, foot_joint_height).matrix


def apply_transform(matrix: np.ndarray, positions) -> np.ndarray:
    """Apply a 4x4 to points (..., 3); NaNs stay NaN."""
    m = np.asarray(matrix, float)
    return np.asarray(positions, float) @ m[:3, :3].T + m[:3, 3]


# -- the clavicles' pivot ------------------------------------------------------------------------
# NiTE's (and a mocap skeleton's) NECK is not where the clavicle turns: the NECK-shoulder distance
# changes as the shoulder rises or comes forward (by 60 mm on a CMU clip with the arms overhead),
# so a clavicle rooted at the NECK puts the shoulder, and the arm hanging from it, off by that much.
# The pivot is fitted as the centre of the sphere the shoulders move on in the chest's frame
# (both sides pooled, mirrored); it is used only when it makes the clavicle's length markedly
# steadier (PIVOT_MIN_GAIN), lies within PIVOT_MAX_FRACTION of the NECK-shoulder distance and
# leaves a clavicle of at least PIVOT_MIN_LENGTH of it, so a performer who hardly moves the
# shoulders (an ill-posed sphere: a tiny one around the shoulder itself) keeps the NECK.
PIVOT_MIN_GAIN = 0.6
PIVOT_MAX_FRACTION = 0.9
PIVOT_MIN_LENGTH = 0.3
PIVOT_MIN_FRAMES = 30
PIVOT_PASSES = 2


def fit_clavicle_pivots(fit: SkeletonFit, positions_m, valid) -> SkeletonFit:
    """``fit`` with its clavicles rooted at their fitted pivot (see ``PIVOT_MIN_GAIN``), or ``fit``
    itself when the take does not determine one. ``positions_m`` in the fit's floor frame."""
    from dataclasses import replace as _replace
    p = np.asarray(positions_m, float)
    v = np.asarray(valid, bool) & np.isfinite(p).all(axis=-1)
    if len(p) < PIVOT_MIN_FRAMES:
        return fit
    motion = PoseSolver(fit, limits=False, calibrate=False, stretch=False).solve_track(p, v)
    _, world, heads = forward_kinematics(fit, motion.local_quats, motion.root_location, return_world=True)
    torso = J.BONE_INDEX["TORSO"]
    neck = heads[:, J.BONE_INDEX["NECK"]]
    local = []
    for joint, flip in ((J.L_SHOULDER, 1.0), (J.R_SHOULDER, -1.0)):
        ok = v[:, joint] & v[:, J.NECK] & motion.solved[:, torso]
        u = (np.swapaxes(world[ok, torso], -1, -2) @ (p[ok, joint] - neck[ok])[..., None])[..., 0]
        local.append(u * (flip, 1.0, 1.0))
    u = np.concatenate(local)
    if len(u) < 2 * PIVOT_MIN_FRAMES:
        return fit
    # Algebraic sphere fit |u|^2 = 2 u.c + k, trimmed once of outliers.
    keep = np.ones(len(u), bool)
    for _ in range(PIVOT_PASSES):
        a = np.column_stack([2 * u[keep], np.ones(keep.sum())])
        sol, *_ = np.linalg.lstsq(a, (u[keep] ** 2).sum(-1), rcond=None)
        c = sol[:3]
        r = np.linalg.norm(u - c, axis=-1)
        med = np.median(r[keep])
        mad = 1.4826 * np.median(np.abs(r[keep] - med))
        keep = np.abs(r - med) <= max(3 * mad, 1e-3)
    before = np.linalg.norm(u[keep], axis=-1)
    after = np.linalg.norm(u[keep] - c, axis=-1)
    length = float(np.median(after))
    original = float(np.median(before))
    if not (np.isfinite(c).all() and np.std(after) < PIVOT_MIN_GAIN * np.std(before)
            and np.linalg.norm(c) <= PIVOT_MAX_FRACTION * original and length >= PIVOT_MIN_LENGTH * original):
        return fit
    lengths = {n: float(fit.lengths[J.BONE_INDEX[n]]) for n in J.BONE_INDEX if J.BONES[J.BONE_INDEX[n]].tail != J.LEAF}
    lengths["LEFT_CLAVICLE"] = lengths["RIGHT_CLAVICLE"] = length
    out = build_rest_skeleton(lengths, fit.hip_half_width, fit.foot_joint_height, dict(fit.stats),
                              clavicle_offset=c)
    d, _ = normalize(np.median(u[keep] - c, axis=0))
    out = _replace(out, shoulder_half_width=fit.shoulder_half_width, clavicle_offset=c, clavicle_direction=d)
    out.stats["clavicle_pivot"] = {"offset_m": [float(x) for x in c], "length_m": length,
                                   "spread_before_m": float(np.std(before)), "spread_after_m": float(np.std(after))}
    return out

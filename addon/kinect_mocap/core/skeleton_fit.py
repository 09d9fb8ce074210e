"""Fit the capture armature to the performer: robust bone lengths from a take, then a T-pose rest.

The result lives in *armature space*: Blender axes, metres, the armature origin on the floor under
the pelvis, the PELVIS head at ``(0, 0, pelvis_height)``, the performer facing -Y with the left side
at +X (see ``joints.py``). ``pelvis_height`` is the legs' length plus the height of the NiTE foot
joint above the floor, so a root translation measured in a floor frame (``solve.floor_transform``)
puts the armature's feet where the performer's were.

Lengths: every bone with a measured tail (``MEASURED``) is the median over frames where both of its
ends are valid, after a 3-sigma (MAD) trim, pooled with its mirror bone so left and right are equal.
The clavicles are bones from the NECK joint, so their length is the measured NECK-shoulder distance
(on NiTE's skeleton the NECK sits above the shoulder line, so that is a little more than half the
shoulder width; a solved pose reproduces the shoulders exactly). The hips are offsets of the
PELVIS head, the hips' mid-point, by half the measured hip width.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import joints as J

# Winter, "Biomechanics and Motor Control of Human Movement": ankle (malleolus) height 0.039 H and
# hip (greater trochanter) height 0.530 H, so the foot joint sits at 0.039 / 0.491 of the
# hip-to-ankle length above the floor. Used when no floor is known to measure it against.
ANKLE_HEIGHT_PER_LEG = 0.039 / (0.530 - 0.039)

# Leaf bones have no measured tail; their lengths follow their parents (Winter's segment tables:
# the NiTE head joint sits mid-head, hands are measured to the palm, the foot joint at the ankle).
LEAF_LENGTH_FRACTION = {"HEAD": ("NECK", 0.5), "HAND": ("ELBOW", 0.35), "FOOT": ("KNEE", 0.5)}

# Bones whose length is measured: name -> (head joint or PELVIS_HEAD, tail joint).
MEASURED = {b.name: (b.head, b.tail) for b in J.BONES if b.tail != J.LEAF}

# Samples further than this many robust standard deviations from the median are dropped.
TRIM_SIGMAS = 3.0


@dataclass
class SkeletonFit:
    bone_names: tuple
    parents: tuple
    rest_heads: np.ndarray     # (B, 3) armature space, metres
    rest_tails: np.ndarray     # (B, 3)
    rest_frames: np.ndarray    # (B, 3, 3) columns = Blender bone X, Y, Z (Y along the bone)
    lengths: np.ndarray        # (B,)
    hip_half_width: float = 0.0
    foot_joint_height: float = 0.0
    # Half the shoulders' distance: with the clavicles' length (from NECK), how far NiTE's NECK sits
    # above the shoulder line, the clavicles' anatomical zero (limits.anatomical_limits).
    shoulder_half_width: float = 0.0
    # The clavicles' pivot (left side, from the NECK joint, armature rest axes) and their mean
    # direction from it in the chest's frame, when solve.fit_clavicle_pivots found them.
    clavicle_offset: np.ndarray | None = None
    clavicle_direction: np.ndarray | None = None
    stats: dict = field(default_factory=dict)   # per measured bone: samples used, spread (m)

    @property
    def pelvis_height(self) -> float:
        return float(self.rest_heads[J.BONE_INDEX["PELVIS"], 2])

    def joint_rest_positions(self) -> np.ndarray:
        """(15, 3) rest positions of the NiTE joints: each joint is the head of the bone named after it."""
        return self.rest_heads[JOINT_BONE].copy()

    def stature_estimate(self) -> float:
        """Floor to the top of the HEAD leaf bone, in metres."""
        return float(self.rest_tails[J.BONE_INDEX["HEAD"], 2])


# For each of the 15 joints, the bone whose head it is (TORSO -> TORSO bone, L_HIP -> LEFT_HIP...).
JOINT_BONE: np.ndarray = np.array([J.BONE_INDEX[name] for name in J.JOINTS])


def _segment_samples(positions: np.ndarray, valid: np.ndarray, head: int, tail: int) -> np.ndarray:
    if head == J.PELVIS_HEAD:
        hp = J.pelvis_point(positions)
        hv = valid[:, J.L_HIP] & valid[:, J.R_HIP]
    else:
        hp, hv = positions[:, head], valid[:, head]
    ok = hv & valid[:, tail]
    d = np.linalg.norm(positions[:, tail] - hp, axis=-1)[ok]
    return d[np.isfinite(d) & (d > 1e-4)]


def _trim(samples: np.ndarray) -> np.ndarray:
    """Drop gross outliers (swapped joints, tracking glitches) by the median absolute deviation."""
    if len(samples) < 3:
        return samples
    med = np.median(samples)
    mad = 1.4826 * np.median(np.abs(samples - med))
    keep = np.abs(samples - med) <= max(TRIM_SIGMAS * mad, 1e-4)
    return samples[keep]


def _mirror_name(name: str) -> str | None:
    if name.startswith("LEFT_"):
        return "RIGHT_" + name[5:]
    if name.startswith("RIGHT_"):
        return "LEFT_" + name[6:]
    return None


def _joint_label(j: int) -> str:
    return "the hips' mid-point" if j == J.PELVIS_HEAD else J.JOINTS[j]


# Left and right are pooled (halving the variance of a short or noisy take) unless their medians
# differ by more than this many standard errors: then the performer (or the mocap skeleton) is
# asymmetric and each side keeps its own length.
SIDE_DIFFER_SIGMAS = 4.0
MIN_SIDE_SAMPLES = 10


def _sides_differ(a: np.ndarray, b: np.ndarray) -> bool:
    if len(a) < MIN_SIDE_SAMPLES or len(b) < MIN_SIDE_SAMPLES:
        return False
    # The standard error of a median, 1.2533 sigma / sqrt(n), with sigma from the MAD; a floor of
    # 0.5 mm for the exact (noise-free) case, where any difference is real.
    se = [1.2533 * max(1.4826 * np.median(np.abs(x - np.median(x))), 1e-4) / np.sqrt(len(x)) for x in (a, b)]
    diff = abs(float(np.median(a) - np.median(b)))
    return diff > max(SIDE_DIFFER_SIGMAS * float(np.hypot(*se)), 5e-4)


def measure_lengths(positions_m: np.ndarray, valid: np.ndarray) -> tuple[dict, float, dict]:
    """Robust, left/right-symmetrised lengths of the measured bones, the hips' half-width, stats."""
    pooled: dict[str, np.ndarray] = {}
    for name, (head, tail) in MEASURED.items():
        pooled[name] = _trim(_segment_samples(positions_m, valid, head, tail))
    lengths, stats = {}, {}
    for name, (head, tail) in MEASURED.items():
        mirror = _mirror_name(name)
        own = pooled[name]
        s = own if mirror is None or _sides_differ(own, pooled[mirror]) else \
            np.concatenate([own, pooled[mirror]])
        if len(s) == 0:
            also = f" (nor its mirror {mirror})" if mirror else ""
            raise ValueError(
                f"skeleton fit: bone {name}{also} is never measured: no frame has both "
                f"{_joint_label(head)} and {_joint_label(tail)} valid")
        lengths[name] = float(np.median(s))
        stats[name] = {"samples": int(len(s)), "spread_m": float(np.std(s))}
    hw = _trim(_segment_samples(positions_m, valid, J.L_HIP, J.R_HIP))
    if len(hw) == 0:
        raise ValueError("skeleton fit: the hips' width is never measured: no frame has both "
                         "LEFT_HIP and RIGHT_HIP valid")
    stats["hip_width"] = {"samples": int(len(hw)), "spread_m": float(np.std(hw))}
    return lengths, 0.5 * float(np.median(hw)), stats


def build_rest_skeleton(lengths: dict[str, float], hip_half_width: float,
                        foot_joint_height: float, stats: dict | None = None,
                        clavicle_offset=None) -> SkeletonFit:
    """T-pose along ``joints.BONES`` rest directions with the given lengths of the measured bones.

    ``lengths`` needs every bone with a measured tail (``MEASURED``); leaf lengths are derived."""
    missing = [n for n in MEASURED if n not in lengths]
    if missing:
        raise ValueError(f"build_rest_skeleton: lengths missing for {', '.join(missing)}")
    full = dict(lengths)
    for b in J.BONES:
        if b.tail == J.LEAF:
            kind = b.name.split("_")[-1]
            parent_kind, frac = LEAF_LENGTH_FRACTION[kind]
            full[b.name] = frac * full[b.parent]
    side_leg = "LEFT_HIP", "LEFT_KNEE"
    pelvis_h = foot_joint_height + full[side_leg[0]] + full[side_leg[1]]
    heads = np.zeros((J.BONE_COUNT, 3))
    tails = np.zeros((J.BONE_COUNT, 3))
    for i, b in enumerate(J.BONES):
        if b.parent is None:
            head = np.array([0.0, 0.0, pelvis_h])
        elif b.name in ("LEFT_HIP", "RIGHT_HIP"):
            lateral = J.LEFT if b.side == "L" else J.RIGHT
            head = heads[J.BONE_INDEX["PELVIS"]] + lateral * hip_half_width
        else:
            # Connected bones and the clavicles (which start at the NECK joint, the TORSO's tail,
            # or at their fitted pivot: ``clavicle_offset`` from it, left side, mirrored right).
            head = tails[J.BONE_INDEX[b.parent]]
            if b.name.endswith("CLAVICLE") and clavicle_offset is not None:
                off = np.asarray(clavicle_offset, float)
                head = head + (off if b.side == "L" else off * (-1.0, 1.0, 1.0))
        heads[i] = head
        tails[i] = head + np.asarray(b.rest_direction) * full[b.name]
    return SkeletonFit(
        bone_names=tuple(b.name for b in J.BONES), parents=J.BONE_PARENT,
        rest_heads=heads, rest_tails=tails, rest_frames=J.REST_FRAMES.copy(),
        lengths=np.array([full[b.name] for b in J.BONES]),
        hip_half_width=float(hip_half_width), foot_joint_height=float(foot_joint_height),
        stats=stats or {})


def stance_foot_heights(positions_m: np.ndarray, valid: np.ndarray, up=(0.0, 0.0, 1.0)):
    """Per frame, the lower of the valid feet along ``up`` (the stance foot while walking):
    (heights (N,), points (N, 3)), or (None, None) when no foot is ever valid."""
    up = np.asarray(up, float)
    feet = positions_m[:, [J.L_FOOT, J.R_FOOT]]
    ok = valid[:, [J.L_FOOT, J.R_FOOT]] & np.isfinite(feet).all(-1)
    h = np.where(ok, np.nan_to_num(feet) @ up, np.inf)
    lower = np.argmin(h, axis=1)
    rows = ok.any(axis=1)
    if not rows.any():
        return None, None
    idx = np.nonzero(rows)[0]
    return h[idx, lower[idx]], feet[idx, lower[idx]]


# The stance foot's height over the take: a low percentile, robust to the swing phase (heel off)
# and to a few frames of feet tracked below the floor.
STANCE_PERCENTILE = 10


def measured_foot_height(positions_m: np.ndarray, valid: np.ndarray, floor_height: float) -> float | None:
    """Height of the foot joints above a known floor (z = floor_height)."""
    h, _ = stance_foot_heights(positions_m, valid)
    if h is None:
        return None
    return float(np.clip(np.percentile(h, STANCE_PERCENTILE) - floor_height, 0.0, 0.3))


# A frame is used for the fit when every joint is seen and every measured segment is within
# PLAUSIBLE_SIGMAS robust deviations (or PLAUSIBLE_FRACTION) of its median over the take's complete
# frames: a swapped, occluded-and-guessed or glitched joint disqualifies the whole frame. Used when at
# least MIN_FIT_FRAMES frames qualify, else every frame counts per bone as before.
PLAUSIBLE_SIGMAS = 3.0
PLAUSIBLE_FRACTION = 0.08
MIN_FIT_FRAMES = 10


def fit_frames(positions_m: np.ndarray, valid: np.ndarray) -> np.ndarray | None:
    """(F,) bool: the complete, plausible frames of a take (see ``PLAUSIBLE_SIGMAS``), or None
    when fewer than ``MIN_FIT_FRAMES`` qualify."""
    complete = valid.all(axis=1)
    if complete.sum() < MIN_FIT_FRAMES:
        return None
    p = positions_m[complete]
    ok = np.ones(len(p), bool)
    for head, tail in list(MEASURED.values()) + [(J.L_HIP, J.R_HIP)]:
        hp = J.pelvis_point(p) if head == J.PELVIS_HEAD else p[:, head]
        d = np.linalg.norm(p[:, tail] - hp, axis=-1)
        med = np.median(d)
        mad = 1.4826 * np.median(np.abs(d - med))
        ok &= np.abs(d - med) <= max(PLAUSIBLE_SIGMAS * mad, PLAUSIBLE_FRACTION * med, 1e-3)
    if ok.sum() < MIN_FIT_FRAMES:
        return None
    out = np.zeros(len(valid), bool)
    out[np.flatnonzero(complete)[ok]] = True
    return out


def fit_skeleton(positions_m, valid, floor_height: float | None = None) -> SkeletonFit:
    """Bone lengths fitted robustly from a take, rest pose a T-pose with those lengths.

    ``positions_m`` (F, 15, 3) in Blender axes and metres, in any rigid frame (lengths do not depend
    on it). ``floor_height`` is the floor's z in that frame (0.0 for the output of
    ``solve.floor_transform``): the foot joints' rest height is then measured against it. ``None``
    means no floor is known, and the foot joint's height is taken in proportion to the leg.
    """
    p = np.asarray(positions_m, float)
    v = np.asarray(valid, bool)
    if p.ndim != 3 or p.shape[1:] != (J.JOINT_COUNT, 3):
        raise ValueError(f"fit_skeleton: positions must be (F, {J.JOINT_COUNT}, 3), got {p.shape}")
    if v.shape != p.shape[:2]:
        raise ValueError(f"fit_skeleton: valid must be {p.shape[:2]}, got {v.shape}")
    v = v & np.isfinite(p).all(axis=-1)
    use = fit_frames(p, v)
    if use is not None:
        v = v & use[:, None]
    lengths, hw, stats = measure_lengths(p, v)
    stats["fit_frames"] = int(v.any(axis=1).sum() if use is None else use.sum())
    sw = _trim(_segment_samples(p, v, J.L_SHOULDER, J.R_SHOULDER))
    leg = lengths["LEFT_HIP"] + lengths["LEFT_KNEE"]
    foot_h = None if floor_height is None else measured_foot_height(p, v, float(floor_height))
    if foot_h is None:
        foot_h = ANKLE_HEIGHT_PER_LEG * leg
    fit = build_rest_skeleton(lengths, hw, foot_h, stats)
    fit.shoulder_half_width = 0.5 * float(np.median(sw)) if len(sw) else 0.0
    return fit

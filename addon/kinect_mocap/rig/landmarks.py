"""Embedding, step 3: the centre-line joints (neck base, skull base, head top, torso) from the volume.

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
"""
from __future__ import annotations

import numpy as np

from ..core import joints as J
from .skeleton import SKELETON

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

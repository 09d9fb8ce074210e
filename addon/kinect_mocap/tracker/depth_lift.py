"""Depth mode: the limbs placed on the camera rays through their 2D landmarks, at known bone lengths.

MediaPipe's 2D landmarks are sharp (a few pixels on rendered people) where its 3D guesses are not; a
limb joint is therefore on the ray through its pixel, and at the bone's length from its (already placed)
parent: ``|s d - P| = L`` has two solutions along the ray ``s d``. The registered depth sample, where it is
plausible, picks between them and is fused with the nearer one by their variances (a bone in the image
plane leaves the length a poor witness of depth: ds/dL = L / sqrt(disc) grows without bound); without a
plausible depth sample, the model's relative depth picks. A ray the bone cannot reach takes its point
closest to the parent.

Bone lengths (upper arm, forearm, thigh, shin; left and right pooled) are the running median of the
lengths measured on frames where both ends had good depth, causal (no future frames): a live tracker.
No bpy.
"""
from __future__ import annotations

import numpy as np

# (parent, child) landmark pairs, in two levels (every parent of level 2 is a child of level 1).
LEVELS = (((11, 13), (12, 14), (23, 25), (24, 26)),      # shoulder -> elbow, hip -> knee
          ((13, 15), (14, 16), (25, 27), (26, 28)))      # elbow -> wrist, knee -> ankle
# Which length each bone of a level uses: 0 upper arm, 1 thigh, 2 forearm, 3 shin (left and right pooled).
KIND = ((0, 0, 1, 1), (2, 2, 3, 3))
KIND_NAMES = ("upper_arm", "thigh", "forearm", "shin")

DEPTH_SIGMA_MM = 25.0          # a depth-lifted joint centre's error along the ray (noise + surface offset)
LENGTH_SIGMA = 0.06            # a bone length's error, relative (the running median; the landmarks' own wobble)
LENGTH_TOLERANCE = 0.3         # a depth sample putting the child this far (relative) off the bone length is not it
LENGTH_TOLERANCE_MM = 60.0     # ... and never less than this (short bones, noisy depth)
MIN_SAMPLES = 15               # measured lengths before the running median replaces the model's own length
HISTORY = 300                  # lengths kept per kind (about 5 s per bone pair at 30 Hz)
GOOD_VISIBILITY = 0.7          # both ends this visible (and from depth) for a length to be measured
FUSE = False


class BoneLengths:
    """The running median of each kind's measured lengths (mm), left and right pooled; causal."""

    def __init__(self, history: int = HISTORY, min_samples: int = MIN_SAMPLES):
        self.history = int(history)
        self.min_samples = int(min_samples)
        self._buf = np.full((len(KIND_NAMES), self.history), np.nan)
        self._count = np.zeros(len(KIND_NAMES), dtype=np.int64)
        self._median = np.full(len(KIND_NAMES), np.nan)

    def add(self, kind: np.ndarray, lengths: np.ndarray) -> None:
        kind = np.asarray(kind, int)
        lengths = np.asarray(lengths, float)
        keep = np.isfinite(lengths) & (lengths > 50.0) & (lengths < 800.0)
        changed = set()
        for k, v in zip(kind[keep], lengths[keep]):
            self._buf[k, self._count[k] % self.history] = v
            self._count[k] += 1
            changed.add(int(k))
        for k in changed:
            if self._count[k] >= self.min_samples:
                self._median[k] = float(np.nanmedian(self._buf[k]))

    def get(self, kind) -> np.ndarray:
        """(n,) the running medians, NaN where there are too few samples yet."""
        return self._median[np.asarray(kind, int)]

    def as_dict(self) -> dict:
        return {n: (None if not np.isfinite(v) else round(float(v), 1)) for n, v in zip(KIND_NAMES, self._median)}


def rays(px: np.ndarray, intr) -> np.ndarray:
    """(n, 3) unit rays (sensor axes: X right, Y up, Z away) through the pixels (n, 2)."""
    px = np.asarray(px, float)
    d = np.stack([(px[:, 0] - intr.cx) / intr.fx, -(px[:, 1] - intr.cy) / intr.fy, np.ones(len(px))], axis=1)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def solve_on_ray(parent: np.ndarray, d: np.ndarray, length: np.ndarray):
    """Points on the rays ``s d`` at ``length`` from ``parent`` (all (n, ...)): (s_near, s_far, disc) with
    disc = length² - the squared distance from the parent to the ray (< 0: unreachable; both s are then
    the closest point)."""
    along = (d * parent).sum(1)
    perp2 = (parent * parent).sum(1) - along ** 2
    disc = length ** 2 - perp2
    root = np.sqrt(np.maximum(disc, 0.0))
    return along - root, along + root, disc


def place_limbs(points: np.ndarray, from_depth: np.ndarray, px: np.ndarray, visibility: np.ndarray,
                shape: np.ndarray, intr, lengths: BoneLengths, info: dict | None = None):
    """Elbows, knees, wrists and ankles on their rays at the bone lengths (see the module docstring).

    points (33, 3) sensor mm: the depth-lifted landmarks (NaN where depth gave none); from_depth (33,) bool.
    shape: the model's landmarks (33, 3) mm, sensor axes (only relative depths and lengths are used).
    Returns new (points, from_depth, placed) arrays; ``placed`` marks the children placed here (from the
    fusion or the length alone). Lengths measured on this frame update ``lengths`` afterwards."""
    pts = np.array(points, float)
    fd = np.array(from_depth, bool)
    placed = np.zeros(len(pts), bool)
    measured_kind, measured_len = [], []
    refused = []
    for level, kinds in zip(LEVELS, KIND):
        par = np.array([p for p, _ in level])
        chi = np.array([c for _, c in level])
        kinds = np.array(kinds)
        p_ok = np.isfinite(pts[par]).all(1)
        c_seen = np.isfinite(px[chi]).all(1)
        go = p_ok & c_seen
        if not go.any():
            continue
        par, chi, kinds = par[go], chi[go], kinds[go]
        # lengths measured before this frame's fusion (both ends straight from depth, both well visible)
        good = fd[par] & fd[chi] & (visibility[par] >= GOOD_VISIBILITY) & (visibility[chi] >= GOOD_VISIBILITY)
        if good.any():
            measured_kind.append(kinds[good])
            measured_len.append(np.linalg.norm(pts[chi[good]] - pts[par[good]], axis=1))
        model_len = np.linalg.norm(shape[chi] - shape[par], axis=1)
        L = lengths.get(kinds)
        L = np.where(np.isfinite(L), L, model_len)
        d = rays(px[chi], intr)
        P = pts[par]
        s_near, s_far, disc = solve_on_ray(P, d, L)
        reach = disc > 0
        # ds/dL at the solutions: the length's say on the depth fades as the bone turns into the image plane
        ds_dl = L / np.sqrt(np.maximum(disc, 1e-6))
        var_len = (LENGTH_SIGMA * L * ds_dl) ** 2
        have = fd[chi] & np.isfinite(pts[chi]).all(1)
        s_depth = np.where(have, np.linalg.norm(np.nan_to_num(pts[chi]), axis=1), np.nan)
        # the depth sample's plausibility: the child's distance from its parent against the length
        r_depth = np.abs(np.linalg.norm(np.nan_to_num(s_depth[:, None] * d) - P, axis=1) - L)
        plausible = have & (r_depth <= np.maximum(LENGTH_TOLERANCE * L, LENGTH_TOLERANCE_MM))
        # the solution nearer the depth sample; without one, the one whose depth step agrees with the model
        pick_near_depth = np.abs(s_near - s_depth) <= np.abs(s_far - s_depth)
        dz_model = shape[chi, 2] - shape[par, 2]
        z_near, z_far = s_near * d[:, 2] - P[:, 2], s_far * d[:, 2] - P[:, 2]
        pick_near_model = np.abs(z_near - dz_model) <= np.abs(z_far - dz_model)
        s_len = np.where(np.where(plausible, pick_near_depth, pick_near_model), s_near, s_far)
        w_depth = np.where(reach, var_len / (var_len + DEPTH_SIGMA_MM ** 2), 1.0)
        if not FUSE:
            w_depth = np.ones_like(w_depth)
        s = np.where(plausible, w_depth * s_depth + (1 - w_depth) * s_len, s_len)
        pts[chi] = s[:, None] * d
        placed[chi] = True
        refused.extend(chi[have & ~plausible].tolist())
        fd[chi] = plausible
    if measured_kind:
        lengths.add(np.concatenate(measured_kind), np.concatenate(measured_len))
    if info is not None:
        info["bone_lengths_mm"] = lengths.as_dict()
        if refused:
            info["depth_refused_by_bone_length"] = refused
    return pts, fd, placed


# -- the torso joints' offsets in the body's own frame ------------------------------------------------------

def body_frames(joints: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rows: the body's lateral (performer's right -> left), up (hips -> neck) and back
    (lateral x up: away from the camera for a performer facing it) axes from (..., 15, 3) joints (NaN where the torso is incomplete)."""
    from ..core import joints as J
    j = np.asarray(joints, float)
    lat = (j[..., J.L_SHOULDER, :] - j[..., J.R_SHOULDER, :]) + (j[..., J.L_HIP, :] - j[..., J.R_HIP, :])
    lat = lat / np.linalg.norm(lat, axis=-1, keepdims=True)
    up = j[..., J.NECK, :] - 0.5 * (j[..., J.L_HIP, :] + j[..., J.R_HIP, :])
    up = up - (up * lat).sum(-1, keepdims=True) * lat
    up = up / np.linalg.norm(up, axis=-1, keepdims=True)
    back = np.cross(lat, up)
    return np.stack([lat, up, back], axis=-2)


# The joints rigid with the torso, whose offset from where the landmarks put them is a fixed vector in the
# body frame (MediaPipe's shoulder and hip landmarks are not the rig's joint centres, and the surface-to-centre
# depths are one guess per landmark). Right-side joints mirror the left's lateral offset.
from ..core import joints as _J   # noqa: E402
TORSO_JOINTS = (_J.HEAD, _J.NECK, _J.TORSO, _J.L_SHOULDER, _J.R_SHOULDER, _J.L_HIP, _J.R_HIP)
_MIRROR = {_J.R_SHOULDER: _J.L_SHOULDER, _J.R_HIP: _J.L_HIP}


def measure_body_offsets(pred: np.ndarray, truth: np.ndarray) -> dict[int, np.ndarray]:
    """The median of ``truth - pred`` in ``pred``'s body frame per torso joint (mm), left and right pooled
    (the right's lateral component mirrored). pred, truth: (n, 15, 3) in the same space."""
    f = body_frames(pred)
    d = np.einsum("nab,njb->nja", f, np.asarray(truth, float) - np.asarray(pred, float))
    out = {}
    for j in TORSO_JOINTS:
        if j in _MIRROR:
            continue
        rows = [d[:, j]]
        mirrored = [r for r, l in _MIRROR.items() if l == j]
        for r in mirrored:
            rows.append(d[:, r] * np.array([-1.0, 1.0, 1.0]))
        v = np.concatenate(rows)
        v = v[np.isfinite(v).all(1)]
        out[j] = np.median(v, axis=0) if len(v) else np.zeros(3)
        if j in (_J.HEAD, _J.NECK, _J.TORSO):
            out[j][0] = 0.0        # on the body's midline
    for r, l in _MIRROR.items():
        out[r] = out[l] * np.array([-1.0, 1.0, 1.0])
    return out


def apply_body_offsets(joints: np.ndarray, offsets: dict[int, np.ndarray]) -> np.ndarray:
    """(15, 3) joints with each torso joint moved by its body-frame offset (unchanged where the frame is NaN)."""
    j = np.array(joints, float)
    f = body_frames(j)
    if not np.isfinite(f).all():
        return j
    for k, o in offsets.items():
        j[k] = j[k] + np.asarray(o, float) @ f
    return j

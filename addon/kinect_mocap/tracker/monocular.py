"""Monocular lifting: MediaPipe's 2D landmarks and world landmarks -> metric 3D landmarks in sensor mm,
from colour alone (webcams, videos, depth cameras without a depth frame). No bpy, no MediaPipe import.

What each source of information is trusted for (measured on rendered people, ``validation.tracker_eval``):

* the 2D landmarks are sharp: put on the true depth, they would place the joints within ~20 mm, so every
  solved landmark stays near its pixel's ray (``pixel_sigma`` px);
* the world landmarks' *lengths* are steady but their relative *depths* are not: a bone's length is
  estimated over time (a running 70th percentile of each frame's world-landmark lengths, left and right
  pooled, over the frames where the model has that bone across the image plane: MediaPipe shortens a bone
  that points at the camera) and held, so the body keeps one size and the distance to the camera follows
  from it. The forearms, which the world landmarks make longer than their own 2D ever shows them, are held
  no longer than the longest the solved 2D has shown (``_bone_lengths``);
* their relative depth still decides which way a bone points (towards or away from the camera): it is a
  soft prior on each bone's offset (``depth_sigma_mm``; sideways and vertical offsets ``offset_sigma_mm``;
  an edge group may have its own depth sigma, ``depth_sigma_groups``, none by default: see
  ``DEPTH_SIGMA_GROUPS``);
* feet on the floor: the floor under the ankles is fitted causally (camera height and pitch in one plane,
  ``fit_plane``) from the lower ankle of each frame so far, as the world landmarks hang it from the solved
  hips (its height then does not depend on its depth, which the world landmarks get least right: a stride
  towards the camera); an ankle at the floor in a frame is held on it (``floor_sigma_mm``), which fixes the
  foot's depth along its ray and, through the legs, the body's.

Figures (tune split 65.8 mm aligned, 10.6 degrees bone direction, against baseline (a)'s 83.7 and 16.2; held
out 85.2 mm against 101.7), everything tried and left out, and the ceilings measured with the truth:
docs/open_tracker.md, "Monocular mode".

The lift is one small least-squares problem per frame over 14 landmarks (ears, shoulders, elbows,
wrists, hips, knees, ankles): linear terms (rays, offsets, floor) plus the bone lengths, a few Gauss-Newton
steps from the world landmarks placed by their 2D fit (``pose.place_by_projection``). The other
landmarks (face, hands, heels, toes) follow the nearest solved one with the world landmarks' offset.

Optional, off by default: a limb-direction prior learned from mocap (``limb_prior``, ``limb_prior_weight``), one
more quadratic term in the same solve. It did not hold out (docs/open_tracker.md).

Last, ``MONOCULAR_MAPPING_MM``: where the rig's torso joints (skull base, neck base, shoulder and hip
joints) sit relative to MediaPipe's world landmarks, in the body's own frame, fitted on the tune split's
rendered clips (see the constant). The depth mode needs none of it: there the body's surface is measured.
"""
from __future__ import annotations

import numpy as np

from . import mapping

# The landmarks solved for (the ones the 15 joints are made of).
SOLVED = np.array([7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28])
_POS = {lm: k for k, lm in enumerate(SOLVED)}
# Edges between solved landmarks; the edges of one group share a length (left and right sides).
EDGE_GROUPS = (
    ((11, 12),), ((23, 24),), ((11, 23), (12, 24)), ((11, 24), (12, 23)),     # the torso
    ((11, 13), (12, 14)), ((13, 15), (14, 16)),                               # arms
    ((23, 25), (24, 26)), ((25, 27), (26, 28)),                               # legs
    ((7, 8),), ((7, 11), (8, 12)), ((7, 12), (8, 11)),                        # the head on the shoulders
)
EDGES = np.array([e for g in EDGE_GROUPS for e in g])
EDGE_GROUP = np.array([k for k, g in enumerate(EDGE_GROUPS) for _ in g])
_EI = np.array([_POS[a] for a, _ in EDGES])
# Edge groups whose offset in depth has its own sigma instead of ``depth_sigma_mm`` (group index into EDGE_GROUPS
# -> sigma, mm); none by default. Measured: the upper arms at 30 mm ({4: 30.0}). MediaPipe's shoulder-to-elbow
# depth was better than the rays at the held length make it (tune split, mean |error| of the bone's depth
# component: left 46 vs 59 mm, right 34 vs 43): an upper arm near the image plane leaves its depth to
# sqrt(L^2 - L2d^2), where a few percent of length error is a large depth error. On the tune split aligned
# 65.8 -> 64.0 mm, bone direction 10.62 -> 10.11 degrees, absolute 77.4 -> 78.5 (20 mm: 64.1; the torso
# groups at 30 or 50 mm: 67.3, 66.8). Held out it did not hold: aligned 85.2 -> 84.9 mm, direction 13.13 ->
# 13.15, absolute 106.0 -> 107.3, better on three takes of five and worse on two (slash 65.0 -> 70.8), so it
# is not the default.
DEPTH_SIGMA_GROUPS: dict = {}
_EJ = np.array([_POS[b] for _, b in EDGES])


def _prior_edges():
    from .limb_prior import BONES
    index = {tuple(e): k for k, e in enumerate(EDGES.tolist())}
    return tuple((_POS[a], _POS[b], index[(a, b)]) for a, b in BONES)


_PRIOR_EDGES = _prior_edges()       # the limb prior's bones: (solved index from, to, edge index)


def _frame14(xm: np.ndarray) -> np.ndarray | None:
    """``body_frame`` of the solved landmarks (14, 3)."""
    p = np.zeros((33, 3))
    p[SOLVED] = xm
    return body_frame(p)
_ANKLES = np.array([_POS[mapping.L_ANKLE], _POS[mapping.R_ANKLE]])
# Every landmark follows one solved landmark (itself if solved); -1: the ears' midpoint (the face).
_FOLLOW = np.full(len(mapping.LANDMARK_NAMES), -1)
for _k, _lm in enumerate(SOLVED):
    _FOLLOW[_lm] = _k
for _lms, _to in (((17, 19, 21), 15), ((18, 20, 22), 16), ((29, 31), 27), ((30, 32), 28)):
    _FOLLOW[list(_lms)] = _POS[_to]
_FACE = np.flatnonzero(_FOLLOW < 0)

# The rig's torso joints relative to MediaPipe's world landmarks, in the body frame (x the performer's left,
# y up along the spine, z = x cross y: out of the performer's back), mm: offsets of the ears (both), the
# shoulders and the hips (x mirrored on the right side). A least-squares fit of the 15 joints and of the
# bones' vectors (each over its length, x 300 mm) after the one similarity alignment per take, on the tune
# split (the 4 Bandai Namco clips of ``validation.tracker_validation.TUNE``, this lift without the offsets);
# fitted on three clips and measured on the fourth, in turn, it lowered the aligned error 73.7 -> 68.9 mm and
# the bone direction error 14.1 -> 12.6 degrees. MediaPipe's ears sit in front of the rig's skull base. (Only
# the ears' midpoint enters HEAD and NECK, so the two cannot both be placed exactly: the fit weighs them.)
MONOCULAR_MAPPING_MM = {"ears": (0.0, -2.0, 93.0), "shoulders": (10.0, -17.0, -6.0), "hips": (-8.0, -8.0, 19.0)}


# The NECK row of the joint mapping for monocular trackers (``PoseTracker(None)``): mapping.py's fixed
# fractions put HEAD and NECK both on the line from the shoulders' to the ears' midpoint, so a head nodding
# forward tilts the neck with it. Here NECK also leans back from the nose: NECK = shoulders' midpoint
# + NECK_EARS (ears' midpoint - it) + NECK_NOSE (nose - it). A least-squares fit of NECK on this lift's
# landmarks (after the one similarity alignment per take) on the tune split's 4 clips, measured on each
# clip with the fit of the other three: aligned error 67.0 -> 66.2 mm, bone direction 12.17 -> 11.13
# degrees (NECK enters the spine, neck and both collar bones). Refitting HEAD (ears and shoulders, with
# or without the nose and eyes) gave the fractions mapping.py already has, so HEAD keeps them.
NECK_EARS = 0.516
NECK_NOSE = -0.168


def monocular_weights(neck_ears: float = NECK_EARS, neck_nose: float = NECK_NOSE,
                      weights: np.ndarray | None = None) -> np.ndarray:
    """(15, 33) ``mapping.WEIGHTS`` with the NECK row above (TORSO follows it). Rows sum to 1."""
    from ..core import joints as J
    w = np.array(mapping.WEIGHTS if weights is None else weights, float)
    neck = np.zeros(len(mapping.LANDMARK_NAMES))
    neck[[mapping.L_SHOULDER, mapping.R_SHOULDER]] = 0.5 * (1.0 - neck_ears - neck_nose)
    neck[[mapping.L_EAR, mapping.R_EAR]] = 0.5 * neck_ears
    neck[mapping.NOSE] = neck_nose
    hips = np.zeros(len(mapping.LANDMARK_NAMES))
    hips[[mapping.L_HIP, mapping.R_HIP]] = 0.5
    w[J.NECK] = neck
    w[J.TORSO] = 0.5 * (neck + hips)
    return w


MONOCULAR_WEIGHTS = monocular_weights()

def _mapping_offsets(table: dict) -> np.ndarray:
    off = np.zeros((33, 3))
    for name, (left, right) in (("ears", (7, 8)), ("shoulders", (11, 12)), ("hips", (23, 24))):
        v = np.asarray(table.get(name, (0.0, 0.0, 0.0)), float)
        off[left] = v
        off[right] = v * (-1.0, 1.0, 1.0)
    return off


def body_frame(points: np.ndarray) -> np.ndarray | None:
    """(3, 3) rows x (performer's left), y (up the spine), z (x cross y) from landmarks (33, 3); None if degenerate."""
    x = (points[11] - points[12]) + (points[23] - points[24])
    y = 0.5 * (points[11] + points[12] - points[23] - points[24])
    nx = np.linalg.norm(x)
    if not np.isfinite(nx) or nx < 1e-6:
        return None
    x = x / nx
    y = y - (y @ x) * x
    ny = np.linalg.norm(y)
    if ny < 1e-6:
        return None
    y = y / ny
    return np.stack([x, y, np.cross(x, y)])


def fit_plane(points: np.ndarray, keep_mm: float = 40.0, level_prior_mm: float = 100.0,
              roll_prior_mm: float = 300.0):
    """A plane ``y = a x + b z + c`` (camera axes, Y up) through points (n, 3) seen by the camera at the
    origin, whose depths along their rays are the uncertain part: fitted to each point's depth against where
    its ray meets the plane (Gauss-Newton), so points smeared along one ray (a performer on one spot, placed
    at a wobbling distance) leave the slope to the prior instead of tilting the plane to contain that ray.
    ``level_prior_mm``: the slopes are pulled towards 0 (a level camera) as if the points spanned this much
    ground beside the real ones (``roll_prior_mm`` sideways: cameras are pitched more often than rolled): a
    performer on one spot gets the floor's height there and a level plane, one who walks about the floor's
    own slope (a camera pitched down). Trimmed to the points near the plane, the margin narrowing to
    ``keep_mm`` (height): ankles in the air are left out. Returns (a, b, c) or None."""
    p = points[np.isfinite(points).all(1) & (points[:, 2] > 1.0)] if len(points) else points
    if len(p) < 5:
        return None
    rx, ry, depth = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2], p[:, 2]
    keep = np.ones(len(p), bool)
    # a first plane by least squares on the heights (with the prior), then refined on the rays
    q = p - np.median(p, axis=0)
    prior = np.array([roll_prior_mm, level_prior_mm])
    lhs = np.c_[q[:, 0], q[:, 2], np.ones(len(q))]
    ab = np.linalg.solve(lhs.T @ lhs + np.diag(np.r_[prior ** 2, 0.0]) * len(q), lhs.T @ q[:, 1])
    med = np.median(p, axis=0)
    coef = np.array([ab[0], ab[1], ab[2] + med[1] - ab[0] * med[0] - ab[1] * med[2]])
    for trim in (4.0, 2.0, 1.0, 1.0):
        # each point's depth against where its ray meets the plane, s* = c / (ry - a rx - b), in height units
        # (times the ray's slope g to the plane): one Gauss-Newton step
        a, b, c = coef
        g = ry - a * rx - b
        k = np.flatnonzero(keep & (np.abs(g) > 0.02) & (c / np.where(g == 0, 1, g) > 0))
        if len(k) >= 5:
            g = g[k]
            res = g * depth[k] - c
            jac = np.c_[-c * rx[k] / g, -c / g, -np.ones(len(k))]
            sq = np.sqrt(len(k)) * prior
            jj = np.vstack([jac, np.c_[np.diag(sq), np.zeros(2)]])
            coef = coef - np.linalg.lstsq(jj, np.concatenate([res, sq * coef[:2]]), rcond=None)[0]
        # ankles in the air are above the floor: trimmed out, the margin narrowing to keep_mm
        new = np.abs(p[:, 1] - np.c_[p[:, 0], p[:, 2], np.ones(len(p))] @ coef) < trim * keep_mm
        if new.sum() < 5:
            break
        keep = new
    return coef


def _masked_percentile(values: np.ndarray, keep: np.ndarray, q: float) -> np.ndarray:
    """Per column, the q-th percentile (linear interpolation, as ``np.percentile``) of the values kept;
    every column keeps at least one. (``np.nanpercentile`` costs as much as the rest of the lift.)"""
    srt = np.sort(np.where(keep, values, np.inf), axis=0)
    pos = (keep.sum(0) - 1) * (q / 100.0)
    lo = np.floor(pos).astype(int)
    hi = np.minimum(lo + 1, keep.sum(0) - 1)
    cols = np.arange(values.shape[1])
    a, b = srt[lo, cols], srt[hi, cols]
    return a + (pos - lo) * np.where(hi > lo, b - a, 0.0)


class MonocularLifter:
    """One performer's monocular lift, frame by frame (causal: only the frames so far are used).

    Options (defaults tuned on the tune split, ``validation.tracker_validation.TUNE``): ``length_window``
    (frames of the running bone-length window, 300), ``length_percentile`` (70), ``length_max_tilt`` (0.5)
    and ``length_min_frames`` (5) (see ``_bone_lengths``; 1.0: every frame), ``cap_groups`` (the edge
    groups held no longer than the ``cap_percentile`` (95) of their solved image-plane lengths so far, eased
    in over ``cap_ramp`` frames (30); (5,): the forearms), ``pixel_sigma`` (px, 2;
    hips ``hip_pixel_sigma`` 6: MediaPipe's 2D hips are its least sharp), ``offset_sigma_mm`` (sideways and
    vertical bone offsets, 40), ``depth_sigma_mm`` (bone offsets in depth, 100), ``length_sigma_mm`` (10),
    ``depth_sigma_groups`` (edge group -> its own depth sigma, ``DEPTH_SIGMA_GROUPS``: none),
    ``iterations`` (Gauss-Newton, 5), ``floor`` (True: feet on the floor), ``floor_after`` (frames of ankles
    before a floor is fitted, 30), ``contact_mm`` (an ankle hung from the hips within this of the floor is on
    it, 60), ``floor_sigma_mm`` (15), ``level_prior_mm`` and ``roll_prior_mm`` (see ``fit_plane``, 100 and
    300), ``min_visibility`` (a landmark's ray is held with its MediaPipe visibility as weight, at least
    this, 0.05; an ankle below visibility 0.5 is never held on the floor), ``mapping_offsets``
    (``MONOCULAR_MAPPING_MM``, or None for MediaPipe's own landmarks), ``limb_prior_weight`` (0: off; the
    learned limb-direction prior's weight, ``limb_prior``; ``set_limb_prior`` swaps in another fit) and
    ``limb_prior_dof`` (None: Gaussian; a Student-t's degrees of freedom).
    ``floor``: after ``floor_after`` frames, the ground plane (point (3,), upward unit normal (3,)) for the
    take's floor record: the ankles' plane moved down by the world landmarks' ankle height above the heels
    and toes. ``reset()`` forgets the performer (lengths, floor): a new performer starts afresh.
    """

    def __init__(self, *, length_window: int = 300, length_percentile: float = 70.0, pixel_sigma: float = 2.0,
                 hip_pixel_sigma: float = 6.0,
                 offset_sigma_mm: float = 40.0, depth_sigma_mm: float = 100.0, length_sigma_mm: float = 10.0,
                 iterations: int = 5, floor: bool = True, floor_after: int = 30, contact_mm: float = 60.0,
                 floor_sigma_mm: float = 15.0, floor_window: int = 900, level_prior_mm: float = 100.0,
                 roll_prior_mm: float = 300.0, floor_keep_mm: float = 40.0, floor_every: int = 5,
                 floor_iterations: int = 3, min_visibility: float = 0.05,
                 mapping_offsets: dict | None = MONOCULAR_MAPPING_MM,
                 length_max_tilt: float = 0.5, length_min_frames: int = 5, cap_groups: tuple = (5,),
                 cap_percentile: float = 95.0, cap_ramp: int = 30, depth_sigma_groups: dict | None = None,
                 limb_prior_weight: float = 0.0, limb_prior_dof: float | None = None):
        self.length_window = int(length_window)
        self.length_percentile = float(length_percentile)
        sig = np.full(len(SOLVED), float(pixel_sigma))
        sig[[_POS[23], _POS[24]]] = float(hip_pixel_sigma)
        self.pixel_sigma = sig
        self.offset_sigma = np.array([offset_sigma_mm, offset_sigma_mm, depth_sigma_mm], float)
        self.depth_sigma_groups = dict(DEPTH_SIGMA_GROUPS if depth_sigma_groups is None else depth_sigma_groups)
        sig = np.tile(self.offset_sigma, (len(EDGES), 1))
        for g, v in self.depth_sigma_groups.items():
            sig[EDGE_GROUP == int(g), 2] = float(v)
        self._edge_sigma = sig
        self.length_sigma = float(length_sigma_mm)
        self.iterations = int(iterations)
        self.use_floor = bool(floor)
        self.floor_after = int(floor_after)
        self.contact_mm = float(contact_mm)
        self.floor_sigma = float(floor_sigma_mm)
        self.floor_window = int(floor_window)
        self.level_prior_mm = float(level_prior_mm)
        self.roll_prior_mm = float(roll_prior_mm)
        self.floor_keep_mm = float(floor_keep_mm)
        self.floor_every = int(floor_every)
        self.floor_iterations = int(floor_iterations)
        self._mapping_table = None if mapping_offsets is None else dict(mapping_offsets)
        self.mapping_offsets = None if mapping_offsets is None else _mapping_offsets(mapping_offsets)
        self.min_visibility = float(min_visibility)
        self.length_max_tilt = float(length_max_tilt)
        self.length_min_frames = int(length_min_frames)
        self.cap_groups = tuple(int(g) for g in cap_groups)
        self._cap_edges = np.flatnonzero(np.isin(EDGE_GROUP, self.cap_groups))
        self.cap_percentile = float(cap_percentile)
        self.cap_ramp = int(cap_ramp)
        self.limb_prior_weight = float(limb_prior_weight)
        self.limb_prior_dof = None if limb_prior_dof is None else float(limb_prior_dof)
        self._prior = None
        if self.limb_prior_weight > 0:
            self.set_limb_prior()
        self.reset()

    def set_limb_prior(self, mean=None, cov=None) -> None:
        """Use this limb-direction prior (``limb_prior``; default: the shipped one, ``limb_prior_data``)."""
        from . import limb_prior
        if mean is None:
            from . import limb_prior_data as data
            mean, cov = data.MEAN, data.COV
        self._prior = (np.asarray(mean, float).ravel(), limb_prior.whitener(np.asarray(cov, float)))

    def reset(self) -> None:
        self._lengths = np.full((self.length_window, len(EDGES)), np.nan)
        self._tilts = np.full((self.length_window, len(EDGES)), np.nan)
        self._seen = np.full((self.length_window, len(self._cap_edges)), np.nan)   # as the 2D shows them, mm
        self._n_seen = 0
        self._n_lengths = 0
        self._ankles = np.full((self.floor_window, 3), np.nan)
        self._n_ankles = 0
        self._ankle_drop = []          # the model's ankle height above its heels/toes, mm
        self.ankle_plane = None        # (a, b, c): ankle height y = a x + b z + c
        self.floor = None
        self._since_fit = 0

    def settings(self) -> dict:
        return {"length_window": self.length_window, "pixel_sigma": float(self.pixel_sigma[0]),
                "hip_pixel_sigma": float(self.pixel_sigma[_POS[23]]), "offset_sigma_mm": float(self.offset_sigma[0]),
                "depth_sigma_mm": float(self.offset_sigma[2]), "length_sigma_mm": self.length_sigma,
                "iterations": self.iterations, "floor": self.use_floor, "floor_after": self.floor_after,
                "contact_mm": self.contact_mm, "floor_sigma_mm": self.floor_sigma,
                "floor_level_prior_mm": self.level_prior_mm, "floor_roll_prior_mm": self.roll_prior_mm,
                "min_visibility": self.min_visibility, "mapping_offsets": self._mapping_table,
                "length_percentile": self.length_percentile, "length_max_tilt": self.length_max_tilt,
                "length_min_frames": self.length_min_frames,
                "length_cap_groups": [list(map(list, EDGE_GROUPS[g])) for g in self.cap_groups],
                "length_cap_percentile": self.cap_percentile, "length_cap_ramp": self.cap_ramp,
                "limb_prior_weight": self.limb_prior_weight, "limb_prior_dof": self.limb_prior_dof,
                "depth_sigma_groups_mm": {"-".join(f"{a}:{b}" for a, b in EDGE_GROUPS[int(g)]): float(v)
                                          for g, v in self.depth_sigma_groups.items()}}

    # ------------------------------------------------------------------------------------------
    def _bone_lengths(self, shape: np.ndarray) -> np.ndarray:
        """(E,) each edge's length: this frame's world-landmark lengths into the running window, the window's
        ``length_percentile`` over the frames where the model has that bone across the image plane (its depth
        component at most ``length_max_tilt`` of its length; at least the ``length_min_frames`` least tilted),
        left and right pooled. MediaPipe shortens a bone that points at the camera, and a performer who bows
        for seconds (the held-out "call" clip) filled the window with a short torso, so the lift leant it too
        little: HEAD 183 mm off.)"""
        d = shape[EDGES[:, 1]] - shape[EDGES[:, 0]]
        lengths = np.linalg.norm(d, axis=1)
        if np.isfinite(lengths).all():
            self._lengths[self._n_lengths % self.length_window] = lengths
            self._tilts[self._n_lengths % self.length_window] = np.abs(d[:, 2]) / np.maximum(lengths, 1e-6)
            self._n_lengths += 1
        n = min(self._n_lengths, self.length_window)
        filled = self._lengths[:n]
        if not len(filled):
            return lengths
        if self.length_max_tilt < 1.0:
            tilts = self._tilts[:n]
            k = min(self.length_min_frames, n)
            thr = np.maximum(self.length_max_tilt, np.partition(tilts, k - 1, axis=0)[k - 1])
            med = _masked_percentile(filled, tilts <= thr, self.length_percentile)
        else:
            med = np.percentile(filled, self.length_percentile, axis=0)
        held = (np.bincount(EDGE_GROUP, med) / np.bincount(EDGE_GROUP))[EDGE_GROUP]
        if len(self._cap_edges) and self._n_seen:
            # never longer than the 2D has shown it (the solved image-plane length, pooled left and right),
            # eased in over cap_ramp frames: a held length that stepped mid-take would jerk the solved skeleton
            seen = np.percentile(self._seen[:min(self._n_seen, self.length_window)], self.cap_percentile, axis=0)
            g = EDGE_GROUP[self._cap_edges]
            cap = (np.bincount(g, seen, minlength=len(EDGE_GROUPS)) / np.maximum(np.bincount(g, minlength=len(EDGE_GROUPS)), 1))[g]
            h = held[self._cap_edges]
            ramp = 1.0 if self.cap_ramp <= 0 else min(1.0, self._n_seen / self.cap_ramp)
            held[self._cap_edges] = h - ramp * np.maximum(h - cap, 0.0)
        return held

    def lift(self, mpr, shape: np.ndarray, intr, info: dict | None = None) -> np.ndarray:
        """(33, 3) landmarks in sensor mm (NaN rows if the frame cannot be placed). ``shape``: the world
        landmarks in sensor axes, mm (``pose.mp_world_to_sensor``)."""
        from .pose import place_by_projection
        info = {} if info is None else info
        px = np.asarray(mpr.landmarks_px, float)
        lengths = self._bone_lengths(shape)
        t = place_by_projection(shape, px, np.asarray(mpr.visibility, float), intr)
        if not np.isfinite(t).all() or not np.isfinite(shape[SOLVED]).all() or not np.isfinite(px[SOLVED]).all():
            return np.full((33, 3), np.nan)
        init = shape + t
        vis = np.clip(np.nan_to_num(np.asarray(mpr.visibility, float)[SOLVED]), self.min_visibility, 1.0)
        h_lin, g_lin = self._linear_terms(init, shape, px[SOLVED], vis, intr)
        x = self._gauss_newton(init[SOLVED].ravel(), h_lin, g_lin, lengths, self.iterations)
        if len(self._cap_edges):
            seen = np.linalg.norm(x[_EJ[self._cap_edges], :2] - x[_EI[self._cap_edges], :2], axis=1)
            if np.isfinite(seen).all():
                self._seen[self._n_seen % self.length_window] = seen
                self._n_seen += 1
        # The ankles as the world landmarks hang them from the solved hips: their height does not depend on
        # the depth along their rays, which the world landmarks get least right (a stride towards the camera).
        hips = 0.5 * (x[_POS[23]] + x[_POS[24]])
        free_ankles = hips + shape[[mapping.L_ANKLE, mapping.R_ANKLE]] - 0.5 * (shape[23] + shape[24])
        contact = []
        if self.use_floor and self.ankle_plane is not None:
            # An ankle at the floor (as solved without it) is held on it; a second, short solve.
            a, b, c = self.ankle_plane
            nrm = np.array([-a, 1.0, -b]) / np.sqrt(a * a + b * b + 1.0)
            off = c / np.sqrt(a * a + b * b + 1.0)
            heights = free_ankles @ nrm - off
            for k, height in zip(_ANKLES, heights):
                if height < self.contact_mm and vis[k] >= 0.5:
                    row = np.zeros(3 * len(SOLVED))
                    row[3 * k:3 * k + 3] = nrm / self.floor_sigma
                    h_lin = h_lin + np.outer(row, row)
                    g_lin = g_lin + row * (off / self.floor_sigma)
                    contact.append(int(SOLVED[k]))
            if contact:
                x = self._gauss_newton(x.ravel(), h_lin, g_lin, lengths, self.floor_iterations)
        delta = np.zeros((len(SOLVED) + 1, 3))
        delta[:-1] = x - init[SOLVED]
        delta[-1] = 0.5 * (delta[0] + delta[1])           # the face follows the ears' midpoint
        points = init + delta[_FOLLOW]
        self._update_floor(free_ankles, shape)
        if self.mapping_offsets is not None:
            frame = body_frame(points)
            if frame is not None:
                points = points + self.mapping_offsets @ frame
        info["monocular"] = {"distance_mm": float(np.mean(x[[2, 3, 8, 9], 2])), "contact": contact,
                             "floor": self.ankle_plane is not None}
        return points

    def _linear_terms(self, init, shape, px, vis, intr):
        """The normal equations (H, g) of the linear residuals: each landmark on its pixel's ray, each edge's
        offset as the world landmarks have it."""
        n, e = len(SOLVED), len(EDGES)
        x0 = init[SOLVED]
        du, dv = px[:, 0] - intr.cx, -(px[:, 1] - intr.cy)
        # in pixels, (fx X - du Z) / (Z sigma); a landmark MediaPipe sees poorly is held to its ray less
        w = vis / (np.maximum(x0[:, 2], 100.0) * self.pixel_sigma)
        ii = np.arange(n)
        a_ray = np.zeros((2 * n, 3 * n))
        a_ray[2 * ii, 3 * ii] = intr.fx * w
        a_ray[2 * ii, 3 * ii + 2] = -du * w
        a_ray[2 * ii + 1, 3 * ii + 1] = intr.fy * w
        a_ray[2 * ii + 1, 3 * ii + 2] = -dv * w
        off = shape[SOLVED[_EJ]] - shape[SOLVED[_EI]]
        a_off = np.zeros((3 * e, 3 * n))
        rows = 3 * np.arange(e)[:, None] + np.arange(3)
        a_off[rows, 3 * _EJ[:, None] + np.arange(3)] = 1.0 / self._edge_sigma
        a_off[rows, 3 * _EI[:, None] + np.arange(3)] = -1.0 / self._edge_sigma
        b_off = (off / self._edge_sigma).ravel()
        h = a_ray.T @ a_ray + a_off.T @ a_off
        return h, a_off.T @ b_off

    def _gauss_newton(self, xs, h_lin, g_lin, lengths, iterations) -> np.ndarray:
        """Minimise the linear terms plus each edge's length against ``lengths`` (sigma ``length_sigma_mm``)."""
        n, e = len(SOLVED), len(EDGES)
        ee = np.arange(e)[:, None]
        cols_i = 3 * _EI[:, None] + np.arange(3)
        cols_j = 3 * _EJ[:, None] + np.arange(3)
        jl = np.zeros((e, 3 * n))
        for _ in range(iterations):
            xm = xs.reshape(n, 3)
            d = xm[_EJ] - xm[_EI]
            dl = np.linalg.norm(d, axis=1)
            u = d / (np.maximum(dl, 1e-6)[:, None] * self.length_sigma)
            jl[ee, cols_j] = u
            jl[ee, cols_i] = -u
            rl = (dl - lengths) / self.length_sigma
            h = h_lin + jl.T @ jl
            grad = h_lin @ xs - g_lin + jl.T @ rl
            if self._prior is not None:
                jp, rp = self._prior_terms(xm, lengths)
                if jp is not None:
                    h = h + jp.T @ jp
                    grad = grad + jp.T @ rp
            h[np.diag_indices_from(h)] += 1e-9
            xs = xs - np.linalg.solve(h, grad)
        return xs.reshape(n, 3)

    def _prior_terms(self, xm, lengths):
        """The limb prior's residuals (24,) and Jacobian (24, 3n), linearised with the body frame of ``xm``
        held: each limb bone over its held length, turned into the body frame, against the learned mean."""
        frame = _frame14(xm)
        if frame is None:
            return None, None
        mean, white = self._prior
        n = len(SOLVED)
        a = np.zeros((24, 3 * n))
        v = np.zeros(24)
        for k, (i, j, e) in enumerate(_PRIOR_EDGES):
            blk = frame / max(float(lengths[e]), 1.0)
            a[3 * k:3 * k + 3, 3 * j:3 * j + 3] = blk
            a[3 * k:3 * k + 3, 3 * i:3 * i + 3] = -blk
            v[3 * k:3 * k + 3] = blk @ (xm[j] - xm[i])
        r = white @ (v - mean)
        s = self.limb_prior_weight
        if self.limb_prior_dof is not None:     # Student-t: a pose unlike any learned one is pulled less
            s *= (self.limb_prior_dof + 24.0) / (self.limb_prior_dof + r @ r)
        s = np.sqrt(s)
        return s * (white @ a), s * r

    def _update_floor(self, ankles, shape) -> None:
        """The ankles' plane, from the lowest ankle (solved without the floor) of the frames so far."""
        if not self.use_floor:
            return
        up = np.array([0.0, 1.0, 0.0]) if self.floor is None else self.floor[1]
        lowest = ankles[np.argmin(ankles @ up)]         # lower along the floor's normal (a pitched camera)
        if np.isfinite(lowest).all():
            self._ankles[self._n_ankles % self.floor_window] = lowest
            self._n_ankles += 1
            feet = shape[[mapping.L_HEEL, mapping.R_HEEL, mapping.L_FOOT_INDEX, mapping.R_FOOT_INDEX]]
            self._ankle_drop.append(float(np.min(shape[[mapping.L_ANKLE, mapping.R_ANKLE], 1]) - feet[:, 1].min()))
            del self._ankle_drop[:-self.floor_window]
        self._since_fit += 1
        if self._n_ankles >= self.floor_after and (self.ankle_plane is None or self._since_fit >= self.floor_every):
            self._since_fit = 0
            pts = self._ankles[:min(self._n_ankles, self.floor_window)]
            plane = fit_plane(pts, keep_mm=self.floor_keep_mm, level_prior_mm=self.level_prior_mm,
                              roll_prior_mm=self.roll_prior_mm)
            if plane is not None:
                self.ankle_plane = plane
                a, b, c = plane
                nrm = np.array([-a, 1.0, -b])
                nrm /= np.linalg.norm(nrm)
                drop = float(np.median(self._ankle_drop)) if self._ankle_drop else 0.0
                centre = np.median(pts, axis=0)
                on = np.array([centre[0], a * centre[0] + b * centre[2] + c, centre[2]])
                self.floor = (on - drop * nrm, nrm)

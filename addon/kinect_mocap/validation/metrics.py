"""Fidelity metrics of a 15-joint motion against the truth (or, without truth, against itself).

All positions are (F, 15, 3) in millimetres in the same axes; NaN marks a joint not reported in a
frame and is left out of every statistic (``coverage`` says how much was left out). The error
metrics take ``align=True`` to apply one rigid alignment per take first (see ``align.py``).
"""
from __future__ import annotations

import numpy as np

from ..core.joints import BONES, JOINTS, LEAF, PELVIS_HEAD, pelvis_point
from .align import align_to


def _arrays(pred, truth) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(pred, float)
    t = np.asarray(truth, float)
    if p.shape != t.shape or p.ndim != 3 or p.shape[-1] != 3:
        raise ValueError(f"metrics: pred {p.shape} and truth {t.shape} must both be (F, J, 3)")
    return p, t


def _aligned(pred, truth, align: bool) -> np.ndarray:
    return align_to(pred, truth) if align else np.asarray(pred, float)


def position_errors(pred, truth, align: bool = True) -> np.ndarray:
    """(F, J) Euclidean distance per joint-frame, NaN where either side is missing."""
    p, t = _arrays(pred, truth)
    return np.linalg.norm(_aligned(p, t, align) - t, axis=-1)


def mean_position_error_mm(pred, truth, align: bool = True) -> float:
    """Mean joint position error over every valid joint-frame."""
    return float(np.nanmean(position_errors(pred, truth, align)))


def per_joint_position_error_mm(pred, truth, align: bool = True) -> dict[str, float]:
    e = position_errors(pred, truth, align)
    return {name: float(np.nanmean(e[:, j])) if np.isfinite(e[:, j]).any() else float("nan")
            for j, name in enumerate(JOINTS[: e.shape[1]])}


def percentile_error(pred, truth, q: float = 99.9, align: bool = True) -> float:
    """The q-th percentile of the joint position error (how far the worst glitches get through)."""
    e = position_errors(pred, truth, align)
    e = e[np.isfinite(e)]
    return float(np.percentile(e, q)) if e.size else float("nan")


def coverage(pred) -> float:
    """Fraction of joint-frames with a finite position."""
    return float(np.isfinite(np.asarray(pred, float)).all(axis=-1).mean())


# -- bones ------------------------------------------------------------------------------------------

MEASURED_BONES = tuple(b for b in BONES if b.tail != LEAF)


def bone_vectors(positions) -> dict[str, np.ndarray]:
    """Bone name -> (F, 3) tail minus head, for every bone of joints.BONES with a measured tail
    (the PELVIS head is the hips' mid-point)."""
    p = np.asarray(positions, float)
    out = {}
    for b in MEASURED_BONES:
        head = pelvis_point(p) if b.head == PELVIS_HEAD else p[:, b.head]
        out[b.name] = p[:, b.tail] - head
    return out


def bone_direction_errors_deg(pred, truth, align: bool = True) -> dict[str, np.ndarray]:
    """Bone name -> (F,) angle between the predicted and the true bone direction, degrees."""
    p, t = _arrays(pred, truth)
    bp = bone_vectors(_aligned(p, t, align))
    bt = bone_vectors(t)
    out = {}
    for name in bp:
        a, b = bp[name], bt[name]
        na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            cos = np.einsum("fi,fi->f", a, b) / (na * nb)
            sin = np.linalg.norm(np.cross(a, b), axis=-1) / (na * nb)
        # atan2 keeps precision for small angles where arccos of a cosine near 1 does not.
        ang = np.degrees(np.arctan2(sin, cos))
        ang[(na < 1e-9) | (nb < 1e-9)] = np.nan
        out[name] = ang
    return out


def bone_direction_error_deg(pred, truth, align: bool = True, per_bone: bool = False):
    """Mean bone direction error in degrees over every measured bone and frame
    (or, with ``per_bone``, a dict of each bone's mean)."""
    errs = bone_direction_errors_deg(pred, truth, align)
    if per_bone:
        return {k: float(np.nanmean(v)) if np.isfinite(v).any() else float("nan") for k, v in errs.items()}
    allv = np.concatenate([v for v in errs.values()])
    return float(np.nanmean(allv))


def bone_lengths(positions) -> dict[str, np.ndarray]:
    return {k: np.linalg.norm(v, axis=-1) for k, v in bone_vectors(positions).items()}


def bone_length_stability(positions) -> dict[str, dict[str, float]]:
    """Bone name -> {'mean_mm', 'std_mm', 'cv'}: how much each bone's length varies over the take.
    A rigid skeleton has std 0; a Kinect's joints give 1-3 cm. Needs no truth."""
    out = {}
    for name, length in bone_lengths(positions).items():
        ok = np.isfinite(length)
        if ok.sum() < 2:
            out[name] = {"mean_mm": float("nan"), "std_mm": float("nan"), "cv": float("nan")}
            continue
        m, s = float(length[ok].mean()), float(length[ok].std())
        out[name] = {"mean_mm": m, "std_mm": s, "cv": s / m if m > 0 else float("nan")}
    return out


def mean_bone_length_std_mm(positions) -> float:
    vals = [v["std_mm"] for v in bone_length_stability(positions).values() if np.isfinite(v["std_mm"])]
    return float(np.mean(vals)) if vals else float("nan")


# -- time -------------------------------------------------------------------------------------------

def second_difference(positions) -> np.ndarray:
    p = np.asarray(positions, float)
    return p[2:] - 2.0 * p[1:-1] + p[:-2]


def jitter(positions, per_joint: bool = False):
    """RMS of the second difference of positions, mm/frame^2 (over valid joint-frames).

    Smooth motion has a small second difference; frame-to-frame noise of std s gives about
    s * sqrt(6). Compare a filter's figure with the truth's own (the motion's real acceleration).
    """
    d2 = np.linalg.norm(second_difference(positions), axis=-1)  # (F-2, J)
    if per_joint:
        return {name: float(np.sqrt(np.nanmean(d2[:, j] ** 2))) for j, name in enumerate(JOINTS[: d2.shape[1]])}
    return float(np.sqrt(np.nanmean(d2 ** 2))) if np.isfinite(d2).any() else float("nan")


def lag_frames(pred, truth, max_lag: int = 30) -> float:
    """The time shift (frames, sub-frame by parabolic interpolation) that best lines up the predicted
    velocity with the true one: positive when ``pred`` runs behind (pred[t] ~ truth[t - lag]).

    Velocities (first differences) are compared, not positions, so a constant offset does not
    count, and each channel's mean velocity is removed, so steady travel (a walk's root moving at
    constant speed, equally similar at every shift) does not drown the motion that pins the shift.
    The cross-correlation is summed over every joint and axis and normalised per overlap; the
    search is limited to a quarter of the take so every shift keeps most of it.
    """
    p, t = _arrays(pred, truth)
    vp = np.diff(p, axis=0).reshape(len(p) - 1, -1)
    vt = np.diff(t, axis=0).reshape(len(t) - 1, -1)
    ok = np.isfinite(vp) & np.isfinite(vt)
    with np.errstate(invalid="ignore"):
        vp = np.where(ok, vp - np.nanmean(np.where(ok, vp, np.nan), axis=0), 0.0)
        vt = np.where(ok, vt - np.nanmean(np.where(ok, vt, np.nan), axis=0), 0.0)
    vp, vt = np.nan_to_num(vp), np.nan_to_num(vt)
    n = len(vp)
    max_lag = int(min(max_lag, n // 4))
    if max_lag < 1:
        return float("nan")
    lags = np.arange(-max_lag, max_lag + 1)
    score = np.empty(len(lags))
    for i, k in enumerate(lags):
        if k >= 0:
            a, b, m = vp[k:], vt[: n - k], ok[k:] & ok[: n - k]
        else:
            a, b, m = vp[: n + k], vt[-k:], ok[: n + k] & ok[-k:]
        denom = np.sqrt(np.sum((a * m) ** 2) * np.sum((b * m) ** 2))
        score[i] = np.sum(a * b * m) / denom if denom > 0 else -np.inf
    i = int(np.argmax(score))
    best = float(lags[i])
    if 0 < i < len(lags) - 1 and np.isfinite(score[i - 1]) and np.isfinite(score[i + 1]):
        y0, y1, y2 = score[i - 1], score[i], score[i + 1]
        curv = y0 - 2.0 * y1 + y2
        if curv < 0:
            best += 0.5 * (y0 - y2) / curv
    return best


# -- joint limits -----------------------------------------------------------------------------------

def dof_violations(angles_deg, limits, tolerance_deg: float = 0.5) -> dict[str, dict[str, float]]:
    """How often and how far joint angles leave their limits.

    ``angles_deg``: bone name -> (F, k) angles in degrees (the solver's per-DOF angles, in the
    convention the limits are written in); ``limits``: bone name -> k (min, max) pairs, None for a
    DOF with no limit (or a locked DOF as (0, 0)). Returns bone name -> {'fraction': share of frames
    with any DOF out by more than ``tolerance_deg``, 'max_deg': the largest excess}; bones without
    limits are skipped. ``'_all'`` summarises every bone.
    """
    out: dict[str, dict[str, float]] = {}
    total_frames = 0
    total_bad = 0
    worst = 0.0
    for bone, ang in angles_deg.items():
        lim = limits.get(bone)
        if lim is None:
            continue
        a = np.atleast_2d(np.asarray(ang, float))
        if a.shape[0] == 1 and len(lim) != 1 and a.shape[1] != len(lim):
            a = a.T
        if a.shape[1] != len(lim):
            raise ValueError(f"dof_violations: bone {bone!r} has {a.shape[1]} angles but {len(lim)} limits")
        excess = np.zeros_like(a)
        for k, pair in enumerate(lim):
            if pair is None:
                continue
            lo, hi = pair
            excess[:, k] = np.maximum(lo - a[:, k], 0.0) + np.maximum(a[:, k] - hi, 0.0)
        excess = np.nan_to_num(excess)
        bad = (excess > tolerance_deg).any(axis=1)
        out[bone] = {"fraction": float(bad.mean()) if len(bad) else 0.0,
                     "max_deg": float(excess.max()) if excess.size else 0.0}
        total_frames += len(bad)
        total_bad += int(bad.sum())
        worst = max(worst, out[bone]["max_deg"])
    out["_all"] = {"fraction": total_bad / total_frames if total_frames else 0.0, "max_deg": worst}
    return out


def summary(pred, truth, align: bool = True) -> dict[str, float]:
    """The headline figures of one motion against its truth."""
    p, t = _arrays(pred, truth)
    a = _aligned(p, t, align)
    return {
        "position_mm": mean_position_error_mm(a, t, align=False),
        "direction_deg": bone_direction_error_deg(a, t, align=False),
        "p999_mm": percentile_error(a, t, 99.9, align=False),
        "lag_frames": lag_frames(a, t),
        "jitter": jitter(a),
        "truth_jitter": jitter(t),
        "coverage": coverage(p),
    }

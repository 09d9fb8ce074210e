"""One rigid alignment per take (Kabsch, no scale) between a pipeline's output and the truth.

The pipeline's output lives in its own frame (an armature standing on the floor, a re-imported BVH
in Blender metres converted back to sensor mm): one rotation and translation for the whole take
removes that frame's choice without hiding any per-frame error. Scale is not fitted, so a wrong
bone length shows up as error.
"""
from __future__ import annotations

import numpy as np


def _valid_pairs(pred: np.ndarray, truth: np.ndarray, mask: np.ndarray | None):
    pred = np.asarray(pred, float).reshape(-1, 3)
    truth = np.asarray(truth, float).reshape(-1, 3)
    if pred.shape != truth.shape:
        raise ValueError(f"rigid_align: pred has {pred.shape[0]} points, truth {truth.shape[0]}")
    ok = np.isfinite(pred).all(axis=1) & np.isfinite(truth).all(axis=1)
    if mask is not None:
        ok &= np.asarray(mask, bool).reshape(-1)
    return pred[ok], truth[ok]


def rigid_align(pred, truth, mask=None) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) minimising sum |R p + t - q|^2 over every valid point of the take (p in pred, q in truth).

    ``pred`` and ``truth`` are (F, 15, 3) (any (..., 3) of equal shape); points that are NaN in
    either, or False in ``mask``, are left out. R is a proper rotation (det +1).
    """
    p, q = _valid_pairs(pred, truth, mask)
    if len(p) < 3:
        raise ValueError(f"rigid_align: need at least 3 valid points, got {len(p)}")
    pc, qc = p.mean(axis=0), q.mean(axis=0)
    h = (p - pc).T @ (q - qc)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    t = qc - r @ pc
    return r, t


def apply_rigid(points, r: np.ndarray, t: np.ndarray) -> np.ndarray:
    """R p + t for every point of (..., 3); NaNs pass through."""
    return np.asarray(points, float) @ np.asarray(r).T + np.asarray(t)


def align_to(pred, truth, mask=None) -> np.ndarray:
    """``pred`` moved by its best rigid alignment onto ``truth``."""
    r, t = rigid_align(pred, truth, mask)
    return apply_rigid(pred, r, t)

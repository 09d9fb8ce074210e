"""A pose prior learned from optical mocap, for the monocular lift: the limbs' directions in the body frame.

Eight limb bones (upper arms, forearms, thighs, shins), each as a unit vector in the body frame of
``monocular.body_frame`` (x the performer's left, y up the spine, z out of the back), stacked into one
24-vector whose mean and covariance were fitted on real human poses (``tools/fit_limb_prior.py``: DEV BVH
clips on the MakeHuman rig, mirrored left/right, none of the held-out clips). The covariance carries what a
per-bone prior cannot: how real bodies move their limbs together (a knee bends one way, an arm swings
against its leg), the information MediaPipe's relative depth loses. Pure numpy.
"""
from __future__ import annotations

import numpy as np

# (from, to) landmark pairs, MediaPipe numbering; left bones first, then their mirror images in the same order.
BONES = ((11, 13), (13, 15), (23, 25), (25, 27), (12, 14), (14, 16), (24, 26), (26, 28))
MIRROR = (4, 5, 6, 7, 0, 1, 2, 3)       # bone k's mirror image (left <-> right)


def body_frames(points: np.ndarray) -> np.ndarray:
    """(..., 3, 3) body frames (rows x, y, z) of landmarks (..., 33, 3), as ``monocular.body_frame``; NaN if
    degenerate."""
    p = np.asarray(points, float)
    x = (p[..., 11, :] - p[..., 12, :]) + (p[..., 23, :] - p[..., 24, :])
    y = 0.5 * (p[..., 11, :] + p[..., 12, :] - p[..., 23, :] - p[..., 24, :])
    with np.errstate(invalid="ignore", divide="ignore"):
        x = x / np.linalg.norm(x, axis=-1, keepdims=True)
        y = y - np.sum(y * x, -1, keepdims=True) * x
        y = y / np.linalg.norm(y, axis=-1, keepdims=True)
    return np.stack([x, y, np.cross(x, y)], axis=-2)


def directions(points: np.ndarray) -> np.ndarray:
    """(..., 8, 3) the limb bones' unit directions in the body frame, from landmarks (..., 33, 3)."""
    p = np.asarray(points, float)
    a, b = np.array(BONES).T
    d = p[..., b, :] - p[..., a, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return np.einsum("...ij,...bj->...bi", body_frames(p), d)


def mirrored(dirs: np.ndarray) -> np.ndarray:
    """The same poses performed mirror-wise: left and right bones swapped, body-frame x negated."""
    return np.asarray(dirs, float)[..., MIRROR, :] * np.array([-1.0, 1.0, 1.0])


def fit(dirs: np.ndarray, floor_var: float = 1e-3, blocks: str = "full") -> tuple[np.ndarray, np.ndarray]:
    """Mean (24,) and covariance (24, 24) of directions (n, 8, 3) and their mirror images (rows with NaN
    dropped); ``floor_var`` is added on the diagonal (no direction is known better than ~0.03). ``blocks``:
    "full" (every bone with every other), "limb" (each limb's two bones together, the limbs independent) or
    "bone" (each bone alone)."""
    d = np.asarray(dirs, float).reshape(len(dirs), 8, 3)
    both = np.concatenate([d, mirrored(d)]).reshape(-1, 24)
    both = both[np.isfinite(both).all(1)]
    mean = both.mean(0)
    cov = np.cov(both, rowvar=False)
    if blocks != "full":
        size = {"limb": 6, "bone": 3}[blocks]
        group = np.arange(24) // size
        cov = np.where(group[:, None] == group[None, :], cov, 0.0)
    cov = cov + floor_var * np.eye(24)
    return mean, cov


def whitener(cov: np.ndarray) -> np.ndarray:
    """W (24, 24) with W.T @ W the precision: ``W @ (v - mean)`` is the prior's residual vector."""
    vals, vecs = np.linalg.eigh(np.asarray(cov, float))
    return (vecs / np.sqrt(np.maximum(vals, 1e-12))).T

"""The one small interface every joint filter implements.

A filter owns the state of one performer's 15 joints. The live path feeds it one frame at a time
(``update``: causal, one frame in, one frame out); baking and validation hand it a whole track
(``filter_arrays``), which for a causal filter is the same frame loop and for a non-causal
(zero-phase, offline) filter is the only way in.

The missing-data rule every filter obeys: a joint with confidence 0 or a non-finite coordinate in a
frame never enters any filter state; its output in that frame holds the filter's last estimate for
that joint, or NaN while it has none.
"""
from __future__ import annotations

from typing import ClassVar

import numpy as np

from ..joints import JOINT_COUNT
from ..track import JointTrack


def measured_mask(positions_mm: np.ndarray, confidence: np.ndarray) -> np.ndarray:
    """(..., 15) bool: the joint was measured (confidence > 0 and every coordinate finite)."""
    return (np.asarray(confidence) > 0) & np.isfinite(positions_mm).all(axis=-1)


def check_frame(positions_mm, confidence) -> tuple[np.ndarray, np.ndarray]:
    """One frame's arrays as float64, or a ValueError naming what has the wrong shape."""
    p = np.asarray(positions_mm, dtype=np.float64)
    c = np.asarray(confidence, dtype=np.float64)
    if p.shape != (JOINT_COUNT, 3):
        raise ValueError(f"filter update: positions_mm must have shape ({JOINT_COUNT}, 3), got {p.shape}")
    if c.shape != (JOINT_COUNT,):
        raise ValueError(f"filter update: confidence must have shape ({JOINT_COUNT},), got {c.shape}")
    return p, c


def check_track_arrays(time_s, positions_mm, confidence) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.asarray(time_s, dtype=np.float64)
    p = np.asarray(positions_mm, dtype=np.float64)
    c = np.asarray(confidence, dtype=np.float64)
    f = t.shape[0] if t.ndim == 1 else -1
    if t.ndim != 1 or p.shape != (f, JOINT_COUNT, 3) or c.shape != (f, JOINT_COUNT):
        raise ValueError(f"filter: expected time (F,), positions (F, {JOINT_COUNT}, 3), confidence "
                         f"(F, {JOINT_COUNT}); got {t.shape}, {p.shape}, {c.shape}")
    return t, p, c


class JointFilter:
    """One performer's 15-joint filter. Subclasses set ``causal`` and implement ``reset``/``update``
    (causal) or ``filter_arrays`` (non-causal)."""

    causal: ClassVar[bool] = True
    name: ClassVar[str] = ""

    def reset(self) -> None:
        """Forget every joint's state (a new performer, or tracking restarted)."""
        raise NotImplementedError

    def update(self, t_s: float, positions_mm: np.ndarray, confidence: np.ndarray) -> np.ndarray:
        """One frame in (sensor mm, (15, 3); confidence (15,)), one filtered frame out (15, 3)."""
        raise NotImplementedError

    def filter_arrays(self, time_s: np.ndarray, positions_mm: np.ndarray,
                      confidence: np.ndarray) -> np.ndarray:
        """A whole track, (F, 15, 3) out. For a causal filter: ``update`` frame by frame from a reset."""
        t, p, c = check_track_arrays(time_s, positions_mm, confidence)
        self.reset()
        out = np.empty_like(p)
        for i in range(len(t)):
            out[i] = self.update(t[i], p[i], c[i])
        return out


class OfflineJointFilter(JointFilter):
    """A non-causal filter: it needs the whole track, so it has no live ``update``."""

    causal: ClassVar[bool] = False

    def reset(self) -> None:
        pass

    def update(self, t_s, positions_mm, confidence):
        raise TypeError(f"filter {self.name!r} is offline (zero-phase): it needs the whole track, "
                        "use filter_track() or filter_arrays(), or pick a causal filter for live use")


class HoldLast:
    """The missing-data rule's output side: per joint, the last estimate (NaN until there is one)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.value = np.full((JOINT_COUNT, 3), np.nan)

    def apply(self, estimate: np.ndarray, updated: np.ndarray) -> np.ndarray:
        self.value[updated] = estimate[updated]
        return self.value.copy()


def filter_track(track: JointTrack, name: str, **params) -> JointTrack:
    """Apply the filter registered as ``name`` (with ``params``) to a whole track, offline.

    Causal filters run frame by frame from a fresh state; non-causal ones see the whole track. The
    result keeps the input's confidences, so a held estimate still reads as "not measured here".
    """
    from . import make_filter  # the registry imports this module

    flt = make_filter(name, **params)
    out = flt.filter_arrays(track.time_s, track.positions_mm, track.confidence)
    result = track.with_positions(out)
    result.meta = dict(track.meta, filter=name, filter_params=dict(params))
    return result

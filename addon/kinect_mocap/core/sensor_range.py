"""Joints a depth sensor cannot have measured, marked unseen before anything else looks at them.

A depth camera sees forward: a joint at or behind the sensor's plane (z <= 0 mm), beyond
``MAX_DEPTH_MM`` (no consumer depth sensor reaches 8 m: Kinect v1 and v2 stop at 4-4.5 m, the
Xtion and Astra at 3.5-8 m), or with a NaN / infinite coordinate is an importer's, a tracker's or a
file's error, never a measurement. Such a joint gets confidence 0 and a NaN position, which every
stage already treats as "not seen this frame" (the filters carry or hold it, the solver holds the
bone), so one bad value cannot explode a take.
"""
from __future__ import annotations

import numpy as np

MAX_DEPTH_MM = 8000.0


def out_of_range(positions_mm) -> np.ndarray:
    """(..., 15) bool: the joint's position is not one a depth sensor can produce."""
    p = np.asarray(positions_mm, float)
    with np.errstate(invalid="ignore"):
        finite = np.isfinite(p).all(axis=-1)
        z = p[..., 2]
        return ~finite | ~((z > 0.0) & (z <= MAX_DEPTH_MM))


def mask_out_of_range(positions_mm, confidence) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(positions, confidence, bad): copies with the impossible joints that were reported as seen
    (confidence > 0) made unseen, and which they were (bool, like ``confidence``)."""
    p = np.asarray(positions_mm, float)
    c = np.asarray(confidence, float)
    bad = out_of_range(p) & (c > 0)
    if not bad.any():
        return p, c, bad
    p = np.where(bad[..., None], np.nan, p)
    c = np.where(bad, 0.0, c)
    return p, c, bad


def describe(count: int, frames: int) -> str:
    return (f"{count} joint sample{'s' if count != 1 else ''} in {frames} frame{'s' if frames != 1 else ''} "
            f"treated as unseen (at or behind the sensor, beyond {MAX_DEPTH_MM / 1000:g} m, or NaN)")

"""A dense, one-performer view of a capture: the arrays every offline stage (filter, solve, bake,
validate) works on. A take (see ``take.py``) holds every user of every frame as streamed; a
``JointTrack`` is one user's joints over time, in sensor space (millimetres, NiTE axes).

Missing data is explicit: a joint not seen in a frame has confidence 0 and NaN position, so no
stage can mistake it for a measurement at the origin.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .joints import JOINT_COUNT


@dataclass
class JointTrack:
    time_s: np.ndarray                 # (F,) float64, seconds from the first frame, strictly increasing
    frame_index: np.ndarray            # (F,) int64, the source's own frame numbers (may have gaps)
    positions_mm: np.ndarray           # (F, 15, 3) float64, sensor space; NaN where not seen
    confidence: np.ndarray             # (F, 15) float64 in [0, 1]; 0 where not seen
    orientations: np.ndarray | None = None   # (F, 15, 4) x, y, z, w in sensor axes, or None
    floor_point_mm: np.ndarray | None = None  # (F, 3) a point on the floor, NaN rows where unknown
    floor_normal: np.ndarray | None = None    # (F, 3) unit normal pointing up, NaN rows where unknown
    mirrored: bool = False
    user_id: int = 0
    source: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        f = len(self.time_s)
        expect = {
            "frame_index": (f,), "positions_mm": (f, JOINT_COUNT, 3), "confidence": (f, JOINT_COUNT),
        }
        for name, shape in expect.items():
            got = np.shape(getattr(self, name))
            if got != shape:
                raise ValueError(f"JointTrack.{name}: expected shape {shape}, got {got}")
        for name, shape in (("orientations", (f, JOINT_COUNT, 4)), ("floor_point_mm", (f, 3)),
                            ("floor_normal", (f, 3))):
            v = getattr(self, name)
            if v is not None and np.shape(v) != shape:
                raise ValueError(f"JointTrack.{name}: expected shape {shape}, got {np.shape(v)}")

    def __len__(self) -> int:
        return len(self.time_s)

    @property
    def valid(self) -> np.ndarray:
        """(F, 15) bool: the joint was measured (confidence > 0 and a finite position)."""
        return (self.confidence > 0) & np.isfinite(self.positions_mm).all(axis=-1)

    @property
    def frame_rate(self) -> float:
        """Median frame rate in Hz (sources with irregular steps still get a sensible figure)."""
        if len(self) < 2:
            return 30.0
        dt = np.diff(self.time_s)
        dt = dt[dt > 0]
        return float(1.0 / np.median(dt)) if len(dt) else 30.0

    def with_positions(self, positions_mm: np.ndarray, confidence: np.ndarray | None = None) -> "JointTrack":
        """A copy with new positions (a filter's output), everything else shared."""
        return replace(self, positions_mm=np.asarray(positions_mm, float),
                       confidence=self.confidence if confidence is None else np.asarray(confidence, float))

    def slice(self, start: int, stop: int) -> "JointTrack":
        def cut(a):
            return None if a is None else a[start:stop]
        return replace(self, time_s=self.time_s[start:stop], frame_index=self.frame_index[start:stop],
                       positions_mm=self.positions_mm[start:stop], confidence=self.confidence[start:stop],
                       orientations=cut(self.orientations), floor_point_mm=cut(self.floor_point_mm),
                       floor_normal=cut(self.floor_normal))

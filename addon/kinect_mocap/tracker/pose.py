"""MediaPipe Pose on one colour frame, lifted to the 15 NiTE joints in sensor millimetres.

``PoseTracker(intrinsics)`` with intrinsics of the colour camera uses the registered depth image;
``PoseTracker(None)`` (or a frame without depth) is monocular: MediaPipe's world landmarks give the
shape in metres, the field of view (``monocular_hfov_deg``, default ``DEFAULT_MONOCULAR_HFOV_DEG``)
and the 2D landmarks give the placement, and the floor (the lowest foot, once seen standing) fixes the
scale of the distance. No bpy; MediaPipe is imported when the first tracker is made.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.joints import JOINT_COUNT

DEFAULT_MONOCULAR_HFOV_DEG = 60.0   # a typical webcam / phone main camera (Kinect v1 colour: 62.7)
MEDIAPIPE_MODEL = "mediapipe.solutions.pose, model_complexity=1 (pose_landmark_full, bundled in the wheel)"
LANDMARK_COUNT = 33


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the colour image (pixels). The depth passed with a frame is registered to it."""
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def from_hfov(cls, width: int, height: int, hfov_deg: float, vfov_deg: float | None = None) -> "Intrinsics":
        fx = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
        fy = fx if vfov_deg is None else (height / 2.0) / np.tan(np.radians(vfov_deg) / 2.0)
        return cls(float(fx), float(fy), (width - 1) / 2.0, (height - 1) / 2.0, int(width), int(height))

    def scaled_to(self, width: int, height: int) -> "Intrinsics":
        sx, sy = width / self.width, height / self.height
        return Intrinsics(self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5,
                          int(width), int(height))


KINECT_V1 = Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)


@dataclass
class MediaPipeResult:
    """One MediaPipe Pose run, unchanged apart from units (for baselines that reuse it)."""
    detected: bool
    landmarks_px: np.ndarray      # (33, 2) pixels, x right, y down (NaN when not detected)
    landmarks_z: np.ndarray       # (33,) MediaPipe's relative depth, in pixels of x's scale
    world_m: np.ndarray           # (33, 3) world landmarks, metres, MediaPipe's axes (x right, y down, hips origin)
    visibility: np.ndarray        # (33,)
    presence: np.ndarray          # (33,)


@dataclass
class PoseEstimate:
    timestamp_s: float
    detected: bool
    joints_mm: np.ndarray         # (15, 3) sensor mm (X right, Y up, Z away); NaN where not detected
    confidence: np.ndarray        # (15,) in [0, 1]
    from_depth: np.ndarray        # (15,) bool
    mediapipe: MediaPipeResult
    info: dict = field(default_factory=dict)   # diagnostics: lock decisions, scale, etc.


def mp_world_to_sensor(world_m: np.ndarray) -> np.ndarray:
    """MediaPipe world (metres; x image-right, y down, z away-ish) -> sensor axes in mm (X right, Y up, Z away)."""
    w = np.asarray(world_m, dtype=np.float64)
    return np.stack([w[..., 0], -w[..., 1], w[..., 2]], axis=-1) * 1000.0


class PoseTracker:
    """MediaPipe Pose (model_complexity=1, never downloads) -> 15 NiTE joints in sensor mm.

    intrinsics: the colour camera's, or None for monocular (from the image size and ``monocular_hfov_deg``).
    Options: ``monocular_hfov_deg`` (DEFAULT_MONOCULAR_HFOV_DEG), ``min_detection_confidence`` (0.5),
    ``min_tracking_confidence`` (0.5), ``lock_jump_mm`` (how far the locked performer's torso may move
    between frames before a detection is taken for someone else), ``static_image_mode`` (False: video).
    ``process(rgb, depth_mm=None, timestamp_s=0.0) -> PoseEstimate`` (see the package docstring).
    """

    def __init__(self, intrinsics: Intrinsics | None, **options):
        raise NotImplementedError

    def process(self, rgb: np.ndarray, depth_mm: np.ndarray | None = None, timestamp_s: float = 0.0) -> PoseEstimate:
        raise NotImplementedError

    def settings(self) -> dict:
        """The tracker, model and settings, JSON-safe (for a take header's ``extra``)."""
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

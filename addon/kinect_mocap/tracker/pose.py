"""MediaPipe Pose on one colour frame, lifted to the 15 NiTE joints in sensor millimetres.

``PoseTracker(intrinsics)`` with intrinsics of the colour camera uses the registered depth image;
``PoseTracker(None)`` (or a frame without depth) is monocular (``tracker.monocular.MonocularLifter``): each
landmark on its 2D ray through the field of view (``monocular_hfov_deg``, default ``DEFAULT_MONOCULAR_HFOV_DEG``),
bones at lengths held over time from MediaPipe's metric world landmarks (whose relative depths say which way each
bone points), the ankles held on a floor fitted causally under them (``floor``, sent with the frames).
Depth mode keeps the limbs' bones: a limb landmark's depth sample that does not keep its bone's running length
from the measured parent gives way to one that does, or, hidden behind the parent's own surface, to the point on
its ray at that length (``PoseTracker._keep_bone``, ``_keep_chain``). A joint the depth did not measure is not
reported where its pixel shows only surfaces well behind it (``PoseTracker._seen_through``). A limb sample taken by
its bone's reach that is another limb's surface crossing it gives way to the model's bone (``_other_limbs``); a frame
whose torso is beyond the depth's range is lifted monocularly, with the limbs the depth does show measured on it
(``_limbs_on_monocular``).
What each depth-mode rule was measured to do, and what was tried and left out: ``docs/open_tracker.md``.
No bpy; MediaPipe is imported when the first tracker is made.
"""
from __future__ import annotations

import os
import re
import sys
import tempfile
from dataclasses import dataclass, field

import numpy as np

from ..core import joints as J
from ..core.joints import JOINT_COUNT, JOINTS as JOINT_NAMES
from . import depth_lift, plausibility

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
    landmarks_mm: np.ndarray | None = None     # (33, 3) the lifted landmarks, sensor mm (before the mapping)
    model_joints_mm: np.ndarray | None = None  # (15, 3) the model's own 3D joints (its bone lengths), sensor axes


def mp_world_to_sensor(world_m: np.ndarray) -> np.ndarray:
    """MediaPipe world (metres; x image-right, y down, z away-ish) -> sensor axes in mm (X right, Y up, Z away)."""
    w = np.asarray(world_m, dtype=np.float64)
    return np.stack([w[..., 0], -w[..., 1], w[..., 2]], axis=-1) * 1000.0


class TrackerUnavailable(RuntimeError):
    """MediaPipe is not installed (or fails to import): ``str()`` says what to install."""


INSTALL_HINT = ("pip install mediapipe==0.10.21 opencv-contrib-python==4.11.0.86 numpy==1.26.4 "
                "(into the Python that runs `kinect-mocap track`: CPython 3.11 or 3.12)")

# Depth of a landmark's joint centre behind the body surface the depth camera sees there (mm): half the
# thickness of the body part, from the MakeHuman body's proportions (HEAD uses the face surface).
SURFACE_TO_CENTRE_MM = np.array(
    [95.0] * 11 +      # face: HEAD is the skull base, this far behind the face's surface (not the skin's depth)
    [55.0, 55.0, 40.0, 40.0, 30.0, 30.0, 15.0, 15.0, 15.0, 15.0, 15.0, 15.0] +   # shoulders .. thumbs
    [85.0, 85.0, 50.0, 50.0, 40.0, 40.0, 30.0, 30.0, 20.0, 20.0])                # hips .. foot index
TORSO_SURFACE_TO_CENTRE_MM = 100.0
DEPTH_TOLERANCE_MM = 220.0        # a depth sample this far from where the model expects the body is not the body
MIN_CLUSTER_SAMPLES = 3         # a depth cluster of fewer samples is noise, not a surface
CLUSTER_GAP_MM = 50.0             # depth samples further apart than this belong to different surfaces
REACH_FALLBACK = True            # a limb sample far from the model's depth guess, within its bone's reach, is taken
REACH_FACTOR, REACH_MARGIN_MM = 1.3, 50.0    # the reach: the model's bone length x 1.3 + 50 mm
UNSEEN_GUESS_CONFIDENCE = 0.5    # depth mode: a joint without depth and less visible than this is not reported
FACE_REACH_MM = 120.0            # the face's depth from the shoulders' is at most this far off
PLAUSIBILITY_GATE = False        # depth mode: implausible joints not reported (plausibility.JointGate); off:
                                 # the holes made the solved skeleton worse (held out)
OCCLUDER_MARGIN_MM = 80.0         # a limb expected this much nearer in front of a landmark hides it

# Limb segments (landmark pairs) that can hide a landmark behind them.
_SEGMENTS = ((11, 13), (13, 15), (12, 14), (14, 16), (15, 19), (16, 20), (23, 25), (25, 27), (24, 26), (26, 28))
_SEG_A = np.array([a for a, _ in _SEGMENTS])
# Each landmark's parent on the body (-1: placed from the torso): shoulders and hips from the torso, then out
# along the limbs; the face from the shoulders' torso prior.
_LIFT_PARENT = np.full(LANDMARK_COUNT, -1)
for _child, _parent in ((13, 11), (14, 12), (15, 13), (16, 14), (17, 15), (19, 15), (21, 15), (18, 16), (20, 16),
                        (22, 16), (25, 23), (26, 24), (27, 25), (28, 26), (29, 27), (31, 27), (30, 28), (32, 28)):
    _LIFT_PARENT[_child] = _parent
_LIFT_ORDER = [11, 12, 23, 24] + list(range(11)) + [13, 14, 25, 26, 15, 16, 27, 28, 17, 18, 19, 20, 21, 22,
                                                    29, 30, 31, 32]
assert sorted(_LIFT_ORDER) == list(range(LANDMARK_COUNT))
# A landmark less visible than this is not sampled: its 2D position is the model's guess at a hidden point, and the
# depth there is whatever hides it (an arm behind the back: its wrist takes the belly's depth).
MIN_SAMPLE_VISIBILITY = 0.15
WINDOW_FRACTION = 0.06          # depth window half-size per landmark, as a share of the torso's size in pixels
LIMB_WINDOW_FRACTION = 0.03     # elbows, wrists, knees, ankles: smaller (thin limbs)
_LIMB_ENDS = frozenset((13, 14, 15, 16, 25, 26, 27, 28))
_SEGMENT_ENDS = frozenset((15, 16, 27, 28))    # wrists, ankles
_SEGMENT_T = np.array([0.6, 0.7, 0.8, 0.9])       # where along the forearm / shin they are sampled without their own
# Off: since the bone-length check they only hurt (an arm reaching at the camera took the body behind the forearm
# and extrapolated the wrist behind the hand).
SEGMENT_SAMPLES = False
# Depth mode: a joint not measured in depth whose pixel's depth window (GUESS_WINDOW_PX each side, at least
# GUESS_MIN_SAMPLES samples) shows only surfaces more than GUESS_BEHIND_MM behind it is not reported: were it there,
# the camera would see it, not them (the model's 2D or depth guess is wrong). Constants chosen on the tune split.
GUESS_BEHIND_MM: float | None = 200.0
GUESS_WINDOW_PX = 3
GUESS_MIN_SAMPLES = 5
# Depth mode: the torso joints' offsets (mm) in the body frame (lateral: towards the performer's left for the
# left joints, mirrored for the right; up: hips -> neck; back: lateral x up), from where the depth-lifted
# landmarks put them to the rig's joints: ``depth_lift.measure_body_offsets`` on the tune split (4 clips, 300
# frames; the median, left and right pooled, HEAD/NECK/TORSO on the midline).
BODY_OFFSETS_MM = {
    J.HEAD: (0.0, -21.4, 20.0), J.NECK: (0.0, -19.9, 40.9), J.TORSO: (0.0, -19.5, 30.4),
    J.L_SHOULDER: (16.9, -12.2, -11.0), J.R_SHOULDER: (-16.9, -12.2, -11.0),
    J.L_HIP: (19.5, -26.1, 19.7), J.R_HIP: (-19.5, -26.1, 19.7),
}

_SEG_B = np.array([b for _, b in _SEGMENTS])
# Depth mode, a frame whose torso is beyond the depth's range: limbs the depth does show are measured on the
# monocular lift (``PoseTracker._limbs_on_monocular``).
LIMBS_ON_MONOCULAR = True
# Depth mode: a limb landmark taken by its bone's reach (far from the model's guess) whose surface is another measured
# limb's crossing it in the image is that limb, not its own (``PoseTracker._other_limbs``).
OTHER_LIMB_MM: float | None = 80.0         # a surface of the far one's window this close to its new depth is taken instead
# Depth mode: a limb landmark's depth sample is checked against its bone's length from the measured parent (the
# running median of the lengths measured so far, ``depth_lift.BoneLengths`` kinds): ``PoseTracker._keep_bone``.
BONE_CHECK = True
BONE_MIN_SAMPLES = 5              # lengths measured before the check acts (a median of 5: two outliers cannot move it)
_BONE_KIND = {13: 0, 14: 0, 25: 1, 26: 1, 15: 2, 16: 2, 27: 3, 28: 3}   # elbow, knee, wrist, ankle -> kind
BONE_TOLERANCE, BONE_TOLERANCE_MM = 0.35, 80.0   # a sample this far (relative / at least, mm) off the length misfits
BONE_CHAIN = True
_BONE_CHILD = {13: 15, 14: 16, 25: 27, 26: 28}    # elbow -> wrist, knee -> ankle
BONE_HIDDEN_MARGIN_MM = 30.0    # a sample this far in front of the parent's surface may be the joint's own
# Not here, measured worse held out (docs/open_tracker.md): a limb without depth on its ray at its bone's length,
# half confidence for joints the depth did not measure, the far shoulder (hip) of a squashed pair moved behind.


# What MediaPipe's C++ side writes straight to fd 2 while a model starts (its graph threads, from its creation
# to its first result): `track`'s stderr is one line per problem, so these are dropped. Python's own writes
# (the watchdog's line, from any thread) go to the real stderr meanwhile; other C-level lines are passed on.
_MEDIAPIPE_STARTUP_LOG = re.compile(r"(INFO: Created TensorFlow Lite XNNPACK delegate"
                                    r"|WARNING: All log messages before absl::InitializeLog"
                                    r"|[IWE]\d{4} [\d:. ]+\d+ inference_feedback_manager\.cc)")


class _StartupLogFilter:
    """fd 2 caught while any model is starting (``open()`` .. ``close()``, counted: trackers made together
    share one); ``sys.stderr`` on the real stderr meanwhile."""
    _open = 0
    _state = None

    def __init__(self):
        self._counted = False

    def open(self) -> "_StartupLogFilter":
        cls = type(self)
        if cls._open == 0:
            try:
                fd = sys.stderr.fileno()
            except (AttributeError, OSError, ValueError):   # no real stderr (captured, an IDE): nothing to filter
                return self
            sys.stderr.flush()
            saved, caught = os.dup(fd), tempfile.TemporaryFile()
            python_stderr = sys.stderr
            sys.stderr = open(saved, "w", buffering=1, closefd=False, errors="backslashreplace")
            os.dup2(caught.fileno(), fd)
            cls._state = (fd, saved, caught, python_stderr)
        cls._open += 1
        self._counted = True
        return self

    def close(self) -> None:
        cls = type(self)
        if not self._counted:
            return
        self._counted = False
        cls._open -= 1
        if cls._open:
            return
        fd, saved, caught, python_stderr = cls._state
        cls._state = None
        sys.stderr.flush()
        os.dup2(saved, fd)
        ours, sys.stderr = sys.stderr, python_stderr
        ours.close()
        os.close(saved)
        caught.seek(0)
        lines = caught.read().decode("utf-8", "replace").splitlines(keepends=True)
        caught.close()
        kept = "".join(ln for ln in lines if not _MEDIAPIPE_STARTUP_LOG.match(ln))
        if kept:
            sys.stderr.write(kept)
            sys.stderr.flush()


def _landmark_name(i: int) -> str:
    from .mapping import LANDMARK_NAMES
    return LANDMARK_NAMES[i]


def _ray_rotation(u: float, v: float, intr: Intrinsics) -> np.ndarray:
    """The rotation taking the optical axis (0, 0, 1) onto the ray through pixel (u, v), sensor axes.

    MediaPipe predicts world landmarks from a crop centred on the person, so they are posed as seen
    along that crop's ray, not along the optical axis."""
    ray = np.array([(u - intr.cx) / intr.fx, -(v - intr.cy) / intr.fy, 1.0])
    ray /= np.linalg.norm(ray)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, ray)
    s, c = np.linalg.norm(axis), float(ray @ z)
    if s < 1e-9:
        return np.eye(3)
    k = axis / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - c) * (kx @ kx)


def back_project(px: np.ndarray, z_mm: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """Pixels (n, 2) at depths (n,) -> sensor mm (n, 3) (X right, Y up, Z away)."""
    px = np.asarray(px, float)
    z = np.asarray(z_mm, float)
    return np.stack([(px[:, 0] - intr.cx) * z / intr.fx, -(px[:, 1] - intr.cy) * z / intr.fy, z], axis=1)


def place_by_projection(shape_mm: np.ndarray, px: np.ndarray, weight: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """The translation t (3,) for which shape_mm + t projects best onto the pixels px (weighted least squares,
    linear in t after multiplying out the perspective division; two reweighting passes by 1/depth)."""
    ok = np.isfinite(px).all(1) & np.isfinite(shape_mm).all(1) & (weight > 0)
    if ok.sum() < 3:
        return np.array([np.nan, np.nan, np.nan])
    s, p, w = shape_mm[ok], px[ok], weight[ok]
    du, dv = p[:, 0] - intr.cx, -(p[:, 1] - intr.cy)
    t = np.array([0.0, 0.0, 2500.0])
    for _ in range(3):
        zi = np.maximum(s[:, 2] + t[2], 100.0)
        sw = np.sqrt(w) / zi
        # fx (X + tx) = du (Z + tz)  and  fy (Y + ty) = dv (Z + tz)
        a = np.zeros((2 * len(s), 3))
        b = np.zeros(2 * len(s))
        a[0::2, 0], a[0::2, 2], b[0::2] = intr.fx, -du, du * s[:, 2] - intr.fx * s[:, 0]
        a[1::2, 1], a[1::2, 2], b[1::2] = intr.fy, -dv, dv * s[:, 2] - intr.fy * s[:, 1]
        ww = np.repeat(sw, 2)
        t = np.linalg.lstsq(a * ww[:, None], b * ww, rcond=None)[0]
    return t


def _clusters(values: np.ndarray) -> list[np.ndarray]:
    """Depth samples split into surfaces: sorted, cut where neighbours differ by more than CLUSTER_GAP_MM."""
    v = np.sort(values)
    return np.split(v, np.flatnonzero(np.diff(v) > CLUSTER_GAP_MM) + 1)


class PoseTracker:
    """MediaPipe Pose (model_complexity=1, never downloads) -> 15 NiTE joints in sensor mm.

    intrinsics: the colour camera's, or None for monocular (from the image size and ``monocular_hfov_deg``).
    Options: ``monocular_hfov_deg`` (DEFAULT_MONOCULAR_HFOV_DEG), ``min_detection_confidence`` (0.5),
    ``min_tracking_confidence`` (0.5), ``lock_jump_mm`` (600: how far the locked performer's torso may move
    in one frame, plus 3 m/s times the frame interval, before a detection is taken for someone else),
    ``lost_after_s`` (1.0: a locked performer unseen this long is released), ``static_image_mode`` (False),
    ``segmentation`` (True: MediaPipe's person mask keeps depth samples on the body).
    ``process(rgb, depth_mm=None, timestamp_s=0.0) -> PoseEstimate`` (see the package docstring).
    """

    def __init__(self, intrinsics: Intrinsics | None, *, monocular_hfov_deg: float = DEFAULT_MONOCULAR_HFOV_DEG,
                 min_detection_confidence: float = 0.5, min_tracking_confidence: float = 0.5,
                 lock_jump_mm: float = 600.0, lost_after_s: float = 1.0, static_image_mode: bool = False,
                 segmentation: bool = True, weights: np.ndarray | None = None):
        from . import mapping
        try:
            import mediapipe as mp  # noqa: F401 (import error -> one clear line)
            from mediapipe.python.solutions import pose as mp_pose
        except Exception as exc:   # ImportError, or a binary that does not load
            raise TrackerUnavailable(f"MediaPipe is not available ({exc}); {INSTALL_HINT}") from exc
        self.intrinsics = intrinsics
        self.monocular_hfov_deg = float(monocular_hfov_deg)
        self.min_detection_confidence = float(min_detection_confidence)
        self.min_tracking_confidence = float(min_tracking_confidence)
        self.lock_jump_mm = float(lock_jump_mm)
        self.lost_after_s = float(lost_after_s)
        self.static_image_mode = bool(static_image_mode)
        self.segmentation = bool(segmentation)
        self.weights = mapping.WEIGHTS if weights is None else np.asarray(weights, float)
        self._mp_pose = mp_pose
        self._mp_version = getattr(mp, "__version__", "?")
        self._starting = {}          # model id -> its start-up log filter, until its first frame
        self._pose = self._new_pose(self.static_image_mode)
        self._search = None          # a static-image instance, made when someone else walks in
        self.user_id = 0             # the locked performer's id (0: none yet)
        self._last_centre = None     # (3,) mm, the locked performer's TORSO
        self._last_seen_s = None
        from .monocular import MONOCULAR_WEIGHTS, MonocularLifter
        self._monocular = MonocularLifter()   # monocular: bone lengths and the floor, over the frames so far
        if weights is None and intrinsics is None:   # colour only: the NECK row measured on the monocular lift
            self.weights = MONOCULAR_WEIGHTS
        self.floor = None            # monocular: (point (3,), normal (3,)) fitted from the feet
        # Depth: limbs on their pixels' rays at running bone lengths (depth_lift.place_limbs). Off: no better than
        # the forearm / shin samples and the model's bone used now.
        self.limb_rays = False
        self._bones = depth_lift.BoneLengths()
        self._checked_bones = depth_lift.BoneLengths(min_samples=BONE_MIN_SAMPLES)   # the bone-length check's own
        # Depth mode: joints that cannot be right (a limb without depth, a bone of impossible length, an
        # impossible jump, a track's first frame's limbs) are sent as not tracked (plausibility.JointGate).
        # Off by default: raw p99.9 better, but the joints through filter + solve worse (plausibility's docstring).
        self.plausibility_gate = PLAUSIBILITY_GATE
        self._gate = plausibility.JointGate()
        self._prev_detected = False

    def _new_pose(self, static: bool):
        quiet = _StartupLogFilter().open()
        try:
            model = self._mp_pose.Pose(static_image_mode=static, model_complexity=1, smooth_landmarks=not static,
                                       enable_segmentation=self.segmentation, smooth_segmentation=not static,
                                       min_detection_confidence=self.min_detection_confidence,
                                       min_tracking_confidence=self.min_tracking_confidence)
        except BaseException:
            quiet.close()
            raise
        self._starting[id(model)] = quiet
        return model

    def settings(self) -> dict:
        from . import mapping
        from .monocular import MONOCULAR_WEIGHTS
        return {"tracker": "kinect_mocap.tracker", "model": MEDIAPIPE_MODEL, "mediapipe": self._mp_version,
                "mode": "monocular" if self.intrinsics is None else "depth",
                "intrinsics": None if self.intrinsics is None else self.intrinsics.__dict__.copy(),
                "monocular_hfov_deg": self.monocular_hfov_deg,
                "min_detection_confidence": self.min_detection_confidence,
                "min_tracking_confidence": self.min_tracking_confidence,
                "lock_jump_mm": self.lock_jump_mm, "lost_after_s": self.lost_after_s,
                "segmentation": self.segmentation,
                "depth_lifting": {"body_offsets_mm": {J.JOINTS[k]: list(v) for k, v in BODY_OFFSETS_MM.items()},
                                  "segment_samples": bool(SEGMENT_SAMPLES), "limb_rays": bool(self.limb_rays),
                                  "bone_check": {"tolerance": BONE_TOLERANCE, "tolerance_mm": BONE_TOLERANCE_MM,
                                                 "hidden_margin_mm": BONE_HIDDEN_MARGIN_MM,
                                                 "min_lengths": BONE_MIN_SAMPLES, "chain": bool(BONE_CHAIN)}
                                  if BONE_CHECK else None,
                                  "seen_through": None if GUESS_BEHIND_MM is None else
                                  {"behind_mm": GUESS_BEHIND_MM, "window_px": GUESS_WINDOW_PX,
                                   "min_samples": GUESS_MIN_SAMPLES},
                                  "other_limb_mm": OTHER_LIMB_MM,
                                  "limbs_on_monocular": bool(LIMBS_ON_MONOCULAR),
                                  "min_cluster_samples": MIN_CLUSTER_SAMPLES,
                                  "min_sample_visibility": MIN_SAMPLE_VISIBILITY,
                                  "unseen_guess_confidence": UNSEEN_GUESS_CONFIDENCE},
                "plausibility_gate": plausibility.settings() if self.plausibility_gate else None,
                "mapping": {"head_toward_shoulders": mapping.HEAD_TOWARD_SHOULDERS,
                            "neck_toward_ears": mapping.NECK_TOWARD_EARS,
                            "weights": "monocular NECK row" if self.weights is MONOCULAR_WEIGHTS else
                            ("mapping.WEIGHTS" if self.weights is mapping.WEIGHTS else "given")},
                "monocular": self._monocular.settings()}

    def close(self) -> None:
        for p in (self._pose, self._search):
            if p is not None:
                p.close()
        self._pose = self._search = None
        for quiet in self._starting.values():      # a model closed before its first frame
            quiet.close()
        self._starting.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------------------------------
    def _intrinsics_for(self, w: int, h: int) -> Intrinsics:
        if self.intrinsics is None:
            return Intrinsics.from_hfov(w, h, self.monocular_hfov_deg)
        if (self.intrinsics.width, self.intrinsics.height) != (w, h):
            return self.intrinsics.scaled_to(w, h)
        return self.intrinsics

    @staticmethod
    def _result(res, w: int, h: int) -> tuple[MediaPipeResult, np.ndarray | None]:
        nan = np.full((LANDMARK_COUNT, 2), np.nan)
        if res.pose_landmarks is None or res.pose_world_landmarks is None:
            return MediaPipeResult(False, nan, np.full(LANDMARK_COUNT, np.nan), np.full((LANDMARK_COUNT, 3), np.nan),
                                   np.zeros(LANDMARK_COUNT), np.zeros(LANDMARK_COUNT)), None
        lm = np.array([(p.x, p.y, p.z, p.visibility, p.presence) for p in res.pose_landmarks.landmark])
        wl = np.array([(p.x, p.y, p.z) for p in res.pose_world_landmarks.landmark])
        mask = getattr(res, "segmentation_mask", None)
        return MediaPipeResult(True, lm[:, :2] * (w, h), lm[:, 2] * w, wl, lm[:, 3], lm[:, 4]), mask

    def process(self, rgb: np.ndarray, depth_mm: np.ndarray | None = None, timestamp_s: float = 0.0) -> PoseEstimate:
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"colour frame: expected uint8 (H, W, 3) RGB, got {rgb.dtype} {rgb.shape}")
        h, w = rgb.shape[:2]
        if depth_mm is not None and np.asarray(depth_mm).shape != (h, w):
            raise ValueError(f"depth frame {np.asarray(depth_mm).shape[::-1]} is not registered to the "
                             f"{w}x{h} colour frame (expected the same size)")
        intr = self._intrinsics_for(w, h)
        if self._last_seen_s is not None and timestamp_s - self._last_seen_s > self.lost_after_s:
            self._last_centre = self._last_seen_s = None    # released: the next one seen is locked
        mpr, mask = self._result(self._run(self._pose, rgb), w, h)
        est = self._estimate(mpr, mask, depth_mm, intr, timestamp_s)
        if est.detected and not self._consistent(est, timestamp_s):
            est = self._search_locked(rgb, mpr, depth_mm, intr, timestamp_s)
        if depth_mm is not None and self.intrinsics is not None and self.plausibility_gate and est.detected:
            self._apply_gate(est, timestamp_s)
        self._prev_detected = bool(mpr.detected)
        self._update_lock(est, timestamp_s)
        return est

    def _apply_gate(self, est: PoseEstimate, t: float) -> None:
        rejected = self._gate.check(est.joints_mm, est.from_depth, est.model_joints_mm, t,
                                    new_track=not self._prev_detected)
        bad = np.zeros(JOINT_COUNT, bool)
        for why, r in rejected.items():
            if r.any():
                est.info.setdefault("implausible", {})[why] = [JOINT_NAMES[k] for k in np.nonzero(r)[0]]
                bad |= r
        if bad.any():
            est.joints_mm[bad] = np.nan
            est.confidence[bad] = 0.0
            est.from_depth[bad] = False
            est.detected = bool(np.isfinite(est.joints_mm).all(1).any())

    # ------------------------------------------------------------------------------------------
    def _estimate(self, mpr, mask, depth_mm, intr, t) -> PoseEstimate:
        n = JOINT_COUNT
        if not mpr.detected:
            return PoseEstimate(t, False, np.full((n, 3), np.nan), np.zeros(n), np.zeros(n, bool), mpr)
        from . import mapping
        info: dict = {}
        shape = mp_world_to_sensor(mpr.world_m)
        hip_px = 0.5 * (mpr.landmarks_px[mapping.L_HIP] + mpr.landmarks_px[mapping.R_HIP])
        if depth_mm is not None:
            # With depth the shape fills in landmarks without a sample: posed as seen along the performer's ray.
            # (Monocular: measured neutral on the tune split, 84.0 vs 83.7 mm aligned, so left out there.)
            shape = shape @ _ray_rotation(hip_px[0], hip_px[1], intr).T
        if depth_mm is not None:
            points, from_depth = self._lift_with_depth(mpr, shape, mask, np.asarray(depth_mm), intr, info)
        else:
            points, from_depth = None, np.zeros(LANDMARK_COUNT, bool)
        depth_frame = points is not None     # the torso measured in depth: the depth-mode rules below apply
        if points is None:
            points = self._lift_monocular(mpr, shape, intr, info)
            from_depth = np.zeros(LANDMARK_COUNT, bool)
            if depth_mm is not None and LIMBS_ON_MONOCULAR:
                points, from_depth = self._limbs_on_monocular(points, mpr, mask, np.asarray(depth_mm), intr, info)
        joints = mapping.map_points(points, self.weights)
        if depth_frame and from_depth.any() and BODY_OFFSETS_MM:
            joints = depth_lift.apply_body_offsets(joints, BODY_OFFSETS_MM)
        conf = mapping.map_confidence(mpr.visibility, self.weights)
        jd = (self.weights > 0) @ from_depth.astype(float) >= (self.weights > 0).sum(1) - 0.5
        bad = ~np.isfinite(joints).all(1)
        if depth_frame and from_depth.any():
            # Honest confidence: a joint neither measured in the depth image nor clearly seen by the model is the
            # model's guess; it is not reported (NaN, confidence 0) rather than sent as if tracked.
            guessed = ~jd & (conf < UNSEEN_GUESS_CONFIDENCE) & ~bad
            if guessed.any():
                info["not_reported"] = [JOINT_NAMES[k] for k in np.nonzero(guessed)[0]]
                bad |= guessed
        if depth_frame and from_depth.any() and GUESS_BEHIND_MM is not None:
            seen_through = self._seen_through(joints, ~jd & ~bad, np.asarray(depth_mm), intr)
            if seen_through.any():
                info["seen_through"] = [JOINT_NAMES[k] for k in np.nonzero(seen_through)[0]]
                bad |= seen_through
        joints[bad] = np.nan
        conf[bad] = 0.0
        return PoseEstimate(t, bool(np.isfinite(joints).all(1).any()), joints, conf, jd & ~bad, mpr, info, points,
                            mapping.map_points(shape, self.weights))

    @staticmethod
    def _seen_through(joints, guessed, depth, intr):
        """(15,) bool: guessed joints (not measured in depth) whose pixel the depth camera sees through: every
        sample of the window there is at least GUESS_BEHIND_MM behind the joint, so a joint there would have hidden
        them (the model's 2D or depth guess is wrong)."""
        out = np.zeros(len(joints), bool)
        h, w = depth.shape
        r = GUESS_WINDOW_PX
        for k in np.nonzero(guessed)[0]:
            x, y, zj = joints[k]
            if not zj > 0:
                continue
            u, v = intr.cx + intr.fx * x / zj, intr.cy - intr.fy * y / zj
            if not (0 <= u < w and 0 <= v < h):
                continue
            ui, vi = int(round(u)), int(round(v))
            d = depth[max(vi - r, 0):vi + r + 1, max(ui - r, 0):ui + r + 1]
            d = d[d > 0]
            if len(d) >= GUESS_MIN_SAMPLES and float(d.min()) > zj + GUESS_BEHIND_MM:
                out[k] = True
        return out

    def _lift_with_depth(self, mpr, shape, mask, depth, intr, info):
        """Landmarks in sensor mm from the registered depth, where it shows that landmark's own surface;
        the others from the model's shape placed on those (translation fitted on the torso)."""
        from . import mapping
        px = mpr.landmarks_px
        h, w = depth.shape
        if mask is None or mask.shape != depth.shape:
            mask = None

        def body_samples(region):
            d = depth[region]
            keep = d > 0
            if mask is not None:
                keep &= mask[region] > 0.5
            return d[keep]
        torso_px = px[list(mapping.TORSO_LANDMARKS)]
        scale_px = max(np.linalg.norm(torso_px[0] - torso_px[1]), np.linalg.norm(torso_px[0] - torso_px[2]), 8.0)
        # The torso's surface depth: samples over the inner part of the shoulder-hip quad.
        centre = torso_px.mean(0)
        # bilinear points over the quad shoulders (0, 1) / hips (2, 3), shrunk to its inner 60%
        a, b = np.meshgrid(np.linspace(0.2, 0.8, 7), np.linspace(0.2, 0.8, 7))
        a, b = a.ravel()[:, None], b.ravel()[:, None]
        top = (1 - a) * torso_px[1] + a * torso_px[0]
        bot = (1 - a) * torso_px[3] + a * torso_px[2]
        pts = np.round((1 - b) * top + b * bot).astype(int)
        inb = (pts[:, 0] >= 0) & (pts[:, 0] < w) & (pts[:, 1] >= 0) & (pts[:, 1] < h)
        pts = pts[inb]
        vals = body_samples((pts[:, 1], pts[:, 0])).astype(float)
        if len(vals) < 5:
            info["depth"] = "no body depth on the torso"
            return None, None
        # The farthest large cluster is the torso; an arm in front of it is a nearer one.
        clusters = [c for c in _clusters(vals) if len(c) >= max(3, 0.2 * len(vals))]
        torso_surface = float(np.median(clusters[-1] if clusters else vals))
        torso_shape = shape[list(mapping.TORSO_LANDMARKS)].mean(0)
        torso_centre_z = torso_surface + TORSO_SURFACE_TO_CENTRE_MM
        expected = torso_centre_z + (shape[:, 2] - torso_shape[2])           # joint-centre depth per landmark
        expected_surface = expected - SURFACE_TO_CENTRE_MM
        r = int(np.clip(round(WINDOW_FRACTION * scale_px), 2, 10))
        z = np.full(LANDMARK_COUNT, np.nan)
        reason = {}
        front = self._occluders(px, expected_surface, r + 0.12 * scale_px, torso_px, torso_surface)
        for i in _LIFT_ORDER:
            u, v = px[i]
            # Every landmark in the image is sampled, whatever its visibility (a hand at the face has a low
            # visibility but a good 2D position); visibility stays the confidence.
            if not (0 <= u < w and 0 <= v < h) or mpr.visibility[i] < MIN_SAMPLE_VISIBILITY:
                reason[i] = "unseen"
                continue
            # Where to expect this landmark's surface: from its parent's measured depth plus the model's bone
            # (a short, accurate offset), else from the torso's depth plus the model's whole-body offset.
            parent = _LIFT_PARENT[i]
            want = expected_surface[i]
            if parent >= 0 and np.isfinite(z[parent]):
                want = z[parent] + (shape[i, 2] - shape[parent, 2]) - SURFACE_TO_CENTRE_MM[i]
            elif i in mapping.FACE and np.isfinite(z[[mapping.L_SHOULDER, mapping.R_SHOULDER]]).all():
                # The face from the shoulders' measured depth: the model's head-forward offset, capped (it
                # bows a still-settling model's head 300 mm forward: tune clip "bye", its first frames)
                sh = [mapping.L_SHOULDER, mapping.R_SHOULDER]
                ahead = np.clip(shape[i, 2] - shape[sh, 2].mean(), -FACE_REACH_MM, FACE_REACH_MM)
                want = z[sh].mean() + ahead - SURFACE_TO_CENTRE_MM[i]
            ui, vi = int(round(u)), int(round(v))
            ri = int(np.clip(round(LIMB_WINDOW_FRACTION * scale_px), 2, r)) if i in _LIMB_ENDS else r
            win = (slice(max(vi - ri, 0), vi + ri + 1), slice(max(ui - ri, 0), ui + ri + 1))
            reachable = None
            if parent >= 0 and np.isfinite(z[parent]):
                reach = REACH_FACTOR * float(np.linalg.norm(shape[i] - shape[parent])) + REACH_MARGIN_MM
                p_xyz = back_project(px[parent][None], z[parent:parent + 1], intr)[0]

                def reachable(surfaces, i=i, reach=reach, p_xyz=p_xyz):
                    c = back_project(np.repeat(px[i][None], len(surfaces), 0), surfaces + SURFACE_TO_CENTRE_MM[i],
                                     intr)
                    return np.linalg.norm(c - p_xyz, axis=1) <= reach
            samples = body_samples(win)
            surface, why = self._pick_surface(samples, want, front[i], reachable)
            if why == "reach":
                info.setdefault("by_reach", []).append(mapping.LANDMARK_NAMES[i])
                why = None
            if surface is None and i in _SEGMENT_ENDS and parent >= 0 and np.isfinite(z[parent]) and SEGMENT_SAMPLES:
                # A wrist or ankle without its own sample (thin, at a silhouette edge): the forearm's or shin's
                # surface just before it, on the segment from the parent, extrapolated to the end.
                parent_surface = z[parent] - SURFACE_TO_CENTRE_MM[parent]
                seg = px[parent][None] + _SEGMENT_T[:, None] * (px[i] - px[parent])[None]
                seg = np.round(seg).astype(int)
                inb = (seg[:, 0] >= ri) & (seg[:, 0] < w - ri) & (seg[:, 1] >= ri) & (seg[:, 1] < h - ri)
                if inb.any():
                    offs = np.arange(-ri, ri + 1)
                    yy = (seg[inb, 1][:, None, None] + offs[None, :, None]).repeat(len(offs), 2).ravel()
                    xx = (seg[inb, 0][:, None, None] + offs[None, None, :]).repeat(len(offs), 1).ravel()
                    t_mean = float(_SEGMENT_T[inb].mean())
                    seg_want = parent_surface + t_mean * (want - parent_surface)
                    seg_surface, _ = self._pick_surface(body_samples((yy, xx)), seg_want, front[i])
                    seg_surface = None if seg_surface is None or _ == "reach" else seg_surface
                    if seg_surface is not None:
                        surface = parent_surface + (seg_surface - parent_surface) / t_mean
                        why = None
                        info.setdefault("from_segment", []).append(mapping.LANDMARK_NAMES[i])
            if BONE_CHECK and i in _BONE_KIND and parent >= 0 and np.isfinite(z[parent]) and len(samples) >= 3:
                surface, why = self._keep_bone(i, parent, surface, why, samples, want, front[i], px, z,
                                               intr, info)
                child = _BONE_CHILD.get(i)
                if BONE_CHAIN and surface is not None and child is not None and 0 <= px[child, 0] < w and \
                        0 <= px[child, 1] < h and mpr.visibility[child] >= MIN_SAMPLE_VISIBILITY:
                    cu, cv = int(round(px[child, 0])), int(round(px[child, 1]))
                    surface = self._keep_chain(i, parent, child, surface, samples, front[i],
                                               body_samples((slice(max(cv - ri, 0), cv + ri + 1),
                                                             slice(max(cu - ri, 0), cu + ri + 1))), px, z, intr, info)
            if surface is None:
                reason[i] = why
                continue
            z[i] = surface + SURFACE_TO_CENTRE_MM[i]
        if OTHER_LIMB_MM is not None and info.get("by_reach"):
            for i in self._other_limbs(z, px, [mapping.LANDMARK_NAMES.index(n) for n in info["by_reach"]],
                                       r + 0.12 * scale_px):
                z[i] = np.nan
                reason[i] = "another limb's surface"
                info.setdefault("other_limb", []).append(mapping.LANDMARK_NAMES[i])
        ok = np.isfinite(z)
        if BONE_CHECK:
            self._measure_bones(z, ok, px, mpr.visibility, intr, info)
        points = np.full((LANDMARK_COUNT, 3), np.nan)
        points[ok] = back_project(px[ok], z[ok], intr)
        # The model's shape anchored on the visible torso (else on every landmark with depth).
        anchor = [i for i in mapping.TORSO_LANDMARKS if ok[i]]
        if len(anchor) < 2:
            anchor = list(np.nonzero(ok)[0])
        if not anchor:
            info["depth"] = "no landmark has depth"
            return None, None
        wts = mpr.visibility[anchor]
        t = np.average(points[anchor] - shape[anchor], axis=0, weights=np.maximum(wts, 1e-3))
        if self.limb_rays:
            # Elbows, knees, wrists, ankles: on their pixels' rays at the running bone lengths (depth_lift).
            points, ok, _ = depth_lift.place_limbs(points, ok, px, mpr.visibility, shape, intr, self._bones, info)
        fill = ~ok
        # A landmark without depth: the model's bone from its parent where the parent was placed (parents come
        # first in _LIFT_ORDER), else the model's shape on the torso.
        for i in _LIFT_ORDER:
            if ok[i] or np.isfinite(points[i]).all():
                continue
            parent = _LIFT_PARENT[i]
            if parent >= 0 and np.isfinite(points[parent]).all():
                points[i] = points[parent] + (shape[i] - shape[parent])
            else:
                points[i] = shape[i] + t
        info["fallback"] = {mapping.LANDMARK_NAMES[i]: reason.get(i, "?") for i in np.nonzero(fill)[0]}
        return points, ok

    def _limbs_on_monocular(self, points, mpr, mask, depth, intr, info):
        """A frame whose torso the depth does not show (beyond the camera's range) takes the monocular lift; a limb
        landmark whose window does show a body surface within its bone's reach of its parent there (a foot stepping
        forward into the range) takes that surface: measured, where the model's depth step for it is a guess."""
        from . import mapping
        px = mpr.landmarks_px
        h, w = depth.shape
        use_mask = mask is not None and mask.shape == depth.shape
        torso_px = px[list(mapping.TORSO_LANDMARKS)]
        scale_px = max(np.linalg.norm(torso_px[0] - torso_px[1]), np.linalg.norm(torso_px[0] - torso_px[2]), 8.0)
        r = int(np.clip(round(LIMB_WINDOW_FRACTION * scale_px), 2, 10))
        out = points.copy()
        fd = np.zeros(LANDMARK_COUNT, bool)
        for i in sorted(_LIMB_ENDS):
            u, v = px[i]
            parent = _LIFT_PARENT[i]
            if not (0 <= u < w and 0 <= v < h) or mpr.visibility[i] < MIN_SAMPLE_VISIBILITY:
                continue
            ui, vi = int(round(u)), int(round(v))
            region = (slice(max(vi - r, 0), vi + r + 1), slice(max(ui - r, 0), ui + r + 1))
            d = depth[region]
            keep = d > 0
            if use_mask:
                keep &= mask[region] > 0.5
            vals = d[keep].astype(np.float64)
            if len(vals) < MIN_CLUSTER_SAMPLES:
                continue
            reach = REACH_FACTOR * float(np.linalg.norm(points[i] - points[parent])) + REACH_MARGIN_MM
            off = SURFACE_TO_CENTRE_MM[i]
            best = None
            for c in _clusters(vals):
                if len(c) < MIN_CLUSTER_SAMPLES:
                    continue
                centre = back_project(px[i][None], np.array([float(np.median(c)) + off]), intr)[0]
                gap = float(np.linalg.norm(centre - out[parent]))
                if gap <= reach and (best is None or gap < best[0]):
                    best = (gap, centre)
            if best is not None:
                out[i] = best[1]
                fd[i] = True
        if fd.any():
            info["limbs_on_monocular"] = [mapping.LANDMARK_NAMES[i] for i in np.nonzero(fd)[0]]
        return out, fd

    @staticmethod
    def _other_limbs(z, px, candidates, reach_px):
        """The landmarks among ``candidates`` (taken by their bone's reach, far from the model's depth guess) whose
        surface is another limb's: a limb segment measured at both ends passes within ``reach_px`` of the landmark's
        pixel with its surface there within OTHER_LIMB_MM of the landmark's. Two limbs crossing in the image are at
        different depths, so that surface is the limb in front (legs crossing walking sideways, the far ankle took
        the near shin), and the model's bone from the parent is the better guess."""
        surf = z - SURFACE_TO_CENTRE_MM
        out = []
        for i in candidates:
            if not np.isfinite(z[i]):
                continue
            own = {i, _LIFT_PARENT[i]}
            for a, b in _SEGMENTS:
                if a in own or b in own or not (np.isfinite(z[a]) and np.isfinite(z[b])):
                    continue
                ab = px[b] - px[a]
                t = float(np.clip((px[i] - px[a]) @ ab / max(ab @ ab, 1e-9), 0.0, 1.0))
                if np.linalg.norm(px[i] - (px[a] + t * ab)) > reach_px:
                    continue
                if abs(surf[i] - ((1 - t) * surf[a] + t * surf[b])) <= OTHER_LIMB_MM:
                    out.append(i)
                    break
        return out

    def _bone_length(self, i: int) -> float:
        """The bone's length from its parent to landmark i (mm): the running median of the lengths measured so far
        (``depth_lift.BoneLengths``), NaN before BONE_MIN_SAMPLES of them. Not the model's own: on a track's first
        frames its depth, hence its lengths, are the least reliable."""
        return float(self._checked_bones.get([_BONE_KIND[i]])[0])

    def _keep_bone(self, i, parent, surface, why, samples, want, front_i, px, z, intr, info):
        """A limb landmark's surface (mm) that keeps its bone's length from the (measured) parent, and why not.

        The surface ``_pick_surface`` chose (nearest where the model expects it) is kept when it puts the joint
        within BONE_TOLERANCE of the bone's length; else another depth cluster of the window that does (nearest the
        model's guess); else, when the sample is the parent's own surface or one behind it (not nearer than
        BONE_HIDDEN_MARGIN_MM in front) and the bone too short for it, the joint is hidden behind what the pixel
        shows (an elbow behind the upper arm of a bone pointing away, an arm behind the back): on its pixel's ray
        at the bone's length, the far solution. Else the first choice stands (a bone too long: which end is wrong
        is not known; a child in front of its parent is the visible surface)."""
        L = self._bone_length(i)
        if not np.isfinite(L) or L <= 0:
            return surface, why
        tol = max(BONE_TOLERANCE * L, BONE_TOLERANCE_MM)
        off = SURFACE_TO_CENTRE_MM[i]
        p_xyz = back_project(px[parent][None], z[parent:parent + 1], intr)[0]
        d = depth_lift.rays(px[i][None], intr)[0]

        def length(surf):
            c = d * (np.asarray(surf, float)[..., None] + off) / d[2]
            return np.linalg.norm(c - p_xyz, axis=-1)
        if surface is not None and abs(length(surface) - L) <= tol:
            return surface, why
        vals = np.sort(samples.astype(np.float64))
        cuts = np.flatnonzero(np.diff(vals) > CLUSTER_GAP_MM) + 1
        starts, ends = np.concatenate(([0], cuts)), np.concatenate((cuts, [len(vals)]))
        medians = vals[(starts + ends - 1) // 2]
        usable = (ends - starts >= 3) & ~(np.isfinite(front_i) & (medians < front_i + 0.5 * OCCLUDER_MARGIN_MM))
        fits = usable & (np.abs(length(medians) - L) <= tol)
        name = _landmark_name(i)
        if fits.any():
            k = int(np.argmin(np.where(fits, np.abs(medians - want), np.inf)))
            info.setdefault("by_bone_length", []).append(name)
            return float(medians[k]), None
        # Hidden behind the parent's own surface: the pixel shows the parent's surface (or one behind it) while the
        # bone is too short in the image for the joint to be on it (a bone pointing away, the upper arm in front of
        # its elbow; an arm behind the back): the joint is on its ray at the bone's length, behind.
        ref = surface if surface is not None else float(medians[0])
        parent_surface = z[parent] - SURFACE_TO_CENTRE_MM[parent]
        if ref < parent_surface - BONE_HIDDEN_MARGIN_MM or length(ref) >= L - tol:
            return surface, why
        _, s_far, _ = depth_lift.solve_on_ray(p_xyz[None], d[None], np.array([L]))
        far_surface = float(s_far[0] * d[2]) - off
        if far_surface < ref:
            return surface, why
        info.setdefault("on_bone_ray", []).append(name)
        return far_surface, None

    def _keep_chain(self, i, parent, child, surface, samples, front_i, child_samples, px, z, intr, info):
        """An elbow's (knee's) surface that keeps both its bones: the upper arm from the measured shoulder and the
        forearm to the surface the wrist's own window shows. An elbow hidden behind its own hand (a forearm pointing
        at the camera) takes the hand's surface, which keeps the upper arm's length as well as the elbow's own
        surface behind it does, but not the forearm's: another cluster of the window is taken when it keeps both
        bones within BONE_TOLERANCE and the chosen one does not keep the forearm."""
        L1 = self._bone_length(i)
        L2 = self._bone_length(child)
        if not (np.isfinite(L1) and np.isfinite(L2)) or len(child_samples) < MIN_CLUSTER_SAMPLES:
            return surface
        cvals = np.sort(child_samples.astype(np.float64))
        ccl = [c for c in _clusters(cvals) if len(c) >= MIN_CLUSTER_SAMPLES]
        if not ccl:
            return surface
        child_surface = float(np.median(ccl[0]))     # the nearest surface at the child's pixel
        c_xyz = back_project(px[child][None], np.array([child_surface + SURFACE_TO_CENTRE_MM[child]]), intr)[0]
        p_xyz = back_project(px[parent][None], z[parent:parent + 1], intr)[0]
        off = SURFACE_TO_CENTRE_MM[i]

        def misfits(surf):
            e = back_project(np.repeat(px[i][None], len(surf), 0), np.asarray(surf, float) + off, intr)
            return (np.abs(np.linalg.norm(e - p_xyz, axis=1) - L1), np.abs(np.linalg.norm(e - c_xyz, axis=1) - L2))
        tol1, tol2 = max(BONE_TOLERANCE * L1, BONE_TOLERANCE_MM), max(BONE_TOLERANCE * L2, BONE_TOLERANCE_MM)
        m1, m2 = misfits([surface])
        if m2[0] <= tol2:
            return surface
        cl = [c for c in _clusters(np.sort(samples.astype(np.float64))) if len(c) >= MIN_CLUSTER_SAMPLES]
        medians = np.array([float(np.median(c)) for c in cl])
        if not len(medians):
            return surface
        if np.isfinite(front_i):
            medians = medians[medians >= front_i + 0.5 * OCCLUDER_MARGIN_MM]
            if not len(medians):
                return surface
        a, b = misfits(medians)
        both = (a <= tol1) & (b <= tol2)
        if not both.any():
            return surface
        k = int(np.argmin(np.where(both, a / tol1 + b / tol2, np.inf)))
        info.setdefault("by_bone_chain", []).append(_landmark_name(i))
        return float(medians[k])

    def _measure_bones(self, z, ok, px, visibility, intr, info):
        """The bone-length check's running lengths (``self._checked_bones``) from this frame's limbs measured in
        depth at both ends, well seen by the model, and not placed by the check itself."""
        kinds, lengths = [], []
        placed = set(info.get("on_bone_ray", ())) | set(info.get("by_bone_length", ())) | \
            set(info.get("by_bone_chain", ()))   # not measured freely
        for i, k in _BONE_KIND.items():
            p = _LIFT_PARENT[i]
            if ok[i] and ok[p] and visibility[i] >= depth_lift.GOOD_VISIBILITY and \
                    visibility[p] >= depth_lift.GOOD_VISIBILITY and _landmark_name(i) not in placed:
                a = back_project(px[[p, i]], z[[p, i]], intr)
                kinds.append(k)
                lengths.append(float(np.linalg.norm(a[1] - a[0])))
        if kinds:
            self._checked_bones.add(np.array(kinds), np.array(lengths))

    @staticmethod
    def _pick_surface(vals, want, front_i, reachable=None):
        """The depth of the surface (a cluster's median, mm) among the samples ``vals`` nearest where the model
        expects it (``want``), not a limb in front (``front_i``), within DEPTH_TOLERANCE_MM; else, with
        ``reachable`` (surface depths (k,) -> bool (k,): within the bone's reach of the measured parent), the
        nearest one the bone can reach (the model's own depth guess for a limb is the least reliable part of it);
        else (None, why)."""
        if len(vals) < 3:
            return None, "no depth"
        vals = np.sort(vals.astype(np.float64))
        cuts = np.flatnonzero(np.diff(vals) > CLUSTER_GAP_MM) + 1
        starts = np.concatenate(([0], cuts))
        ends = np.concatenate((cuts, [len(vals)]))
        medians = vals[(starts + ends - 1) // 2]
        sizes = ends - starts
        usable = ~(np.isfinite(front_i) & (medians < front_i + 0.5 * OCCLUDER_MARGIN_MM))  # not the limb in front
        usable &= sizes >= MIN_CLUSTER_SAMPLES
        if not usable.any():
            return None, "occluded"
        # nearest to where the model expects this landmark's surface; larger clusters preferred a little
        score = np.abs(medians - want) - 0.5 * np.minimum(sizes, 12)
        k = int(np.argmin(np.where(usable, score, np.inf)))
        if abs(medians[k] - want) > DEPTH_TOLERANCE_MM:
            if reachable is not None and REACH_FALLBACK:
                ok = usable & reachable(medians)
                if ok.any():
                    k = int(np.argmin(np.where(ok, np.abs(medians - want), np.inf)))
                    return float(medians[k]), "reach"
            return None, "occluded" if np.isfinite(front_i) else "off the body"
        return float(medians[k]), None

    @staticmethod
    def _occluders(px, expected_surface, reach_px, torso_px, torso_surface):
        """(33,) the nearest surface depth the model puts in front of each landmark (inf: none): a limb segment
        passing within ``reach_px`` of it that is OCCLUDER_MARGIN_MM nearer, or the torso for a limb landmark
        inside the torso's outline and well behind it."""
        from . import mapping
        sa, sb = _SEG_A, _SEG_B
        a, b = px[sa], px[sb]
        ab = b - a
        t = np.clip(((px[:, None, :] - a[None]) * ab[None]).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-9), 0, 1)
        dist = np.linalg.norm(px[:, None, :] - (a[None] + t[..., None] * ab[None]), axis=-1)
        ez = (1 - t) * expected_surface[sa][None] + t * expected_surface[sb][None]
        idx = np.arange(LANDMARK_COUNT)[:, None]
        hides = (sa[None] != idx) & (sb[None] != idx) & (dist < reach_px) & \
            (ez < expected_surface[:, None] - OCCLUDER_MARGIN_MM)
        front = np.where(hides, ez, np.inf).min(1)
        quad = torso_px[[0, 1, 3, 2]]
        e0, e1 = quad, np.roll(quad, -1, axis=0)
        cross = (e1[:, 0] - e0[:, 0])[None] * (px[:, None, 1] - e0[None, :, 1]) - \
            (e1[:, 1] - e0[:, 1])[None] * (px[:, None, 0] - e0[None, :, 0])
        inside = (cross >= 0).all(1) | (cross <= 0).all(1)
        limb = np.ones(LANDMARK_COUNT, bool)
        limb[list(mapping.FACE) + list(mapping.TORSO_LANDMARKS)] = False
        behind = inside & limb & (torso_surface < expected_surface - OCCLUDER_MARGIN_MM)
        return np.where(behind, np.minimum(front, torso_surface), front)

    def _lift_monocular(self, mpr, shape, intr, info):
        """``tracker.monocular.MonocularLifter``: the 2D landmarks' rays, the world landmarks' bone lengths held
        over time and their offsets, feet on the floor fitted from the frames so far (``self.floor``)."""
        if self._last_seen_s is None:      # nobody locked: whoever this is starts afresh
            self._monocular.reset()
        points = self._monocular.lift(mpr, shape, intr, info)
        self.floor = self._monocular.floor
        return points

    # ------------------------------------------------------------------------------------------
    def _consistent(self, est: PoseEstimate, t: float) -> bool:
        if self._last_centre is None or self._last_seen_s is None:
            return True
        from ..core.joints import TORSO
        c = est.joints_mm[TORSO]
        if not np.isfinite(c).all():
            return True
        dt = max(0.0, t - self._last_seen_s)
        return float(np.linalg.norm(c - self._last_centre)) <= self.lock_jump_mm + 3000.0 * dt

    def _run(self, model, rgb):
        """``model.process(rgb)``; after a model's first frame its start-up log is over (``_StartupLogFilter``)."""
        quiet = self._starting.pop(id(model), None)
        try:
            return model.process(rgb)
        finally:
            if quiet is not None:
                quiet.close()

    def _search_locked(self, rgb, mpr, depth_mm, intr, t) -> PoseEstimate:
        """Someone else was detected: look for the locked performer with that person masked out."""
        px = mpr.landmarks_px[np.isfinite(mpr.landmarks_px).all(1)]
        h, w = rgb.shape[:2]
        lo = np.clip(np.floor(px.min(0) - 0.1 * np.ptp(px, 0)), 0, [w - 1, h - 1]).astype(int)
        hi = np.clip(np.ceil(px.max(0) + 0.1 * np.ptp(px, 0)), 0, [w - 1, h - 1]).astype(int)
        masked = rgb.copy()
        masked[lo[1]:hi[1] + 1, lo[0]:hi[0] + 1] = 127
        if self._search is None:
            self._search = self._new_pose(True)
        mpr2, mask2 = self._result(self._run(self._search, masked), w, h)
        est = self._estimate(mpr2, mask2, depth_mm, intr, t)
        est.info["lock"] = "someone else was detected; searched with them masked out"
        if est.detected and self._consistent(est, t):
            return est
        n = JOINT_COUNT
        return PoseEstimate(t, False, np.full((n, 3), np.nan), np.zeros(n), np.zeros(n, bool), mpr,
                            {"lock": "only someone other than the locked performer is in view"})

    def _update_lock(self, est: PoseEstimate, t: float) -> None:
        from ..core.joints import TORSO
        if est.detected and np.isfinite(est.joints_mm[TORSO]).all():
            if self.user_id == 0:
                self.user_id = 1
            elif self._last_seen_s is None:
                self.user_id += 1         # a new performer after the last one was released
            self._last_centre = est.joints_mm[TORSO].copy()
            self._last_seen_s = t
        elif self._last_seen_s is not None and t - self._last_seen_s > self.lost_after_s:
            self._last_centre = self._last_seen_s = None    # released: the next one seen is locked
        est.info["user_id"] = self.user_id if est.detected else 0


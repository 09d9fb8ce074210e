"""The offline pipeline, pure: a track in sensor millimetres -> a fitted skeleton and a solved motion.

    sensor mm --filter (in sensor mm)--> joints.nite_to_blender (honours track.mirrored)
      --> floor_transform (floor at z=0, metres) --> fit_skeleton --> solve_track

Filtering happens in sensor millimetres because that is the space the filters' parameters are
documented in (One Euro cut-offs in mm and s, ADWIN ranges in mm). The Blender glue (bake, CLI,
demo, operators) calls :func:`process_track` and only turns its result into bpy data.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from . import joints
from .track import JointTrack

Progress = Callable[[str, float], None]  # (stage name, fraction of that stage done in [0, 1])

NO_FILTER = "none"


class PipelineInputError(ValueError):
    """The input cannot be processed; the message names the file (when there is one) and the cause."""


@dataclass
class ProcessedTake:
    fit: object              # skeleton_fit.SkeletonFit, armature space
    motion: object           # solve.Motion: per-frame local quaternions (wxyz) and root location
    floor_matrix: np.ndarray  # 4x4: Blender-axes metres -> armature space (floor at z=0)
    track_filtered: JointTrack  # the filtered track, still sensor millimetres
    filter_name: str = NO_FILTER
    unseen_joints: int = 0   # joint samples made unseen by sensor_range (impossible positions)

    @property
    def fps(self) -> float:
        """The take's frame rate (``timing.take_rate``: nominal when the timestamps agree with it)."""
        from .timing import take_rate
        return take_rate(self.track_filtered.time_s, self.track_filtered.meta.get("nominal_fps"))

    @property
    def time_s(self) -> np.ndarray:
        return self.track_filtered.time_s


def filter_names() -> tuple[str, ...]:
    """Every name ``process_track`` accepts: the filter registry plus 'none'."""
    from .filters import FILTERS
    names = tuple(FILTERS)
    return names if NO_FILTER in names else names + (NO_FILTER,)


def filter_descriptions() -> dict[str, str]:
    """name -> one-line description, for --help and the panel's filter menu."""
    from .filters import FILTERS
    out = {name: " ".join(spec.description.split()).rstrip(".") for name, spec in FILTERS.items()}
    out.setdefault(NO_FILTER, "No filtering: the raw measured joints")
    return out


def default_bake_filter() -> str:
    from .filters import DEFAULT_BAKE_FILTER
    return DEFAULT_BAKE_FILTER


def _note(progress: Progress | None, stage: str, fraction: float) -> None:
    if progress is not None:
        progress(stage, float(fraction))


def _floor_from_track(track: JointTrack):
    """Median floor point (Blender metres) and normal (Blender axes) over frames that report one."""
    if track.floor_point_mm is None or track.floor_normal is None:
        return None, None
    ok = np.isfinite(track.floor_point_mm).all(axis=1) & np.isfinite(track.floor_normal).all(axis=1)
    if not ok.any():
        return None, None
    point = joints.nite_to_blender(np.median(track.floor_point_mm[ok], axis=0), track.mirrored)
    normal = joints.nite_direction_to_blender(np.median(track.floor_normal[ok], axis=0), track.mirrored)
    norm = np.linalg.norm(normal)
    if not np.isfinite(norm) or norm < 1e-9:
        return None, None
    return point, normal / norm


def apply_matrix(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """4x4 rigid transform of (..., 3) points; NaNs stay NaN."""
    return points @ matrix[:3, :3].T + matrix[:3, 3]


def _track_rate(track: JointTrack) -> float | None:
    """The take's frame rate for the solver's length channels (``timing.take_rate``), None when it
    cannot be told (fewer than two frames)."""
    from .timing import take_rate
    try:
        rate = float(take_rate(track.time_s, track.meta.get("nominal_fps")))
    except (ValueError, ZeroDivisionError, IndexError):
        return None
    return rate if np.isfinite(rate) and rate > 0 else None


def process_track(track: JointTrack, filter_name: str | None = None, limits: bool | str = True,
                  progress: Progress | None = None, filter_params: dict | None = None,
                  stretch: bool = True) -> ProcessedTake:
    """Filter, map to Blender axes, put on the floor, fit the skeleton and solve every frame.

    ``stretch``: the solver's length channels (``solve.STRETCH_BOUNDS``); False = rigid bones.

    ``limits``: "anatomical" (the default, also True), "thesis" or "off" (also False), see
    ``limits.make_limits``. Joints a sensor cannot produce are made unseen first
    (``sensor_range``); their count goes to ``progress.message`` when the progress has one."""
    from .filters import filter_track
    from .limits import LIMIT_PRESETS
    from .sensor_range import describe, mask_out_of_range
    from .skeleton_fit import fit_skeleton
    from .solve import PoseSolver, floor_transform

    if len(track) == 0:
        raise PipelineInputError(f"{track.source or 'track'}: no frames to process")
    if isinstance(limits, str) and limits not in LIMIT_PRESETS:
        raise PipelineInputError(f"unknown limits {limits!r}; choose one of {', '.join(LIMIT_PRESETS)}")
    positions, confidence, bad = mask_out_of_range(track.positions_mm, track.confidence)
    if bad.any():
        track = track.with_positions(positions, confidence)
    earlier = track.meta.get("impossible_joints")     # NaN / beyond 100 m, made unseen by Take.to_track
    if isinstance(earlier, np.ndarray) and earlier.shape == bad.shape:
        bad = bad | earlier
    unseen = int(bad.sum())
    if unseen:
        message = getattr(progress, "message", None)
        if message is not None:
            message(describe(unseen, int(bad.any(axis=-1).sum())))
    if not track.valid.any():
        why = " (every joint is at or behind the sensor, beyond 8 m or NaN)" if unseen else ""
        raise PipelineInputError(f"{track.source or 'track'}: no joint was ever tracked{why}")
    name = default_bake_filter() if filter_name is None else filter_name
    if name not in filter_names():
        raise PipelineInputError(f"unknown filter {name!r}; choose one of {', '.join(filter_names())}")

    _note(progress, "filter", 0.0)
    if name == NO_FILTER:
        filtered = track
    else:
        filtered = filter_track(track, name, **(filter_params or {}))
    _note(progress, "filter", 1.0)

    positions_m = joints.nite_to_blender(filtered.positions_mm, track.mirrored)
    valid = filtered.valid
    floor_point, floor_normal = _floor_from_track(track)
    _note(progress, "floor", 0.0)
    floor = np.asarray(floor_transform(positions_m, valid, floor_point_m=floor_point,
                                       floor_normal=floor_normal), dtype=np.float64)
    on_floor = apply_matrix(floor, positions_m)
    _note(progress, "floor", 1.0)

    _note(progress, "fit", 0.0)
    try:
        fit = fit_skeleton(on_floor, valid, floor_height=0.0)  # floor_transform put the floor at z=0
    except ValueError as exc:  # too little of the body was seen to fit bone lengths
        where = track.source or "track"
        after = "" if name == NO_FILTER else f" after the {name!r} filter"
        raise PipelineInputError(f"{where}: cannot fit the skeleton{after}: {exc}") from exc
    from .solve import fit_clavicle_pivots
    fit = fit_clavicle_pivots(fit, on_floor, valid)
    _note(progress, "fit", 1.0)

    _note(progress, "solve", 0.0)
    solver = PoseSolver(fit, limits=limits, stretch=stretch)
    motion = hold_first_pose(solver.solve_track(on_floor, valid, rate_hz=_track_rate(filtered)))
    _note(progress, "solve", 1.0)
    return ProcessedTake(fit=fit, motion=motion, floor_matrix=floor, track_filtered=filtered,
                         filter_name=name, unseen_joints=unseen)


def hold_first_pose(motion):
    """Offline only: a bone not yet measured at the start of a take takes its first measured pose
    instead of the rest (T-) pose the live solver must hold, so a baked take does not open with a
    flash of T-pose arms. In place; returns ``motion``."""
    solved = np.asarray(motion.solved, bool)
    first = np.where(solved.any(axis=0), solved.argmax(axis=0), 0)
    for b in np.flatnonzero(first > 0):
        motion.local_quats[:first[b], b] = motion.local_quats[first[b], b]
    root = joints.BONE_INDEX[joints.ROOT_BONE]
    if first[root] > 0:
        motion.root_location[:first[root]] = motion.root_location[first[root]]
    return motion


def sniff_take(path: Path) -> bool:
    """True when the file starts with the take format's magic bytes."""
    from .take import MAGIC
    with open(path, "rb") as fh:
        return fh.read(len(MAGIC)) == MAGIC


def load_input(path, user_id: int | None = None) -> JointTrack:
    """A take file (recognised by its magic bytes) or anything ``importers.load_any`` reads, as one
    performer's track. Errors name the file and what was wrong with it."""
    from . import importers, take

    p = Path(path)
    if not p.exists():
        raise PipelineInputError(f"{p}: no such file")
    if not p.is_file():
        raise PipelineInputError(f"{p}: not a file")
    if not os.access(p, os.R_OK):
        raise PipelineInputError(f"{p}: not readable")
    try:
        loaded = take.read_take(p) if sniff_take(p) else importers.load_any(p)
    except (take.TakeFormatError, importers.ImportFormatError) as exc:
        message = str(exc)
        raise PipelineInputError(message if str(p) in message or p.name in message
                                 else f"{p}: {message}") from exc
    except UnicodeDecodeError as exc:
        raise PipelineInputError(f"{p}: not a take or a text format we import "
                                 f"(undecodable byte at offset {exc.start})") from exc
    try:
        track = loaded.to_track(user_id=user_id) if hasattr(loaded, "to_track") else loaded
        from .timing import check_times
        check_times(track.time_s, track.frame_index)   # gaps, backwards, repeats: before any allocation
    except (KeyError, ValueError) as exc:
        raise PipelineInputError(f"{p}: {exc}") from exc
    if len(track) == 0:
        raise PipelineInputError(f"{p}: contains no skeleton frames"
                                 + ("" if user_id is None else f" for user {user_id}"))
    if not track.source:
        track.source = str(p)
    return track


@dataclass
class LivePose:
    local_quats: np.ndarray   # (B, 4) wxyz, straight into pose_bone.rotation_quaternion
    root_location: np.ndarray  # (3,) into the PELVIS pose bone's location
    positions_m: np.ndarray   # (15, 3) the filtered joints in armature space (for the overlay)
    valid: np.ndarray         # (15,) bool


# Live calibration (LivePipeline): frames are candidates once at least ``min_joints`` joints are
# seen; a candidate is *still* when its joints moved less than CALIBRATION_STILL_M_S on average
# since the previous frame (a standing performer's Kinect joints wander 2-5 cm/s; walking is
# 1 m/s and more). ``calibration_frames`` still and complete frames calibrate at once; a performer
# who never stands still is calibrated CALIBRATION_TIMEOUT_S after the first candidate from every
# candidate seen (bone lengths do not need stillness, only more frames), so never later than 3 s;
# sooner when MOVING_CALIBRATION_FACTOR times as many complete frames have been seen.
CALIBRATION_STILL_M_S = 0.25
CALIBRATION_TIMEOUT_S = 2.5
MIN_CALIBRATION_FRAMES = 10
# Complete frames of a moving performer are as good for bone lengths, only noisier: this many
# times ``calibration_frames`` of them calibrate without waiting for the timeout.
MOVING_CALIBRATION_FACTOR = 1.5
MAX_CALIBRATION_BUFFER = 300


class LivePipeline:
    """The same stages as :func:`process_track`, one frame at a time, for the live preview.

    The skeleton cannot be fitted from one frame, so frames are collected first (see
    ``CALIBRATION_STILL_M_S``): ``calibration_frames`` still frames with every joint seen, or,
    ``CALIBRATION_TIMEOUT_S`` after the performer came into view, whatever was seen (complete frames
    when there are enough); then the floor and the skeleton are fitted on them and every later
    frame is solved as it arrives. :attr:`calibration_status` says what it is waiting for. Pass
    ``fit`` (and ``floor_matrix``) to skip calibration, e.g. to drive an armature already built from
    an earlier take of the same performer.
    """

    def __init__(self, filter_name: str | None = None, limits: bool | str = True, mirrored: bool = False,
                 calibration_frames: int = 30, min_joints: int = 13, fit=None,
                 floor_matrix: np.ndarray | None = None, filter_params: dict | None = None):
        from .filters import make_filter
        from .filters import DEFAULT_LIVE_FILTER

        name = DEFAULT_LIVE_FILTER if filter_name is None else filter_name
        if name not in filter_names():
            raise PipelineInputError(f"unknown filter {name!r}; choose one of {', '.join(filter_names())}")
        self.filter_name = name
        self.filter = None if name == NO_FILTER else make_filter(name, **(filter_params or {}))
        if self.filter is not None and not getattr(self.filter, "causal", True):
            raise PipelineInputError(f"filter {name!r} is offline (zero-phase) and cannot run live")
        self.limits = limits
        self.mirrored = mirrored
        self.calibration_frames = calibration_frames
        self.min_joints = min_joints
        self.floor_point_m = None
        self.floor_normal = None
        # Candidate frames: (time, positions (15, 3) Blender metres, valid (15,), still, complete).
        self._calibration: list[tuple] = []
        self._previous: tuple | None = None     # (time, positions, valid) of the last frame
        self._last_seen = 0
        self._last_missing: tuple = ()
        self._fit_error = ""
        self.unseen_joints = 0                  # joint samples sensor_range made unseen so far
        self.fit = None
        self.floor_matrix = None
        self.solver = None
        if fit is not None:
            self._use_fit(fit, np.eye(4) if floor_matrix is None else np.asarray(floor_matrix, float))

    @property
    def calibrated(self) -> bool:
        return self.solver is not None

    def _still_complete(self) -> int:
        return sum(1 for c in self._calibration if c[3] and c[4])

    def _waited_s(self) -> float:
        return self._calibration[-1][0] - self._calibration[0][0] if self._calibration else 0.0

    @property
    def calibration_progress(self) -> float:
        if self.calibrated:
            return 1.0
        still = max(self._still_complete() / self.calibration_frames,
                    sum(1 for c in self._calibration if c[4]) / (MOVING_CALIBRATION_FACTOR * self.calibration_frames))
        waited = self._waited_s() / CALIBRATION_TIMEOUT_S if len(self._calibration) >= MIN_CALIBRATION_FRAMES else 0.0
        return float(min(max(still, waited), 0.99))

    @property
    def calibration_status(self) -> str:
        """One line for the panel: "calibrated", or "waiting for: ..." what calibration needs."""
        if self.calibrated:
            return "calibrated"
        if self._fit_error:
            return f"waiting for: {self._fit_error}"
        if not self._calibration:
            missing = ", ".join(self._last_missing[:4]) + (" ..." if len(self._last_missing) > 4 else "")
            return (f"waiting for: the performer in view ({self._last_seen} of {J_COUNT} joints seen"
                    + (f"; not seen: {missing})" if self._last_seen else ")"))
        left = max(CALIBRATION_TIMEOUT_S - self._waited_s(), 0.0)
        last = self._calibration[-1]
        if not last[4]:
            missing = ", ".join(self._last_missing[:4])
            return f"waiting for: the whole body in view (not seen: {missing}), or {left:.1f} s"
        return (f"waiting for: the performer to hold still ({self._still_complete()} of "
                f"{self.calibration_frames} still frames), or {left:.1f} s")

    def set_floor(self, point_mm, normal) -> None:
        """The stream's floor plane (sensor mm / axes), used when calibrating; NaNs ignored."""
        point = np.asarray(point_mm, float)
        normal = np.asarray(normal, float)
        if np.isfinite(point).all() and np.isfinite(normal).all() and np.linalg.norm(normal) > 1e-9:
            self.floor_point_m = joints.nite_to_blender(point, self.mirrored)
            n = joints.nite_direction_to_blender(normal, self.mirrored)
            self.floor_normal = n / np.linalg.norm(n)

    def _use_fit(self, fit, floor_matrix) -> None:
        from .solve import PoseSolver
        self.fit = fit
        self.floor_matrix = floor_matrix
        self.solver = PoseSolver(fit, limits=self.limits)

    def _observe(self, t_s: float, blender_m: np.ndarray, valid: np.ndarray) -> None:
        """Keep the frame as a calibration candidate, with its stillness and completeness."""
        self._last_seen = int(valid.sum())
        self._last_missing = tuple(joints.JOINTS[j] for j in np.flatnonzero(~valid))
        still = False
        prev = self._previous
        if prev is not None and t_s > prev[0]:
            both = valid & prev[2]
            if both.sum() >= self.min_joints:
                speed = np.linalg.norm(blender_m[both] - prev[1][both], axis=-1).mean() / (t_s - prev[0])
                still = bool(speed < CALIBRATION_STILL_M_S)
        self._previous = (t_s, blender_m, valid)
        if self._last_seen < self.min_joints:
            return
        self._calibration.append((t_s, blender_m, valid, still, bool(valid.all())))
        if len(self._calibration) > MAX_CALIBRATION_BUFFER:
            del self._calibration[0]

    def _chosen(self):
        """The frames to calibrate on now, or None to keep waiting."""
        still = [c for c in self._calibration if c[3] and c[4]]
        if len(still) >= self.calibration_frames:
            return still
        complete = [c for c in self._calibration if c[4]]
        if len(complete) >= MOVING_CALIBRATION_FACTOR * self.calibration_frames:
            return complete
        if len(self._calibration) >= MIN_CALIBRATION_FRAMES and self._waited_s() >= CALIBRATION_TIMEOUT_S:
            complete = [c for c in self._calibration if c[4]]
            return complete if len(complete) >= MIN_CALIBRATION_FRAMES else list(self._calibration)
        return None

    def _calibrate(self, frames) -> bool:
        from .skeleton_fit import fit_skeleton
        from .solve import floor_transform
        positions = np.stack([c[1] for c in frames])
        valid = np.stack([c[2] for c in frames])
        floor = np.asarray(floor_transform(positions, valid, floor_point_m=self.floor_point_m,
                                           floor_normal=self.floor_normal), float)
        on_floor = apply_matrix(floor, positions)
        try:
            fit = fit_skeleton(on_floor, valid, floor_height=0.0)
        except ValueError as exc:     # a bone never seen in these frames: keep waiting
            self._fit_error = str(exc).split(": ", 1)[-1]
            return False
        self._fit_error = ""
        from .solve import fit_clavicle_pivots
        self._use_fit(fit_clavicle_pivots(fit, on_floor, valid), floor)
        # The thesis's table is measured from this subject's resting angles, as solve_track does
        # offline (the anatomical limits need nothing: their zero is the fitted skeleton's).
        self.solver.calibrate_from(on_floor, valid)
        self._calibration.clear()
        return True

    def push(self, t_s: float, positions_mm, confidence) -> LivePose | None:
        """One frame in; its pose out, or None while calibrating."""
        from .sensor_range import mask_out_of_range
        p, c, bad = mask_out_of_range(positions_mm, confidence)
        self.unseen_joints += int(bad.sum())
        if self.filter is not None:
            p = self.filter.update(float(t_s), p, c)
        with np.errstate(invalid="ignore"):
            valid = (c > 0) & np.isfinite(p).all(axis=-1)
        blender_m = joints.nite_to_blender(p, self.mirrored)
        if not self.calibrated:
            self._observe(float(t_s), blender_m, valid)
            frames = self._chosen()
            if frames is None or not self._calibrate(frames):
                return None
        on_floor = apply_matrix(self.floor_matrix, blender_m)
        quats, root = self.solver.solve_frame(on_floor, valid)
        return LivePose(np.asarray(quats), np.asarray(root), on_floor, valid)


J_COUNT = joints.JOINT_COUNT


@dataclass
class RetargetedMotion:
    bone_names: tuple
    local_quats: np.ndarray    # (F, B, 4) wxyz for the target armature's pose bones
    root_location: np.ndarray  # (F, 3) the target PELVIS pose-bone location
    scale: float               # target pelvis height / performer pelvis height
    # (F, B) the solver's length channels (Motion.stretch) in the target's proportions, or None
    stretch: np.ndarray | None = None


_TRUNK_BONES = tuple(joints.BONE_INDEX[n] for n in ("PELVIS", "TORSO", "NECK"))
_LEAF_BONES = frozenset(i for i, b in enumerate(joints.BONES) if b.tail == joints.LEAF)


def retarget_motion(fit, motion, target_rest_heads, target_rest_frames) -> RetargetedMotion:
    """The solved motion for another armature with the same bone tree but its own rest pose (a
    character rigged in an A-pose, say): every bone takes the captured bone's armature-space
    orientation, so limbs point where the performer's did whatever the character's rest angles;
    the root travels scaled by the ratio of pelvis heights, so feet stay on the floor.

    Blender poses a bone as G_b = G_parent R_parent^T R_b L_b (R rest frames, L the pose-bone
    rotation), so the target's L_b = R'_b^T R'_parent G'_parent^T G'_b.

    Which G' each bone takes depends on what its rest pose means. Limbs and clavicles take the
    captured orientation (G'_b = G_b): an A-pose arm must end up where the performer's arm is, not
    45 degrees below it. The trunk (PELVIS, TORSO, NECK) takes the captured *change* from the rest
    pose (G'_b = D_b R'_b): both rest poses mean "standing upright", and a character's own spine
    curvature and head carriage are part of its design, which matching directions would straighten
    (the character leaned back by however far its embedded spine tilted). Leaf bones (HEAD, hands,
    feet) have no measured tail: they keep the character's own rest relation to their parent.

    The length channels (``Motion.stretch``) go along as the same fraction of each parent's length
    in the target's rest pose; a target whose bone is connected ignores them (bake.length_locations).
    """
    from .rotations import matrix_to_quat, make_sign_continuous
    from .solve import forward_kinematics

    _, delta, heads = forward_kinematics(fit, motion.local_quats, motion.root_location, return_world=True)
    target_frames = np.asarray(target_rest_frames, float)
    target_heads = np.asarray(target_rest_heads, float)
    posed = delta @ np.asarray(fit.rest_frames)[None]             # (F, B, 3, 3): G_b, the captured frames
    for b in _TRUNK_BONES:
        posed[:, b] = delta[:, b] @ target_frames[b]
    local = np.empty_like(posed)
    for b, parent in enumerate(fit.parents):
        if b in _LEAF_BONES:
            local[:, b] = np.eye(3)
            posed[:, b] = posed[:, parent] @ target_frames[parent].T @ target_frames[b]
        elif parent < 0:
            local[:, b] = target_frames[b].T @ posed[:, b]
        else:
            to_parent = target_frames[b].T @ target_frames[parent]
            local[:, b] = to_parent @ np.swapaxes(posed[:, parent], -1, -2) @ posed[:, b]
    quats = make_sign_continuous(matrix_to_quat(local))
    root = joints.BONE_INDEX[joints.ROOT_BONE]
    performer_height = float(fit.rest_heads[root][2])
    scale = float(target_heads[root][2]) / performer_height if performer_height > 1e-6 else 1.0
    travel = (heads[:, root] - fit.rest_heads[root]) * scale
    root_location = travel @ target_frames[root]                  # R'^T d, row-vector form
    stretch = getattr(motion, "stretch", None)
    if stretch is not None:
        stretch = np.array(stretch, dtype=np.float64)
        for b, parent in enumerate(fit.parents):
            if parent >= 0 and stretch[:, b].any():
                own = float(np.linalg.norm(fit.rest_heads[b] - fit.rest_heads[parent]))
                theirs = float(np.linalg.norm(target_heads[b] - target_heads[parent]))
                stretch[:, b] *= theirs / own if own > 1e-9 else 0.0
    return RetargetedMotion(tuple(fit.bone_names), quats, root_location, scale, stretch)

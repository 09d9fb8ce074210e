"""Skeleton files in, takes out: the project's skeleton CSV (both ways) and the real Kinect
recordings of ``../shared/data/kinect`` (MSRC-12, UTKinect-Action3D, KinectFaker, Kinect v2 JSON).

Every importer yields a ``Take`` in NiTE's sensor convention (millimetres, X to the camera's
right, Y up, Z away from the camera; an unmirrored performer facing the camera has the left
shoulder at larger X than the right). Bad input raises ``ImportFormatError`` naming the file, the
line (or JSON element) and field, and what was expected. No bpy.

Axes of the Kinect SDKs (v1 skeleton space and v2 camera space are the same frame): metres,
right-handed, X grows to the *sensor's left*, Y up, Z out of the sensor toward the scene. So the
SDK's X is NiTE's -X and Y, Z agree: ``nite_mm = (-x, y, z) * 1000``. Checked on every real file
in the tests: the performer faces the camera there (each foot point is nearer the camera than its
ankle) and the SDK-labelled left shoulder has the smaller SDK X, so after the flip it has the
larger X, as NiTE would report it. Negating one axis is a reflection, so a rotation R becomes
M R M with M = diag(-1, 1, 1): a quaternion (x, y, z, w) becomes (x, -y, -z, w).

Joint map, Kinect's 20 (v1) / 25 (v2) onto NiTE's 15:
  NECK  <- SHOULDER_CENTER (v1) / SPINE_SHOULDER (v2): NiTE's neck sits on the shoulder line, as
           these do; v2's own "Neck" is higher, at the base of the skull.
  TORSO <- SPINE (v1) / SPINE_MID (v2): the SDKs' one mid-trunk joint (v1's SPINE sits lower,
           just above the hips, than NiTE's torso; bone lengths are fitted per take downstream).
  HAND  <- HAND (not WRIST): NiTE's hand point is the centre of the hand blob, like the SDK's HAND;
           WRIST would shorten the forearm by the palm's length (about 8 cm).
  FOOT  <- ANKLE (not FOOT): NiTE's foot joint is at the bottom of the shin, so KNEE->FOOT is the
           shin as in NiTE; the SDK's FOOT point lies forward on the instep.
  HIP_CENTER, WRISTs, the SDK FOOT points, v2 NECK/HAND_TIP/THUMB are not used.
"""
from __future__ import annotations

import csv
import io
import json
import math
import re
from pathlib import Path

import numpy as np

from .atomic import atomic_open
from .joints import JOINT_COUNT, JOINT_INDEX, JOINTS
from .take import (MAGIC, SKELETON_NONE, SKELETON_TRACKED, SkeletonFrame, Take, TakeFormatError,
                   TakeHeader, UserSkeleton, read_take, utc_now)
from .track import JointTrack

CSV_HEADER = "frame,time_s,user,joint,x_mm,y_mm,z_mm,confidence"
CSV_FIELDS = tuple(CSV_HEADER.split(","))

# Kinect SDK v1 skeleton order (MSRC-12's skel_model.m, UTKinect, KinectFaker).
SDK20 = ("HIP_CENTER", "SPINE", "SHOULDER_CENTER", "HEAD", "SHOULDER_LEFT", "ELBOW_LEFT", "WRIST_LEFT",
         "HAND_LEFT", "SHOULDER_RIGHT", "ELBOW_RIGHT", "WRIST_RIGHT", "HAND_RIGHT", "HIP_LEFT", "KNEE_LEFT",
         "ANKLE_LEFT", "FOOT_LEFT", "HIP_RIGHT", "KNEE_RIGHT", "ANKLE_RIGHT", "FOOT_RIGHT")
# Kinect v2 JointType order.
V2_25 = ("SpineBase", "SpineMid", "Neck", "Head", "ShoulderLeft", "ElbowLeft", "WristLeft", "HandLeft",
         "ShoulderRight", "ElbowRight", "WristRight", "HandRight", "HipLeft", "KneeLeft", "AnkleLeft", "FootLeft",
         "HipRight", "KneeRight", "AnkleRight", "FootRight", "SpineShoulder", "HandTipLeft", "ThumbLeft",
         "HandTipRight", "ThumbRight")

_FROM_SDK20 = {"HEAD": "HEAD", "NECK": "SHOULDER_CENTER", "LEFT_SHOULDER": "SHOULDER_LEFT",
               "RIGHT_SHOULDER": "SHOULDER_RIGHT", "LEFT_ELBOW": "ELBOW_LEFT", "RIGHT_ELBOW": "ELBOW_RIGHT",
               "LEFT_HAND": "HAND_LEFT", "RIGHT_HAND": "HAND_RIGHT", "TORSO": "SPINE", "LEFT_HIP": "HIP_LEFT",
               "RIGHT_HIP": "HIP_RIGHT", "LEFT_KNEE": "KNEE_LEFT", "RIGHT_KNEE": "KNEE_RIGHT",
               "LEFT_FOOT": "ANKLE_LEFT", "RIGHT_FOOT": "ANKLE_RIGHT"}
_FROM_V2 = {"HEAD": "Head", "NECK": "SpineShoulder", "LEFT_SHOULDER": "ShoulderLeft",
            "RIGHT_SHOULDER": "ShoulderRight", "LEFT_ELBOW": "ElbowLeft", "RIGHT_ELBOW": "ElbowRight",
            "LEFT_HAND": "HandLeft", "RIGHT_HAND": "HandRight", "TORSO": "SpineMid", "LEFT_HIP": "HipLeft",
            "RIGHT_HIP": "HipRight", "LEFT_KNEE": "KneeLeft", "RIGHT_KNEE": "KneeRight",
            "LEFT_FOOT": "AnkleLeft", "RIGHT_FOOT": "AnkleRight"}
SDK20_TO_NITE = np.array([SDK20.index(_FROM_SDK20[j]) for j in JOINTS])
V2_TO_NITE = np.array([V2_25.index(_FROM_V2[j]) for j in JOINTS])

# What the Kinect v2 orientation of a joint means (measured on the kinectron recording: the Y axis
# of joint J's quaternion runs along the bone from J's parent to J, median cosine 1.00).
V2_ORIENTATION_CONVENTION = "kinect_v2: per joint, Y axis along the bone from the parent joint to this joint"

KINECT_FPS = 30.0

# A joint position means a point a depth camera saw: no sensor of this class sees 100 m away. A
# coordinate beyond this is not a measurement (and would overflow the float32 a take stores).
MAX_POSITION_MM = 100_000.0


class ImportFormatError(ValueError):
    """A skeleton file is not what its format says: ``str()`` names the file, the line (or JSON
    element) and field, and what was expected."""

    def __init__(self, path, reason: str, line: int | None = None, field: str | None = None):
        self.path = str(path)
        self.line = line
        self.field = field
        self.reason = reason
        where = self.path
        if line is not None:
            where += f": line {line}"
        if field is not None:
            where += f", field {field}" if line is not None else f": field {field}"
        self.message = f"{where}: {reason}"
        super().__init__(self.message)


def sdk_to_nite_mm(points_m: np.ndarray) -> np.ndarray:
    """Kinect SDK camera/skeleton space (metres, X to the sensor's left) -> NiTE millimetres."""
    p = np.asarray(points_m, dtype=np.float64) * 1000.0
    p[..., 0] = -p[..., 0]
    return p


def sdk_quat_to_nite(quats: np.ndarray) -> np.ndarray:
    """Orientation quaternions (x, y, z, w) from Kinect SDK axes to NiTE axes (the X flip)."""
    q = np.array(quats, dtype=np.float64)
    q[..., 1:3] = -q[..., 1:3]
    return q


# ----------------------------------------------------------------------------------------------
# Text helpers

def _read_text(path) -> str:
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as exc:
        raise ImportFormatError(path, f"cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ImportFormatError(path, f"expected UTF-8 text, got byte 0x{raw[exc.start]:02x} at byte offset "
                                      f"{exc.start}") from None
    return text


_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")


def _numeric_table(path, columns: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Whitespace-separated numbers, ``columns`` per line; blank lines ignored.
    Returns (values (N, columns) float64, 1-based line numbers (N,))."""
    rows, lines = [], []
    for number, line in enumerate(_read_text(path).splitlines(), 1):
        tokens = line.split()
        if not tokens:
            continue
        if len(tokens) != columns:
            raise ImportFormatError(path, f"expected {columns} numbers per line ({what}), got {len(tokens)}", number)
        try:
            values = np.array(tokens, dtype=np.float64)
        except ValueError:
            bad = next((i for i, t in enumerate(tokens) if not _NUMBER.match(t)), 0)
            raise ImportFormatError(path, f"expected a number, got {tokens[bad]!r}", number, f"{bad + 1}") from None
        if not np.isfinite(values).all():
            bad = int(np.argmin(np.isfinite(values)))
            raise ImportFormatError(path, f"expected a finite number, got {tokens[bad]!r}", number, f"{bad + 1}")
        rows.append(values)
        lines.append(number)
    if not rows:
        raise ImportFormatError(path, f"no data: expected lines of {columns} numbers ({what})")
    return np.stack(rows), np.array(lines)


def _check_metres(path, joints_m: np.ndarray, lines, first_field: int, per_joint: int) -> None:
    """Kinect SDK coordinates (metres) within what a depth camera sees, else an error naming the
    line and the column."""
    far = np.abs(joints_m) > MAX_POSITION_MM / 1000.0
    if far.any():
        row, joint, axis = (int(v[0]) for v in np.nonzero(far))
        raise ImportFormatError(path, f"expected a coordinate within +-{MAX_POSITION_MM / 1000:g} m, got "
                                      f"{joints_m[row, joint, axis]:g}", int(lines[row]),
                                f"{first_field + joint * per_joint + axis}")


def _frames_from_arrays(ts_us, frame_index, positions_mm, confidence, present, user_id=1,
                        orientations=None, orientation_confidence=None) -> list[SkeletonFrame]:
    """One user per frame where ``present``; frames without the user keep their place in time."""
    pos = positions_mm.astype(np.float32)
    conf = confidence.astype(np.float32)
    frames = []
    for i in range(len(ts_us)):
        users = []
        if present[i]:
            users.append(UserSkeleton(user_id, SKELETON_TRACKED, pos[i], conf[i],
                                      None if orientations is None else orientations[i].astype(np.float32),
                                      None if orientation_confidence is None
                                      else orientation_confidence[i].astype(np.float32)))
        frames.append(SkeletonFrame(int(ts_us[i]), int(frame_index[i]), users))
    return frames


def _header(path, fmt: str, fps: float, **extra) -> TakeHeader:
    return TakeHeader(source=str(path), mirrored=False, nominal_fps=float(fps), created_utc=utc_now(),
                      extra={"format": fmt, "axes": "nite", **extra})


# ----------------------------------------------------------------------------------------------
# The project's skeleton CSV

def load_skeleton_csv(path) -> Take:
    """Read ``frame,time_s,user,joint,x_mm,y_mm,z_mm,confidence`` (one row per joint per frame,
    NiTE coordinates). Rows of one frame are together, frames in increasing order, the same time_s
    on every row of a frame. A joint with confidence > 0 needs finite coordinates; with confidence
    0 they may be empty or nan. Joints a user lacks in a frame read as unseen."""
    text = _read_text(path)
    reader = csv.reader(io.StringIO(text))
    try:
        first = next(reader)
    except StopIteration:
        raise ImportFormatError(path, f"empty file: expected the header {CSV_HEADER!r}", 1) from None
    if tuple(c.strip() for c in first) != CSV_FIELDS:
        raise ImportFormatError(path, _csv_header_problem(first), 1)
    frames = _csv_frames_fast(text)
    if frames is None:   # something is off: the row-by-row reader finds and names it
        frames = _csv_frames_checked(path, reader)
    if not frames:
        raise ImportFormatError(path, "no rows after the header: expected one row per joint per frame")
    times = np.array([f.timestamp_us for f in frames], float) * 1e-6
    fps = 1.0 / float(np.median(np.diff(times))) if len(times) > 1 else KINECT_FPS
    return Take(_header(path, "skeleton_csv", fps), frames)


def _csv_header_problem(fields) -> str:
    got = [c.strip() for c in fields]
    missing = [f for f in CSV_FIELDS if f not in got]
    extra = [f for f in got if f not in CSV_FIELDS]
    parts = []
    if missing:
        parts.append(f"missing column{'s' if len(missing) > 1 else ''} {', '.join(missing)}")
    if extra:
        parts.append(f"unknown column{'s' if len(extra) > 1 else ''} {', '.join(repr(e) for e in extra)}")
    if not parts:
        parts.append("columns out of order")
    return f"skeleton CSV header: {'; '.join(parts)} (expected the header {CSV_HEADER!r})"


def _looks_like_csv_header(line: str) -> bool:
    names = [c.strip() for c in line.split(",")]
    return len(names) >= 2 and sum(n in CSV_FIELDS for n in names) >= 3


def _csv_frames_fast(text: str) -> list[SkeletonFrame] | None:
    """The skeleton CSV's frames parsed column-wise with numpy, or None when any rule of
    ``load_skeleton_csv`` might be broken (then the checked reader decides, and says where)."""
    if '"' in text:
        return None
    lines = [ln for ln in text.splitlines()[1:] if ln]
    if not lines or any(ln.count(",") != 7 for ln in lines):
        return None
    # One split of the whole body, columns by list slicing, numbers by map(float): the C loops.
    cells = ",".join(lines).split(",")
    n = len(lines)
    try:
        frame = np.fromiter(map(int, cells[0::8]), np.int64, n)
        t = np.fromiter(map(float, cells[1::8]), np.float64, n)
        user = np.fromiter(map(int, cells[2::8]), np.int64, n)
        xyz_text = [cells[k::8] for k in (4, 5, 6)]
        xyz = np.stack([np.fromiter(map(float, [c or "nan" for c in col]), np.float64, n) for col in xyz_text], 1)
        conf = np.fromiter(map(float, cells[7::8]), np.float64, n)
    except (ValueError, OverflowError):
        return None
    index = JOINT_INDEX.get
    joint = np.fromiter((index(name, -1) for name in cells[3::8]), np.int64, n)
    if ((joint < 0).any() or (frame < 0).any() or (user < -32768).any() or (user > 32767).any()
            or not np.isfinite(t).all() or not np.isfinite(conf).all() or (conf < 0).any() or (conf > 1).any()):
        return None
    with np.errstate(invalid="ignore"):
        if (np.abs(xyz) > MAX_POSITION_MM).any():
            return None
    unseen = ~np.isfinite(xyz)
    if unseen.any():
        r, c = np.nonzero(unseen)
        if any(xyz_text[c[k]][r[k]].strip().lower() not in ("", "nan") for k in range(len(r))):
            return None
    step = np.diff(frame)
    if (step < 0).any():
        return None
    starts = np.concatenate([[0], np.nonzero(step)[0] + 1])
    group_of_row = np.cumsum(np.concatenate([[0], step != 0]))
    if (t != t[starts][group_of_row]).any() or (np.diff(t[starts]) <= 0).any():
        return None
    key = (group_of_row * 65536 + (user + 32768)) * JOINT_COUNT + joint
    if len(np.unique(key)) != n:
        return None                                       # a joint twice in a frame
    pair = key // JOINT_COUNT
    uniq, first_row, inverse = np.unique(pair, return_index=True, return_inverse=True)
    pos = np.full((len(uniq), JOINT_COUNT, 3), np.nan, np.float32)
    cf = np.zeros((len(uniq), JOINT_COUNT), np.float32)
    pos[inverse, joint] = xyz
    cf[inverse, joint] = conf
    tracked = (cf > 0).any(axis=1)
    frames: list[SkeletonFrame] = []
    for g in np.argsort(first_row, kind="stable").tolist():   # users in order of appearance, as written
        row = first_row[g]
        fg = group_of_row[row]
        if len(frames) <= fg:
            frames.append(SkeletonFrame(int(round(float(t[row]) * 1e6)), int(frame[row]), []))
        frames[fg].users.append(UserSkeleton(int(user[row]), SKELETON_TRACKED if tracked[g] else SKELETON_NONE,
                                             pos[g], cf[g]))
    return frames


def _csv_frames_checked(path, reader) -> list[SkeletonFrame]:
    """Row by row, every rule checked, the first broken one raised with its line and field."""
    frames: list[SkeletonFrame] = []
    users: dict[int, UserSkeleton] = {}
    cur_frame = cur_time = None
    cur_line = 0
    seen: set[tuple[int, int]] = set()

    def close_frame():
        if cur_frame is None:
            return
        for u in users.values():
            u.state = SKELETON_TRACKED if (u.confidence > 0).any() else SKELETON_NONE
        frames.append(SkeletonFrame(int(round(cur_time * 1e6)), cur_frame, list(users.values())))

    def number(value, line, field, kind=float, allow_empty=False):
        s = value.strip()
        if allow_empty and s.lower() in ("", "nan"):
            return math.nan
        try:
            v = kind(s)
        except ValueError:
            want = "an integer" if kind is int else "a number"
            raise ImportFormatError(path, f"expected {want}, got {value!r}", line, field) from None
        if kind is float and not math.isfinite(v):
            raise ImportFormatError(path, f"expected a finite number, got {value!r}", line, field)
        return v

    for line, row in enumerate(reader, 2):
        if not row or (len(row) == 1 and not row[0].strip()):
            continue
        if len(row) != len(CSV_FIELDS):
            raise ImportFormatError(path, f"expected {len(CSV_FIELDS)} comma-separated fields ({CSV_HEADER}), "
                                          f"got {len(row)}", line)
        frame = number(row[0], line, "frame", int)
        if not 0 <= frame <= 2 ** 53:
            raise ImportFormatError(path, f"expected a frame number 0..2^53, got {frame}", line, "frame")
        t = number(row[1], line, "time_s")
        uid = number(row[2], line, "user", int)
        if not -32768 <= uid <= 32767:
            raise ImportFormatError(path, f"expected a user id in -32768..32767, got {uid}", line, "user")
        joint = row[3].strip()
        j = JOINT_INDEX.get(joint)
        if j is None:
            raise ImportFormatError(path, f"expected one of the 15 joint names ({', '.join(JOINTS)}), got "
                                          f"{row[3]!r}", line, "joint")
        xyz = [number(row[4 + k], line, CSV_FIELDS[4 + k], allow_empty=True) for k in range(3)]
        for k, v in enumerate(xyz):
            if abs(v) > MAX_POSITION_MM:
                raise ImportFormatError(path, f"expected a coordinate within +-{MAX_POSITION_MM:g} mm, got "
                                              f"{row[4 + k].strip()!r}", line, CSV_FIELDS[4 + k])
        c = number(row[7], line, "confidence")
        if not 0.0 <= c <= 1.0:
            raise ImportFormatError(path, f"expected a confidence in [0, 1], got {row[7]!r}", line, "confidence")
        # An empty or NaN coordinate with confidence > 0 is kept: a NaN joint is unseen (docs/take_format.md), and
        # the bake counts it with the joints a sensor cannot produce (core.sensor_range) instead of refusing the file.
        if frame != cur_frame:
            if cur_frame is not None and frame < cur_frame:
                raise ImportFormatError(path, f"expected frame >= {cur_frame} (frames in increasing order, the rows "
                                              f"of a frame together), got {frame}", line, "frame")
            if cur_time is not None and t <= cur_time:
                raise ImportFormatError(path, f"expected time_s > {cur_time:g} (the previous frame's), got {t:g}",
                                        line, "time_s")
            close_frame()
            cur_frame, cur_time, cur_line = frame, t, line
            users = {}
            seen = set()
        elif t != cur_time:
            raise ImportFormatError(path, f"expected time_s {cur_time:g} like every row of frame {frame} "
                                          f"(from line {cur_line}), got {t:g}", line, "time_s")
        if (uid, j) in seen:
            raise ImportFormatError(path, f"joint {joint} of user {uid} appears twice in frame {frame}", line, "joint")
        seen.add((uid, j))
        u = users.get(uid)
        if u is None:
            u = users[uid] = UserSkeleton(uid, SKELETON_TRACKED, np.full((JOINT_COUNT, 3), np.nan, np.float32),
                                          np.zeros(JOINT_COUNT, np.float32))
        u.positions_mm[j] = xyz
        u.confidence[j] = c
    close_frame()
    return frames


def _csv_rows(frame_no: int, t: float, uid: int, pos: np.ndarray, conf: np.ndarray, out: list) -> None:
    for j in range(JOINT_COUNT):
        x, y, z = pos[j]
        c = float(conf[j])
        if c > 0 and math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
            out.append(f"{frame_no},{t:.6f},{uid},{JOINTS[j]},{x:.3f},{y:.3f},{z:.3f},{c:.4g}\n")
        else:
            out.append(f"{frame_no},{t:.6f},{uid},{JOINTS[j]},,,,0\n")


def save_skeleton_csv(take_or_track, path) -> Path:
    """Write the skeleton CSV atomically. From a take: every tracked user of every frame, time from
    the first frame; from a ``JointTrack``: its user in every frame (unseen joints: empty
    coordinates, confidence 0). Coordinates in NiTE millimetres, as stored."""
    out = [CSV_HEADER + "\n"]
    if isinstance(take_or_track, JointTrack):
        tr = take_or_track
        for i in range(len(tr)):
            _csv_rows(int(tr.frame_index[i]), float(tr.time_s[i]), int(tr.user_id), tr.positions_mm[i],
                      tr.confidence[i], out)
    elif isinstance(take_or_track, Take):
        frames = take_or_track.frames
        t0 = frames[0].timestamp_us if frames else 0
        for f in frames:
            t = (f.timestamp_us - t0) * 1e-6
            for u in f.users:
                if u.state == SKELETON_TRACKED:
                    _csv_rows(int(f.frame_index), t, int(u.user_id), np.asarray(u.positions_mm, float),
                              u.confidence, out)
    else:
        raise TypeError(f"save_skeleton_csv needs a Take or a JointTrack, got {type(take_or_track).__name__}")
    with atomic_open(path, "w", encoding="utf-8", newline="") as fh:
        fh.write("".join(out))
    return Path(path)


# ----------------------------------------------------------------------------------------------
# Kinect v1 recordings

def load_msrc12(path) -> Take:
    """MSRC-12 ``.csv``: space-separated, per line the time in microseconds then 20 joints x (x, y, z,
    confidence), metres. The leading all-zero rows (no skeleton yet) are skipped; an all-zero row
    later is a frame without a user. Frame indices are the rows' positions in the file (from 0),
    so they count the skipped rows too."""
    table, lines = _numeric_table(path, 1 + 20 * 4, "MSRC-12: time in µs, then 20 joints x (x, y, z, confidence)")
    joints = table[:, 1:].reshape(-1, 20, 4)
    _check_metres(path, joints[..., :3], lines, 2, 4)
    present = (joints != 0).any(axis=(1, 2))
    if not present.any():
        raise ImportFormatError(path, "every row is all zeros: no skeleton in the recording")
    first = int(np.argmax(present))
    joints, present = joints[first:], present[first:]
    raw_ts = table[first:, 0]
    if (np.abs(raw_ts) > 2.0 ** 53).any():
        k = int(np.argmax(np.abs(raw_ts) > 2.0 ** 53))
        raise ImportFormatError(path, f"expected a time in µs below 2^53, got {raw_ts[k]:g}", int(lines[first + k]), "1")
    ts = raw_ts.astype(np.int64)
    if (np.diff(ts) <= 0).any():
        k = int(np.argmax(np.diff(ts) <= 0)) + 1
        raise ImportFormatError(path, f"expected increasing timestamps, got {ts[k]} after {ts[k - 1]}",
                                int(lines[first + k]), "1")
    pos = sdk_to_nite_mm(joints[:, SDK20_TO_NITE, :3])
    conf = np.clip(joints[:, SDK20_TO_NITE, 3], 0.0, 1.0)
    frames = _frames_from_arrays(ts, np.arange(first, first + len(ts)), pos, conf, present)
    return Take(_header(path, "msrc12", KINECT_FPS, skipped_leading_rows=first), frames)


def _utkinect_times(index: np.ndarray) -> tuple[np.ndarray, list[dict]]:
    """Seconds for each row from the sensor frame index at 30 Hz. Rows sharing an index are later
    samples (each lies between its neighbours in the data), spread evenly up to the next index; an
    index going backwards starts a new sequence, placed one frame after the previous one ends."""
    n = len(index)
    t = np.empty(n)
    sequences = []
    start = 0
    offset = 0.0
    for k in range(1, n + 1):
        if k == n or index[k] < index[k - 1]:
            seg = index[start:k].astype(float)
            st = seg.copy()
            i = 0
            while i < len(seg):
                j = i
                while j + 1 < len(seg) and seg[j + 1] == seg[i]:
                    j += 1
                step = (seg[j + 1] - seg[i]) if j + 1 < len(seg) else 1.0
                st[i:j + 1] = seg[i] + step * np.arange(j - i + 1) / (j - i + 1)
                i = j + 1
            local = (st - st[0]) / KINECT_FPS
            t[start:k] = offset + local
            offset = t[k - 1] + 1.0 / KINECT_FPS
            sequences.append({"first_row": int(start), "rows": int(k - start),
                              "first_frame_index": int(index[start]), "last_frame_index": int(index[k - 1])})
            start = k
    return t, sequences


def _utkinect_actions(path: Path) -> dict:
    """Action frame ranges from ``actionLabel.txt`` beside the file, for this sequence (if present)."""
    labels = path.with_name("actionLabel.txt")
    m = re.search(r"(s\d+_e\d+)", path.name)
    if not labels.exists() or not m:
        return {}
    actions, current = {}, None
    for line in labels.read_text(encoding="utf-8", errors="replace").splitlines():
        line = line.strip()
        if re.fullmatch(r"s\d+_e\d+", line):
            current = line
        elif current == m.group(1) and ":" in line:
            name, _, rng = line.partition(":")
            nums = rng.split()
            if len(nums) == 2 and all(x.lstrip("-").isdigit() for x in nums):
                actions[name.strip()] = [int(nums[0]), int(nums[1])]
    return actions


def load_utkinect(path) -> Take:
    """UTKinect-Action3D ``joints_sXX_eYY.txt``: per line the sensor frame index then 20 joints x
    (x, y, z), metres, no timestamps and no confidences (1.0). Time assumes 30 Hz on the frame
    index (irregular steps kept); see ``_utkinect_times`` for repeated and restarting indices."""
    path = Path(path)
    table, lines = _numeric_table(path, 1 + 20 * 3, "UTKinect: frame index, then 20 joints x (x, y, z)")
    index = table[:, 0]
    wrong = (index != np.round(index)) | (index < 0) | (index > 2.0 ** 53)
    if wrong.any():
        k = int(np.argmax(wrong))
        raise ImportFormatError(path, f"expected a frame index (integer 0..2^53), got {index[k]:g}", int(lines[k]), "1")
    joints = table[:, 1:].reshape(-1, 20, 3)
    _check_metres(path, joints, lines, 2, 3)
    present = (joints != 0).any(axis=(1, 2))
    if not present.any():
        raise ImportFormatError(path, "every row is all zeros: no skeleton in the recording")
    first = int(np.argmax(present))
    joints, present, index = joints[first:], present[first:], index[first:].astype(np.int64)
    t, sequences = _utkinect_times(index)
    ts = np.rint(t * 1e6).astype(np.int64)
    pos = sdk_to_nite_mm(joints[:, SDK20_TO_NITE])
    conf = np.ones(pos.shape[:2])
    frames = _frames_from_arrays(ts, index, pos, conf, present)
    return Take(_header(path, "utkinect", KINECT_FPS, sequences=sequences, actions=_utkinect_actions(path),
                        time_base="sensor frame index at 30 Hz"), frames)


KINECTFAKER_PREFIX = "frame_index,dwFrameNumber,liTimeStamp,skeleton_slot"


def load_kinectfaker_csv(path) -> Take:
    """KinectFaker's DERIVED CSV: frame_index, dwFrameNumber, liTimeStamp, skeleton_slot, 20 joints
    x (x, y, z) metres, 20 tracking states (2 tracked -> confidence 1, 1 inferred -> 0.5, 0 -> 0).
    No timestamps are stored: 30 Hz on frame_index."""
    text = _read_text(path)
    reader = csv.reader(io.StringIO(text))
    head = next(reader, None)
    if head is None or not ",".join(head).startswith(KINECTFAKER_PREFIX) or len(head) != 4 + 60 + 20:
        raise ImportFormatError(path, f"expected a header starting {KINECTFAKER_PREFIX!r} with 84 fields", 1)
    by_frame: dict[int, list] = {}
    for line, row in enumerate(reader, 2):
        if not row:
            continue
        if len(row) != 84:
            raise ImportFormatError(path, f"expected 84 fields, got {len(row)}", line)
        try:
            fi, slot = int(row[0]), int(row[3])
        except ValueError:
            raise ImportFormatError(path, "expected integers in frame_index and skeleton_slot", line) from None
        try:
            xyz = np.array(row[4:64], float).reshape(20, 3)
            states = np.array(row[64:84], float)
        except ValueError:
            bad = next(k for k in range(4, 84) if not _NUMBER.match(row[k].strip()))
            raise ImportFormatError(path, f"expected a number, got {row[bad]!r}", line, head[bad]) from None
        by_frame.setdefault(fi, []).append((slot, xyz, states))
    if not by_frame:
        raise ImportFormatError(path, "no rows after the header")
    frames = []
    t0 = min(by_frame)
    for fi in sorted(by_frame):
        users = []
        for slot, xyz, states in by_frame[fi]:
            pos = sdk_to_nite_mm(xyz[SDK20_TO_NITE]).astype(np.float32)
            conf = (np.clip(states[SDK20_TO_NITE], 0, 2) / 2.0).astype(np.float32)
            users.append(UserSkeleton(slot + 1, SKELETON_TRACKED, pos, conf))
        frames.append(SkeletonFrame(int(round((fi - t0) / KINECT_FPS * 1e6)), fi, users))
    return Take(_header(path, "kinectfaker_csv", KINECT_FPS, user_id="skeleton_slot + 1"), frames)


# ----------------------------------------------------------------------------------------------
# Kinect v2 (kinectron's JSON recording)

def _v2_bodies(path, doc) -> list[tuple[int, dict]]:
    """(element index, body) pairs from kinectron's recorded list of bodies, or of {"bodies": [...]}."""
    if isinstance(doc, dict) and isinstance(doc.get("frames"), list):
        doc = doc["frames"]
    if not isinstance(doc, list):
        raise ImportFormatError(path, "expected a JSON array of recorded bodies (kinectron)")
    out = []
    for k, item in enumerate(doc):
        if not isinstance(item, dict):
            raise ImportFormatError(path, f"element {k}: expected a JSON object (a body), got {type(item).__name__}")
        if isinstance(item.get("bodies"), list):
            for body in item["bodies"]:
                if isinstance(body, dict):
                    b = dict(body)
                    b.setdefault("record_timestamp", item.get("record_timestamp"))
                    b.setdefault("record_startime", item.get("record_startime"))
                    out.append((k, b))
        else:
            out.append((k, item))
    return out


def load_kinect_v2_json(path) -> Take:
    """Kinect v2 body recording as kinectron writes it: a list of bodies, each with
    ``record_timestamp`` (ms since ``record_startime``), ``bodyIndex``, ``tracked`` and 25 ``joints``
    with ``cameraX/Y/Z`` (metres) and ``orientationX/Y/Z/W``. Bodies sharing a timestamp form one
    frame; user id = bodyIndex + 1 (NiTE keeps 0 for "no user"). Orientations are converted to
    NiTE axes; all-zero quaternions (the SDK gives none for leaf joints) are NaN with confidence 0."""
    text = _read_text(path)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ImportFormatError(path, f"expected JSON: {exc.msg}", exc.lineno, f"column {exc.colno}") from None
    except RecursionError:
        raise ImportFormatError(path, "expected JSON a recording would hold: it is nested too deeply") from None
    except ValueError as exc:   # e.g. an integer literal with more digits than Python converts
        raise ImportFormatError(path, f"expected JSON: {exc}") from None
    bodies = _v2_bodies(path, doc)
    frames: list[SkeletonFrame] = []
    last_ts = None
    fields = ("cameraX", "cameraY", "cameraZ", "orientationX", "orientationY", "orientationZ", "orientationW")
    for k, body in bodies:
        if not body.get("tracked", True):
            continue
        joints = body.get("joints")
        if not isinstance(joints, list) or len(joints) != len(V2_25):
            got = len(joints) if isinstance(joints, list) else type(joints).__name__
            raise ImportFormatError(path, f"element {k}: expected 25 Kinect v2 joints, got {got}", field="joints")
        ts_ms = body.get("record_timestamp")
        if not isinstance(ts_ms, (int, float)) or not math.isfinite(ts_ms):
            raise ImportFormatError(path, f"element {k}: expected a number in record_timestamp (ms), got {ts_ms!r}",
                                    field="record_timestamp")
        values = np.empty((len(V2_25), len(fields)))
        for j, joint in enumerate(joints):
            for c, name in enumerate(fields):
                v = joint.get(name) if isinstance(joint, dict) else None
                if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                    raise ImportFormatError(path, f"element {k}, joint {j} ({V2_25[j]}): expected a number, "
                                                  f"got {v!r}", field=name)
                if abs(v) > (MAX_POSITION_MM / 1000.0 if c < 3 else 1e3):
                    raise ImportFormatError(path, f"element {k}, joint {j} ({V2_25[j]}): expected a value a "
                                                  f"sensor reports, got {v!r}", field=name)
                values[j, c] = v
        start = body.get("record_startime", 0)
        start = start if isinstance(start, (int, float)) and not isinstance(start, bool) else 0
        if not (math.isfinite(start) and abs(start) < 1e15 and abs(ts_ms) < 1e15):
            raise ImportFormatError(path, f"element {k}: expected a time in ms below 1e15, got "
                                          f"{start!r} + {ts_ms!r}", field="record_timestamp")
        ts_us = int(round((start + ts_ms) * 1000))
        sel = values[V2_TO_NITE]
        pos = sdk_to_nite_mm(sel[:, :3]).astype(np.float32)
        q = sdk_quat_to_nite(sel[:, 3:])
        norm = np.linalg.norm(q, axis=1)
        ok = norm > 0.5
        q[ok] /= norm[ok, None]
        q[~ok] = np.nan
        body_index = body.get("bodyIndex", 0)
        if not isinstance(body_index, int) or isinstance(body_index, bool) or not 0 <= body_index < 32767:
            raise ImportFormatError(path, f"element {k}: expected a body index 0..32766, got {body_index!r}",
                                    field="bodyIndex")
        uid = body_index + 1
        user = UserSkeleton(uid, SKELETON_TRACKED, pos, np.ones(JOINT_COUNT, np.float32), q.astype(np.float32),
                            ok.astype(np.float32))
        if last_ts == ts_us and frames and frames[-1].user(uid) is None:
            frames[-1].users.append(user)
        else:
            if last_ts is not None and ts_us < last_ts:
                raise ImportFormatError(path, f"element {k}: expected record_timestamp >= {last_ts / 1000 - start:g} "
                                              f"(recording order), got {ts_ms:g}", field="record_timestamp")
            frames.append(SkeletonFrame(ts_us, len(frames), [user]))
            last_ts = ts_us
    if not frames:
        raise ImportFormatError(path, "no tracked body in the recording")
    return Take(_header(path, "kinect_v2_json", KINECT_FPS, orientation_convention=V2_ORIENTATION_CONVENTION),
                frames)


# ----------------------------------------------------------------------------------------------

SUPPORTED = ("a kinect_mocap take (.kmt), the skeleton CSV (header " + CSV_HEADER + "), an MSRC-12 .csv "
             "(81 numbers per line), a UTKinect .txt (61 numbers per line), KinectFaker's CSV, or a Kinect v2 "
             "JSON recording (kinectron)")


def load_any(path) -> Take:
    """Any of the formats above, told apart by content (the extension only breaks ties)."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096)
    except OSError as exc:
        raise ImportFormatError(path, f"cannot read: {exc.strerror or exc}") from None
    if head.startswith(MAGIC):
        return read_take(path)
    if not head.strip(b" \t\r\n\x00"):
        size = path.stat().st_size
        raise ImportFormatError(path, "empty file (0 bytes)" if size == 0 else
                                f"empty file ({size} bytes of blank space): expected {SUPPORTED}")
    text = head.decode("utf-8", errors="replace").lstrip("\ufeff")
    stripped = text.lstrip()
    if stripped.startswith("[") or stripped.startswith("{") or path.suffix.lower() == ".json":
        return load_kinect_v2_json(path)
    first = next((ln for ln in text.splitlines() if ln.strip()), "")
    if first.strip().replace(" ", "") == CSV_HEADER:
        return load_skeleton_csv(path)
    if first.startswith(KINECTFAKER_PREFIX):
        return load_kinectfaker_csv(path)
    tokens = first.split()
    if tokens and all(_NUMBER.match(t) for t in tokens):
        if len(tokens) == 81:
            return load_msrc12(path)
        if len(tokens) == 61:
            return load_utkinect(path)
    if (path.suffix.lower() == ".csv" and "," in first and first.count(",") == len(CSV_FIELDS) - 1) \
            or _looks_like_csv_header(first):
        return load_skeleton_csv(path)   # reports exactly what is wrong with the header
    if tokens and all(_NUMBER.match(t) for t in tokens):
        raise ImportFormatError(path, f"unknown skeleton format: a line of {len(tokens)} numbers, expected 81 "
                                      f"(MSRC-12) or 61 (UTKinect)", 1)
    raise ImportFormatError(path, f"unknown skeleton format: expected {SUPPORTED}", 1)


__all__ = ["ImportFormatError", "CSV_HEADER", "load_skeleton_csv", "save_skeleton_csv", "load_msrc12",
           "load_utkinect", "load_kinectfaker_csv", "load_kinect_v2_json", "load_any", "sdk_to_nite_mm",
           "sdk_quat_to_nite", "TakeFormatError"]

"""Takes: the one record framing shared by the take file and the capture wire protocol.

A take is a recorded stream: a header record, then skeleton-frame records (and optionally image
records), each self-delimiting and checksummed, so a file cut at any byte still reads back every
complete frame before the cut. The byte layout, versioning and the crash-safety rule are written
down in ``docs/take_format.md``; ``native/include/kinect_mocap_protocol.h`` is the C++ twin of the
encoders here. No bpy.
"""
from __future__ import annotations

import json
import os
import struct
import threading
import zlib
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from .atomic import atomic_open
from .joints import JOINT_COUNT
from .track import JointTrack

FORMAT_VERSION = 1
TAKE_SUFFIX = ".kmt"

RECORD_MAGIC = b"KM"
REC_HEADER, REC_FRAME, REC_IMAGE, REC_END = 1, 2, 3, 4
# Written instead of the end record when the stream being recorded was cut off (the source went
# away without its end record): UTF-8 JSON {"frames": n, "reason": "..."}. A reader that predates
# it skips it as an unknown type and, with no end record, reads the take as not cleanly closed.
REC_INTERRUPTED = 5
# Payload layout version each record type is written with; a reader rejects any other version of a
# type it knows (it would misread it) and skips, framing checked, types it does not know.
RECORD_VERSIONS = {REC_HEADER: 1, REC_FRAME: 1, REC_IMAGE: 1, REC_END: 1, REC_INTERRUPTED: 1}
# What a take file starts with: the record magic and the header record's type.
MAGIC = RECORD_MAGIC + bytes([REC_HEADER])
# Bigger than any sane record (a full-resolution 1920x1080 RGB frame is 6.2 MB): a length beyond
# this is corruption, and a stream reader must not wait for, or allocate, gigabytes on its word.
MAX_PAYLOAD = 64 << 20

# NiTE skeleton states.
SKELETON_NONE, SKELETON_CALIBRATING, SKELETON_TRACKED = 0, 1, 2

_REC = struct.Struct("<2sBBIII")          # magic, type, version, payload length, payload CRC, header CRC
RECORD_HEADER_SIZE = _REC.size            # 16
_FRAME = struct.Struct("<QqHHf3f3f")      # timestamp_us, frame_index, user_count, flags, floor conf, point, normal
_USER = struct.Struct("<hBB")             # user_id, state, flags
_USER_FLOATS = JOINT_COUNT * 4            # positions (15x3) + confidence (15)
_ORIENT_FLOATS = JOINT_COUNT * 5          # orientations (15x4) + orientation confidence (15)
USER_SIZE = _USER.size + 4 * _USER_FLOATS               # 244
USER_SIZE_ORIENTED = USER_SIZE + 4 * _ORIENT_FLOATS     # 544
_IMAGE = struct.Struct("<BBHHHQ")         # kind, pixel format, reserved, width, height, timestamp_us
_END = struct.Struct("<Q")                # frames in the stream
_FRAME_HAS_FLOOR = 1
_USER_HAS_ORIENTATION = 1

IMAGE_KINDS = {"depth": 1, "color": 2}
_IMAGE_KIND_NAMES = {v: k for k, v in IMAGE_KINDS.items()}
PIXEL_DEPTH_U16_MM, PIXEL_RGB8 = 1, 2
_PIXEL_FOR_KIND = {"depth": (PIXEL_DEPTH_U16_MM, np.dtype("<u2"), 1), "color": (PIXEL_RGB8, np.dtype("u1"), 3)}


class TakeFormatError(ValueError):
    """A take file or stream is not what the format says. ``str()`` names the file, the byte offset
    of the offending record and what was expected there."""

    def __init__(self, path, offset: int, reason: str):
        self.path = str(path)
        self.offset = int(offset)
        self.reason = reason
        self.message = f"{self.path}: byte {self.offset}: {reason}"
        self.partial_records: list = []   # records a stream decoder read before the error
        super().__init__(self.message)


@dataclass
class UserSkeleton:
    user_id: int
    state: int                               # NiTE skeleton state: 0 none, 1 calibrating, 2 tracked, 3..7 errors
    positions_mm: np.ndarray                 # (15, 3) float32, sensor space
    confidence: np.ndarray                   # (15,) float32
    orientations: np.ndarray | None = None   # (15, 4) x, y, z, w in sensor axes
    orientation_confidence: np.ndarray | None = None  # (15,)

    @property
    def tracked(self) -> bool:
        return self.state == SKELETON_TRACKED


@dataclass
class SkeletonFrame:
    timestamp_us: int
    frame_index: int
    users: list[UserSkeleton]
    floor_point_mm: np.ndarray | None = None  # (3,)
    floor_normal: np.ndarray | None = None    # (3,)
    floor_confidence: float = 0.0

    def user(self, user_id: int) -> UserSkeleton | None:
        for u in self.users:
            if u.user_id == user_id:
                return u
        return None


@dataclass
class TakeHeader:
    version: int = FORMAT_VERSION
    source: str = ""
    mirrored: bool = False
    nominal_fps: float = 30.0
    created_utc: str = ""
    extra: dict = field(default_factory=dict)


@dataclass
class ImageRecord:
    """A downsampled preview image: depth (H, W) uint16 millimetres or colour (H, W, 3) RGB8."""
    kind: str
    width: int
    height: int
    timestamp_us: int
    pixels: np.ndarray


@dataclass
class EndRecord:
    """Written by a writer that closed cleanly (and by a stream server at the end of a stream)."""
    frame_count: int


@dataclass
class InterruptedRecord:
    """Written by a recorder whose source stream stopped without an end record, saying why."""
    frame_count: int
    reason: str


def utc_now() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


# ----------------------------------------------------------------------------------------------
# Encoding

def _pad4(n: int) -> int:
    return (n + 3) & ~3


def encode_record(rtype: int, version: int, payload: bytes) -> bytes:
    """Frame a payload as one record (zero-padded to a multiple of 4): also for record types this
    module does not know."""
    payload = bytes(payload)
    payload += b"\0" * (_pad4(len(payload)) - len(payload))
    head = struct.pack("<2sBBII", RECORD_MAGIC, rtype, version, len(payload), zlib.crc32(payload))
    return head + struct.pack("<I", zlib.crc32(head)) + payload


def _record(rtype: int, payload: bytes) -> bytes:
    return encode_record(rtype, RECORD_VERSIONS[rtype], payload)


def encode_header(header: TakeHeader) -> bytes:
    doc = {"format": "kinect_mocap.take", "version": int(header.version), "source": str(header.source),
           "mirrored": bool(header.mirrored), "nominal_fps": float(header.nominal_fps),
           "created_utc": str(header.created_utc), "extra": header.extra}
    try:
        text = json.dumps(doc, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"TakeHeader.extra must be JSON-serialisable: {exc}") from exc
    raw = text.encode("utf-8")
    # JSON tolerates trailing spaces: pad with them rather than NULs so the text stays clean.
    return _record(REC_HEADER, raw + b" " * (_pad4(len(raw)) - len(raw)))


def _floats(a, shape, what: str) -> np.ndarray:
    arr = np.asarray(a, dtype="<f4")
    if arr.shape != shape:
        raise ValueError(f"{what}: expected shape {shape}, got {arr.shape}")
    return arr


def encode_frame(frame: SkeletonFrame) -> bytes:
    has_floor = frame.floor_point_mm is not None and frame.floor_normal is not None
    fp = _floats(frame.floor_point_mm, (3,), "floor_point_mm") if has_floor else np.full(3, np.nan, "<f4")
    fn = _floats(frame.floor_normal, (3,), "floor_normal") if has_floor else np.full(3, np.nan, "<f4")
    try:
        parts = [_FRAME.pack(int(frame.timestamp_us), int(frame.frame_index), len(frame.users),
                             _FRAME_HAS_FLOOR if has_floor else 0,
                             float(frame.floor_confidence) if has_floor else 0.0, *fp.tolist(), *fn.tolist())]
    except struct.error as exc:
        raise ValueError(f"frame {frame.frame_index}: timestamp_us must fit 0..2^64-1, frame_index a signed "
                         f"64-bit integer, at most 65535 users ({exc})") from None
    for u in frame.users:
        oriented = u.orientations is not None
        try:
            parts.append(_USER.pack(int(u.user_id), int(u.state), _USER_HAS_ORIENTATION if oriented else 0))
        except struct.error:
            raise ValueError(f"frame {frame.frame_index}: user_id must be -32768..32767 and state 0..255, "
                             f"got {u.user_id}, {u.state}") from None
        parts.append(_floats(u.positions_mm, (JOINT_COUNT, 3), "positions_mm").tobytes())
        parts.append(_floats(u.confidence, (JOINT_COUNT,), "confidence").tobytes())
        if oriented:
            parts.append(_floats(u.orientations, (JOINT_COUNT, 4), "orientations").tobytes())
            oc = u.orientation_confidence
            parts.append(np.ones(JOINT_COUNT, "<f4").tobytes() if oc is None
                         else _floats(oc, (JOINT_COUNT,), "orientation_confidence").tobytes())
    return _record(REC_FRAME, b"".join(parts))


def encode_image(kind: str, width: int, height: int, timestamp_us: int, pixels) -> bytes:
    if kind not in _PIXEL_FOR_KIND:
        raise ValueError(f"image kind must be 'depth' or 'color', got {kind!r}")
    fmt, dtype, channels = _PIXEL_FOR_KIND[kind]
    shape = (height, width) if channels == 1 else (height, width, channels)
    px = np.asarray(pixels)
    if px.shape != shape:
        raise ValueError(f"{kind} image: expected pixels of shape {shape}, got {px.shape}")
    if not (0 < width < 65536 and 0 < height < 65536):
        raise ValueError(f"{kind} image: width and height must be 1..65535, got {width}x{height}")
    data = np.ascontiguousarray(px, dtype=dtype).tobytes()
    return _record(REC_IMAGE, _IMAGE.pack(IMAGE_KINDS[kind], fmt, 0, width, height, int(timestamp_us)) + data)


def encode_end(frame_count: int) -> bytes:
    return _record(REC_END, _END.pack(int(frame_count)))


def encode_interrupted(frame_count: int, reason: str) -> bytes:
    raw = json.dumps({"frames": int(frame_count), "reason": str(reason)}, separators=(",", ":")).encode("utf-8")
    return _record(REC_INTERRUPTED, raw + b" " * (_pad4(len(raw)) - len(raw)))


# ----------------------------------------------------------------------------------------------
# Decoding

def _decode_header(payload: bytes, name, offset: int) -> TakeHeader:
    try:
        doc = json.loads(bytes(payload).decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise TakeFormatError(name, offset, f"take header record: expected UTF-8 JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != "kinect_mocap.take":
        raise TakeFormatError(name, offset, 'take header record: expected a JSON object with '
                                            '"format": "kinect_mocap.take"')
    version = doc.get("version")
    if not isinstance(version, int) or version < 1:
        raise TakeFormatError(name, offset, f"take header: expected an integer format version >= 1, got {version!r}")
    if version > FORMAT_VERSION:
        raise TakeFormatError(name, offset, f"take format version {version} is newer than this reader "
                                            f"(reads up to {FORMAT_VERSION}): update kinect_mocap")
    extra = doc.get("extra") or {}
    return TakeHeader(version=version, source=str(doc.get("source", "")), mirrored=bool(doc.get("mirrored", False)),
                      nominal_fps=float(doc.get("nominal_fps", 30.0)), created_utc=str(doc.get("created_utc", "")),
                      extra=extra if isinstance(extra, dict) else {"value": extra})


def _decode_frame(payload, name, offset: int) -> SkeletonFrame:
    n = len(payload)
    if n < _FRAME.size:
        raise TakeFormatError(name, offset, f"skeleton frame record: expected at least {_FRAME.size} payload "
                                            f"bytes, got {n}")
    ts, index, count, flags, fconf, px, py, pz, nx, ny, nz = _FRAME.unpack_from(payload, 0)
    pos = _FRAME.size
    users = []
    for k in range(count):
        if pos + USER_SIZE > n:
            raise TakeFormatError(name, offset, f"skeleton frame record: user {k + 1} of {count} runs past the "
                                                f"payload ({n} bytes)")
        uid, state, uflags = _USER.unpack_from(payload, pos)
        oriented = uflags & _USER_HAS_ORIENTATION
        nfloat = _USER_FLOATS + (_ORIENT_FLOATS if oriented else 0)
        if pos + _USER.size + 4 * nfloat > n:
            raise TakeFormatError(name, offset, f"skeleton frame record: user {k + 1} of {count} runs past the "
                                                f"payload ({n} bytes)")
        # One copy per user: the arrays own their memory (writable, independent of the read buffer).
        block = np.frombuffer(payload, "<f4", nfloat, pos + _USER.size).astype(np.float32)
        o = 3 * JOINT_COUNT
        users.append(UserSkeleton(
            uid, state, block[:o].reshape(JOINT_COUNT, 3), block[o:o + JOINT_COUNT],
            block[o + JOINT_COUNT:o + 5 * JOINT_COUNT].reshape(JOINT_COUNT, 4) if oriented else None,
            block[o + 5 * JOINT_COUNT:] if oriented else None))
        pos += _USER.size + 4 * nfloat
    if _pad4(pos) != n:
        raise TakeFormatError(name, offset, f"skeleton frame record: {count} users need {pos} payload bytes, "
                                            f"the record holds {n}")
    if flags & _FRAME_HAS_FLOOR:
        return SkeletonFrame(ts, index, users, np.array([px, py, pz], np.float32),
                             np.array([nx, ny, nz], np.float32), float(fconf))
    return SkeletonFrame(ts, index, users)


def _decode_image(payload, name, offset: int) -> ImageRecord:
    n = len(payload)
    if n < _IMAGE.size:
        raise TakeFormatError(name, offset, f"image record: expected at least {_IMAGE.size} payload bytes, got {n}")
    kind_code, fmt, _, w, h, ts = _IMAGE.unpack_from(payload, 0)
    kind = _IMAGE_KIND_NAMES.get(kind_code)
    if kind is None:
        raise TakeFormatError(name, offset, f"image record: expected kind 1 (depth) or 2 (color), got {kind_code}")
    want_fmt, dtype, channels = _PIXEL_FOR_KIND[kind]
    if fmt != want_fmt:
        raise TakeFormatError(name, offset, f"image record: {kind} expects pixel format {want_fmt}, got {fmt}")
    size = w * h * channels * dtype.itemsize
    if _pad4(_IMAGE.size + size) != n:
        raise TakeFormatError(name, offset, f"image record: {w}x{h} {kind} needs {_IMAGE.size + size} payload "
                                            f"bytes, the record holds {n}")
    px = np.frombuffer(payload, dtype, w * h * channels, _IMAGE.size).copy()
    return ImageRecord(kind, w, h, ts, px.reshape((h, w) if channels == 1 else (h, w, channels)))


def _decode_end(payload, name, offset: int) -> EndRecord:
    if len(payload) != _END.size:
        raise TakeFormatError(name, offset, f"end record: expected {_END.size} payload bytes, got {len(payload)}")
    return EndRecord(_END.unpack_from(payload, 0)[0])


def _decode_interrupted(payload, name, offset: int) -> InterruptedRecord:
    try:
        doc = json.loads(bytes(payload).decode("utf-8"))
        return InterruptedRecord(int(doc["frames"]), str(doc["reason"]))
    except (UnicodeDecodeError, ValueError, KeyError, TypeError) as exc:
        raise TakeFormatError(name, offset, f'interrupted record: expected UTF-8 JSON {{"frames": n, '
                                            f'"reason": "..."}} ({exc})') from None


_DECODERS = {REC_HEADER: _decode_header, REC_FRAME: _decode_frame, REC_IMAGE: _decode_image, REC_END: _decode_end,
             REC_INTERRUPTED: _decode_interrupted}


def _decode(rtype: int, version: int, payload, name, offset: int):
    """The record object, or None for a type this reader does not know (skipped: forward compatibility)."""
    decoder = _DECODERS.get(rtype)
    if decoder is None:
        return None
    if version != RECORD_VERSIONS[rtype]:
        raise TakeFormatError(name, offset, f"record type {rtype} version {version}: this reader knows only "
                                            f"version {RECORD_VERSIONS[rtype]} (a newer writer?)")
    return decoder(payload, name, offset)


_INCOMPLETE = "incomplete"


def _check_record(buf, pos: int, end: int):
    """Framing of the record at ``pos``: (type, version, length) when it is whole and sound,
    (_INCOMPLETE, why) when the data stops inside it, or (None, why) when it is corrupt."""
    avail = end - pos
    if avail < RECORD_HEADER_SIZE:
        if bytes(buf[pos:pos + min(avail, 2)]) != RECORD_MAGIC[:min(avail, 2)]:
            return None, f'expected record magic "KM", got {bytes(buf[pos:pos + 2])!r}'
        return _INCOMPLETE, f"{avail} of the {RECORD_HEADER_SIZE} bytes of a record header"
    magic, rtype, version, length, pcrc, hcrc = _REC.unpack_from(buf, pos)
    if magic != RECORD_MAGIC:
        return None, f'expected record magic "KM", got {magic!r}'
    if zlib.crc32(buf[pos:pos + 12]) != hcrc:
        return None, "record header checksum mismatch (expected CRC-32 of its first 12 bytes)"
    if length > MAX_PAYLOAD or length % 4:
        return None, f"impossible record length {length} (expected a multiple of 4, at most {MAX_PAYLOAD})"
    if avail < RECORD_HEADER_SIZE + length:
        return _INCOMPLETE, f"{avail - RECORD_HEADER_SIZE} of the {length} payload bytes of a record"
    start = pos + RECORD_HEADER_SIZE
    # A temporary memoryview: no copy, and released at once (a bytearray buffer may be resized later).
    if zlib.crc32(memoryview(buf)[start:start + length]) != pcrc:
        return None, f"record payload checksum mismatch (type {rtype}, {length} bytes)"
    return rtype, version, length


def _next_sound_record(buf, pos: int, end: int) -> int | None:
    """Offset of the first whole, checksum-valid record after ``pos``, or None."""
    find = buf.find if hasattr(buf, "find") else bytes(buf).find
    p = pos + 1
    while True:
        p = find(RECORD_MAGIC, p, end)
        if p < 0:
            return None
        status = _check_record(buf, p, end)
        if status[0] not in (None, _INCOMPLETE):
            return p
        p += 1


@dataclass
class _Scan:
    records: list            # (offset, type, version, payload start, payload end)
    truncated_at: int | None
    tail_reason: str = ""


def _scan(buf, name, strict: bool) -> _Scan:
    """Walk the framing of a whole file. Torn data with no sound record after it is the tail (a
    crash, or a cut): ignored unless ``strict``. Torn data followed by a sound record is corruption."""
    end = len(buf)
    pos = 0
    records = []
    while pos < end:
        status = _check_record(buf, pos, end)
        if status[0] is None or status[0] is _INCOMPLETE:
            reason = status[1]
            if status[0] is None:
                later = _next_sound_record(buf, pos, end)
                if later is not None:
                    raise TakeFormatError(name, pos, f"{reason}; the file holds sound records again from byte "
                                                     f"{later}, so this is corruption, not a torn tail")
                if pos == 0:
                    raise TakeFormatError(name, 0, f"not a kinect_mocap take: {reason}")
            if strict:
                raise TakeFormatError(name, pos, f"torn tail: {reason} (strict read)")
            return _Scan(records, pos, reason)
        rtype, version, length = status
        records.append((pos, rtype, version, pos + RECORD_HEADER_SIZE, pos + RECORD_HEADER_SIZE + length))
        pos += RECORD_HEADER_SIZE + length
    return _Scan(records, None)


@dataclass
class Take:
    header: TakeHeader
    frames: list[SkeletonFrame]
    truncated_at: int | None = None        # byte offset where a torn tail was ignored, or None
    images: list[ImageRecord] = field(default_factory=list)
    complete: bool = False                 # the writer closed cleanly (an end record is last)
    interrupted: str | None = None         # why the recorded stream was cut off (its recorder said so)
    file_size: int = 0                     # bytes in the file read

    def missing(self) -> str | None:
        """One sentence on what this take lacks (cut-off stream, torn tail, no end record), or None."""
        n = len(self.frames)
        secs = (self.frames[-1].timestamp_us - self.frames[0].timestamp_us) * 1e-6 if n > 1 else 0.0
        have = f"{n} complete frames ({secs:.2f} s)"
        if self.interrupted is not None:
            return f"recording was cut off: {self.interrupted}; {have} were recorded"
        if not self.file_size:      # not read from a take file (an imported format)
            return None
        if self.truncated_at is not None:
            lost = max(0, self.file_size - self.truncated_at)
            per = (self.truncated_at / n) if n else 0
            about = f", about {max(1, round(lost / per))} frames" if per and lost > per else ""
            return (f"take is truncated at byte {self.truncated_at} of {self.file_size} ({lost} bytes{about} "
                    f"unreadable) and has no end record: {have} read, the rest of the recording is missing")
        if not self.complete:
            return f"take has no end record (its writer did not close it): {have} read, the end may be missing"
        return None

    def __len__(self) -> int:
        return len(self.frames)

    def __repr__(self) -> str:   # the default would print every array of every frame
        return (f"Take(source={self.header.source!r}, frames={len(self.frames)}, images={len(self.images)}, "
                f"truncated_at={self.truncated_at}, complete={self.complete})")

    def user_ids(self) -> list[int]:
        return sorted({u.user_id for f in self.frames for u in f.users})

    def main_user(self) -> int | None:
        """The user tracked in the most frames (ties: the lowest id), or None when nobody is tracked."""
        counts: dict[int, int] = {}
        for f in self.frames:
            for u in f.users:
                if u.state == SKELETON_TRACKED:
                    counts[u.user_id] = counts.get(u.user_id, 0) + 1
        if not counts:
            return None
        return min(counts, key=lambda uid: (-counts[uid], uid))

    def to_track(self, user_id: int | None = None) -> JointTrack:
        """One performer as a dense ``JointTrack``: NaN / confidence 0 wherever that user is absent,
        not tracked, or a joint has confidence 0; time from the first frame's timestamp."""
        n = len(self.frames)
        if user_id is None and n:
            user_id = self.main_user()
            if user_id is None:
                raise ValueError(f"{self.header.source or 'take'}: no user is tracked in any of its {n} frames")
        uid = 0 if user_id is None else int(user_id)
        pos = np.full((n, JOINT_COUNT, 3), np.nan)
        conf = np.zeros((n, JOINT_COUNT))
        orient = None
        floor_p = np.full((n, 3), np.nan)
        floor_n = np.full((n, 3), np.nan)
        # Offsets from the first frame in Python integers (no overflow for any uint64 a damaged file
        # holds), then float64: exact to 2^53 us (285 years) of take.
        t0 = self.frames[0].timestamp_us if n else 0
        rel_us = np.fromiter((float(f.timestamp_us - t0) for f in self.frames), np.float64, n)
        index = np.fromiter((f.frame_index for f in self.frames), np.int64, n)
        seen = False
        # Damaged float bits (signalling NaNs) may trip the float32 -> float64 copy: such values
        # are masked as not seen below, the copy itself must not warn.
        with np.errstate(invalid="ignore", over="ignore"):
            for i, f in enumerate(self.frames):
                if f.floor_point_mm is not None and f.floor_normal is not None and f.floor_confidence > 0:
                    floor_p[i] = f.floor_point_mm
                    floor_n[i] = f.floor_normal
                u = f.user(uid)
                if u is None or u.state != SKELETON_TRACKED:
                    continue
                seen = True
                pos[i] = u.positions_mm
                conf[i] = u.confidence
                if u.orientations is not None:
                    if orient is None:
                        orient = np.full((n, JOINT_COUNT, 4), np.nan)
                    orient[i] = u.orientations
                    if u.orientation_confidence is not None:
                        orient[i][np.asarray(u.orientation_confidence) <= 0] = np.nan
        if n and not seen:
            raise ValueError(f"{self.header.source or 'take'}: user {uid} is not tracked in any frame "
                             f"(users present: {self.user_ids()})")
        # A position no depth camera can report (beyond 100 m) is not a measurement either.
        with np.errstate(invalid="ignore"):
            missing = ~((conf > 0) & np.isfinite(pos).all(axis=-1) & (np.abs(pos) <= 1e5).all(axis=-1))
        # Reported as seen yet NaN or beyond 100 m: a sample no sensor produces. Made unseen here, so
        # the bake's count of such joints (core.sensor_range) gets them from the meta, not the positions.
        impossible = missing & (conf > 0)
        pos[missing] = np.nan
        conf[missing] = 0.0
        if orient is not None:
            orient[missing] = np.nan
        has_floor = np.isfinite(floor_p).all(axis=1).any()
        time_s = rel_us * 1e-6
        h = self.header
        return JointTrack(time_s=time_s, frame_index=index, positions_mm=pos, confidence=conf,
                          orientations=orient, floor_point_mm=floor_p if has_floor else None,
                          floor_normal=floor_n if has_floor else None, mirrored=h.mirrored, user_id=uid,
                          source=h.source, meta={"nominal_fps": h.nominal_fps, "created_utc": h.created_utc,
                                                 "take_version": h.version, "extra": dict(h.extra),
                                                 "missing": self.missing(),
                                                 "impossible_joints": impossible})


def read_take(path, strict: bool = False, load_images: bool = False) -> Take:
    """Read a take file. A torn tail (the file stops inside a record, or ends in damaged bytes with
    no sound record after them) is ignored and reported in ``truncated_at``; ``strict=True`` raises
    on it instead. Damage followed by sound records always raises ``TakeFormatError``."""
    name = str(path)
    with open(path, "rb") as fh:
        buf = fh.read()
    return _read_buffer(buf, name, strict, load_images)


def _read_buffer(buf: bytes, name: str, strict: bool, load_images: bool) -> Take:
    scan = _scan(buf, name, strict)
    records = scan.records
    if not records:
        # Nothing whole yet: the writer died inside its header record.
        return Take(TakeHeader(source="", created_utc="", extra={"header_missing": True}), [],
                    scan.truncated_at if scan.truncated_at is not None else 0, file_size=len(buf))
    offset, rtype, version, a, b = records[0]
    if rtype != REC_HEADER:
        raise TakeFormatError(name, offset, f"expected the take header record (type {REC_HEADER}) first, "
                                            f"got record type {rtype}")
    header = _decode(rtype, version, bytes(buf[a:b]), name, offset)
    mv = memoryview(buf)   # zero-copy payload slices; each user's arrays are copied out of it
    frames, images = [], []
    complete = False
    interrupted = None
    decode_frame = _decode_frame
    frame_version = RECORD_VERSIONS[REC_FRAME]
    for offset, rtype, version, a, b in records[1:]:
        complete = False
        if rtype == REC_FRAME and version == frame_version:   # the hot path: no dispatch
            frames.append(decode_frame(mv[a:b], name, offset))
        elif rtype == REC_IMAGE and not load_images and version == RECORD_VERSIONS[REC_IMAGE]:
            continue
        elif rtype == REC_HEADER:
            raise TakeFormatError(name, offset, "unexpected second take header record (expected frames)")
        else:
            rec = _decode(rtype, version, mv[a:b], name, offset)
            if isinstance(rec, ImageRecord):
                images.append(rec)
            elif isinstance(rec, EndRecord):
                complete = True
            elif isinstance(rec, InterruptedRecord):
                interrupted = rec.reason
    return Take(header, frames, scan.truncated_at, images, complete and scan.truncated_at is None,
                interrupted=interrupted, file_size=len(buf))


class StreamDecoder:
    """Incremental decoder of a stream (a take arriving over a socket, in pieces split anywhere).

    ``feed(data)`` returns the records completed by ``data``: a ``TakeHeader`` first, then
    ``SkeletonFrame``, ``ImageRecord`` and ``EndRecord`` objects. Record types it does not know are
    skipped (counted in ``records_skipped``). Corruption raises ``TakeFormatError`` with the stream
    byte offset; the records decoded before it in the same call are on the error's
    ``partial_records``, and the decoder stays failed (every later ``feed`` raises the same error).
    """

    def __init__(self, name: str = "<stream>"):
        self.name = name
        self.header: TakeHeader | None = None
        self.error: TakeFormatError | None = None
        self.records_skipped = 0
        self.ended = False
        self._buf = bytearray()
        self._base = 0   # stream offset of _buf[0]

    @property
    def offset(self) -> int:
        """Stream bytes consumed so far (the offset of the next record)."""
        return self._base

    @property
    def pending_bytes(self) -> int:
        """Bytes of a record not yet complete."""
        return len(self._buf)

    def feed(self, data) -> list:
        if self.error is not None:
            raise self.error
        buf = self._buf
        buf += data
        out: list = []
        pos = 0
        end = len(buf)
        try:
            while pos < end:
                status = _check_record(buf, pos, end)
                if status[0] is _INCOMPLETE:
                    break
                if status[0] is None:
                    raise TakeFormatError(self.name, self._base + pos, status[1])
                rtype, version, length = status
                offset = self._base + pos
                if self.header is None and rtype != REC_HEADER:
                    raise TakeFormatError(self.name, offset, f"expected the take header record (type {REC_HEADER}) "
                                                             f"first, got record type {rtype}")
                if self.header is not None and rtype == REC_HEADER:
                    raise TakeFormatError(self.name, offset, "unexpected second take header record")
                start = pos + RECORD_HEADER_SIZE
                payload = bytes(memoryview(buf)[start:start + length])   # one copy; the view dies here
                rec = _decode(rtype, version, payload, self.name, offset)
                pos = start + length
                if rec is None:
                    self.records_skipped += 1
                    continue
                if isinstance(rec, TakeHeader):
                    self.header = rec
                elif isinstance(rec, EndRecord):
                    self.ended = True
                out.append(rec)
        except TakeFormatError as exc:
            exc.partial_records = out
            self.error = exc
            raise
        finally:
            del buf[:pos]
            self._base += pos
        return out


# ----------------------------------------------------------------------------------------------
# Writing

class TakeWriter:
    """Append-only, crash-safe take writer.

    Every record goes to the kernel in one ``write`` as soon as it is appended (a crash of this
    process loses nothing appended), and is fsynced every ``fsync_every`` frames and on close (a
    power cut loses at most that many). ``close()`` writes an end record so a reader can tell a
    clean close from a crash. A new take refuses to replace an existing file unless ``overwrite``.
    Thread-safe: a capture thread may append while another thread closes.
    """

    def __init__(self, path, header: TakeHeader | None = None, *, fsync_every: int = 30,
                 overwrite: bool = False, _fd: int | None = None, _frames: int = 0):
        self.path = Path(path)
        self.fsync_every = max(1, int(fsync_every))
        self.frames_written = _frames
        self.recovered_bytes = 0
        self._lock = threading.Lock()
        self._since_sync = 0
        self.closed = False
        if _fd is not None:
            self._fd = _fd
            self.header = header
            return
        if header is None:
            raise TypeError("TakeWriter needs a TakeHeader for a new take")
        if not header.created_utc:
            header = TakeHeader(header.version, header.source, header.mirrored, header.nominal_fps, utc_now(),
                                dict(header.extra))
        self.header = header
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        try:
            self._fd = os.open(self.path, flags, 0o644)
        except FileExistsError:
            raise FileExistsError(f"{self.path}: a take already exists there (use TakeWriter.append_to to "
                                  f"continue it, or overwrite=True to replace it)") from None
        self._write(encode_header(header))
        os.fsync(self._fd)

    @classmethod
    def append_to(cls, path, header: TakeHeader | None = None, *, fsync_every: int = 30) -> "TakeWriter":
        """Continue an existing take, e.g. one whose writer crashed: a torn tail (and the end record of
        a clean close) is cut off first, so the file stays a sequence of whole records. A take whose
        header never got written completely is restarted with ``header`` (required then). A missing
        file is created. Corruption in the middle raises ``TakeFormatError`` and changes nothing."""
        p = Path(path)
        if not p.exists():
            if header is None:
                raise FileNotFoundError(f"{p}: no take to append to (pass header= to create it)")
            return cls(p, header, fsync_every=fsync_every)
        with open(p, "rb") as fh:
            buf = fh.read()
        scan = _scan(buf, str(p), strict=False)
        records = scan.records
        keep = records[-1][4] if records else 0
        if records and records[-1][1] in (REC_END, REC_INTERRUPTED):
            keep = records[-1][0]
        frames = sum(1 for r in records if r[1] == REC_FRAME)
        existing = None
        if records:
            if records[0][1] != REC_HEADER:
                raise TakeFormatError(p, 0, "expected the take header record first")
            existing = _decode(REC_HEADER, records[0][2], buf[records[0][3]:records[0][4]], str(p), 0)
        elif header is None:
            raise TakeFormatError(p, 0, "no complete take header record to append after (the writer died while "
                                        "writing it): pass header= to restart the take")
        fd = os.open(p, os.O_WRONLY)
        try:
            os.ftruncate(fd, keep)
            os.lseek(fd, keep, os.SEEK_SET)
        except OSError:
            os.close(fd)
            raise
        writer = cls(p, existing, fsync_every=fsync_every, _fd=fd, _frames=frames)
        writer.recovered_bytes = len(buf) - keep
        if existing is None:
            writer.header = header if header.created_utc else TakeHeader(
                header.version, header.source, header.mirrored, header.nominal_fps, utc_now(), dict(header.extra))
            writer._write(encode_header(writer.header))
        os.fsync(fd)
        return writer

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]

    def append(self, frame: SkeletonFrame) -> None:
        self.append_record(encode_frame(frame), _is_frame=True)

    def append_image(self, kind: str, width: int, height: int, timestamp_us: int, pixels) -> None:
        self.append_record(encode_image(kind, width, height, timestamp_us, pixels))

    def append_record(self, record: bytes, _is_frame: bool = False) -> None:
        """Append an already-encoded record (as received from a stream)."""
        with self._lock:
            if self.closed:
                raise ValueError(f"{self.path}: take writer is closed")
            self._write(record)
            if _is_frame:
                self.frames_written += 1
                self._since_sync += 1
                if self._since_sync >= self.fsync_every:
                    os.fsync(self._fd)
                    self._since_sync = 0

    def flush(self) -> None:
        with self._lock:
            if not self.closed:
                os.fsync(self._fd)
                self._since_sync = 0

    def close(self, interrupted: str | None = None) -> None:
        """Finish the take: an end record, or, when the recorded stream was cut off, an
        interrupted record saying why (``interrupted``), so the take never reads as complete."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            try:
                self._write(encode_end(self.frames_written) if interrupted is None
                            else encode_interrupted(self.frames_written, interrupted))
                os.fsync(self._fd)
            finally:
                os.close(self._fd)

    def __del__(self) -> None:
        # Forgotten without close(): release the descriptor but write no end record, so the take
        # reads as not cleanly closed (which it was not). Everything appended is already written.
        if not getattr(self, "closed", True) and hasattr(self, "_fd"):
            self.closed = True
            try:
                os.close(self._fd)
            except OSError:
                pass

    def __enter__(self) -> "TakeWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def stream_order(frames, images) -> list[tuple[bool, int]]:
    """(is_frame, index) in the order to write or send: frames in their own order, each image just
    before the first frame not older than it."""
    order = sorted(range(len(images)), key=lambda i: images[i].timestamp_us)
    out: list[tuple[bool, int]] = []
    k = 0
    for i, f in enumerate(frames):
        while k < len(order) and images[order[k]].timestamp_us <= f.timestamp_us:
            out.append((False, order[k]))
            k += 1
        out.append((True, i))
    out.extend((False, j) for j in order[k:])
    return out


def write_take(path, take_or_frames, header: TakeHeader | None = None) -> Path:
    """Write a whole take atomically: a temporary file beside ``path``, fsynced, then renamed over it,
    so ``path`` is never a half file."""
    if isinstance(take_or_frames, Take):
        frames, images = take_or_frames.frames, take_or_frames.images
        header = header or take_or_frames.header
    else:
        frames, images = list(take_or_frames), []
        if header is None:
            raise TypeError("write_take needs a header when given frames")
    if not header.created_utc:
        header = TakeHeader(header.version, header.source, header.mirrored, header.nominal_fps, utc_now(),
                            dict(header.extra))
    path = Path(path)
    with atomic_open(path, "wb") as fh:
        fh.write(encode_header(header))
        for is_frame, i in stream_order(frames, images):
            if is_frame:
                fh.write(encode_frame(frames[i]))
            else:
                im = images[i]
                fh.write(encode_image(im.kind, im.width, im.height, im.timestamp_us, im.pixels))
        fh.write(encode_end(len(frames)))
    return path


def _json_safe(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        try:
            json.dumps(v, allow_nan=False)
        except (TypeError, ValueError):
            continue
        out[str(k)] = v
    return out


def take_from_track(track: JointTrack, header: TakeHeader | None = None) -> Take:
    """A one-user take from a ``JointTrack``. Frames where no joint is valid carry no user."""
    if header is None:
        meta = dict(track.meta)
        extra = meta.pop("extra", {}) if isinstance(meta.get("extra"), dict) else {}
        header = TakeHeader(FORMAT_VERSION, track.source, track.mirrored,
                            float(meta.get("nominal_fps", track.frame_rate)), utc_now(), _json_safe(extra))
    n = len(track)
    valid = track.valid
    pos = np.where(valid[..., None], track.positions_mm, np.nan).astype(np.float32)
    conf = np.where(valid, track.confidence, 0.0).astype(np.float32)
    ts = np.rint(np.asarray(track.time_s, float) * 1e6).astype(np.int64)
    orient = oconf = None
    if track.orientations is not None:
        orient = np.asarray(track.orientations, np.float32)
        oconf = np.isfinite(orient).all(axis=-1).astype(np.float32)
    fp, fn = track.floor_point_mm, track.floor_normal
    has_floor = None
    if fp is not None and fn is not None:
        has_floor = np.isfinite(fp).all(axis=1) & np.isfinite(fn).all(axis=1)
    frames = []
    for i in range(n):
        users = []
        if valid[i].any():
            users.append(UserSkeleton(int(track.user_id), SKELETON_TRACKED, pos[i], conf[i],
                                      None if orient is None else orient[i], None if oconf is None else oconf[i]))
        if has_floor is not None and has_floor[i]:
            frames.append(SkeletonFrame(int(ts[i]), int(track.frame_index[i]), users,
                                        np.asarray(fp[i], np.float32), np.asarray(fn[i], np.float32), 1.0))
        else:
            frames.append(SkeletonFrame(int(ts[i]), int(track.frame_index[i]), users))
    return Take(header, frames)

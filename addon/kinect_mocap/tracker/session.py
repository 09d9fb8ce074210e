"""Run a frame source through the PoseTracker into the project's take/stream records, as the native helper
sends them: a header (``extra`` names the tracker, its model and settings), one skeleton frame record per
tracked source frame (the locked performer as user ``id`` in state TRACKED, or no user when nobody is seen),
the floor where depth (or, monocular, the feet) shows one, depth and colour previews, and an end record.
No bpy.
"""
from __future__ import annotations

import os
import socket
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ..core.take import (SKELETON_TRACKED, SkeletonFrame, TakeHeader, TakeWriter, UserSkeleton, encode_end,
                         encode_frame, encode_header, encode_image, utc_now)
from .pose import Intrinsics, PoseEstimate, back_project

FLOOR_EVERY = 15                 # frames between floor fits (the floor does not move)
FLOOR_INLIER_MM = 25.0


@dataclass
class Summary:
    source_frames: int = 0       # frames the source delivered to us
    tracked: int = 0             # of those, run through the tracker (a record each)
    with_performer: int = 0
    skipped: int = 0             # --every K: frames deliberately left out
    dropped: int = 0             # frames the source had and we never got (a live source, a slow reader)
    latencies_ms: list = field(default_factory=list)
    track_ms: list = field(default_factory=list)

    def line(self) -> str:
        lat = (f", latency median {np.median(self.latencies_ms):.1f} ms" if self.latencies_ms else "")
        return (f"{self.tracked} frames tracked ({self.with_performer} with the performer), {self.skipped} skipped, "
                f"{self.dropped} dropped by the source{lat}")


def floor_from_depth(depth_mm: np.ndarray, intr: Intrinsics, exclude_box=None, rng=None, samples: int = 1500,
                     iterations: int = 80):
    """RANSAC plane through the depth pixels of the lower half of the image (the performer's box left out),
    with a roughly upward normal (within 40 degrees of sensor +Y). Returns (point (3,), normal (3,),
    confidence = inlier share of the samples) or None."""
    rng = rng or np.random.default_rng(0)
    h, w = depth_mm.shape
    ys, xs = np.nonzero(depth_mm[h // 2:] > 0)
    ys = ys + h // 2
    if exclude_box is not None:
        (x0, y0), (x1, y1) = exclude_box
        keep = ~((xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1 - 0.05 * (y1 - y0)))
        xs, ys = xs[keep], ys[keep]
    if len(xs) < 50:
        return None
    pick = rng.choice(len(xs), size=min(samples, len(xs)), replace=False)
    px = np.c_[xs[pick], ys[pick]].astype(float)
    p = back_project(px, depth_mm[ys[pick], xs[pick]].astype(float), intr)
    best, best_n = None, 0
    for _ in range(iterations):
        a, b, c = p[rng.choice(len(p), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-6:
            continue
        n /= norm
        if n[1] < 0:
            n = -n
        if n[1] < np.cos(np.radians(40)):
            continue
        inl = np.abs((p - a) @ n) < FLOOR_INLIER_MM
        if inl.sum() > best_n:
            best, best_n = inl, int(inl.sum())
    if best is None or best_n < 30:
        return None
    q = p[best]
    centre = q.mean(0)
    n = np.linalg.svd(q - centre)[2][-1]
    if n[1] < 0:
        n = -n
    return centre, n, float(min(1.0, best_n / len(p) * 2))


def preview(img: np.ndarray, width: int) -> np.ndarray:
    """Nearest-pixel downsampling to ``width`` (never upsampled), so depth edges stay real distances."""
    h, w = img.shape[:2]
    if width <= 0 or width >= w:
        return np.ascontiguousarray(img)
    out_h = max(1, int(round(h * width / w)))
    rows = (np.arange(out_h) * h / out_h).astype(int)
    cols = (np.arange(width) * w / width).astype(int)
    return np.ascontiguousarray(img[rows][:, cols])


def estimate_to_frame(est: PoseEstimate, user_id: int, index: int, timestamp_s: float, floor) -> SkeletonFrame:
    users = []
    if est.detected:
        pos = np.where(np.isfinite(est.joints_mm), est.joints_mm, np.nan).astype(np.float32)
        users.append(UserSkeleton(int(user_id), SKELETON_TRACKED, pos, est.confidence.astype(np.float32)))
    f = SkeletonFrame(int(round(timestamp_s * 1e6)), int(index), users)
    if floor is not None:
        f.floor_point_mm = np.asarray(floor[0], np.float32)
        f.floor_normal = np.asarray(floor[1], np.float32)
        f.floor_confidence = float(floor[2])
    return f


class StreamServer:
    """One client on ``host:port`` (0: a free port), like the native helper's: ``wait_client()`` then ``send()``."""

    def __init__(self, host: str, port: int):
        self._listener = socket.create_server((host, port))
        self.host, self.port = self._listener.getsockname()[:2]
        self.conn: socket.socket | None = None
        self.gone = False

    def wait_client(self, stop: threading.Event) -> bool:
        self._listener.settimeout(0.2)
        while not stop.is_set():
            try:
                self.conn, _ = self._listener.accept()
                self.conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                return True
            except socket.timeout:
                continue
        return False

    def send(self, data: bytes) -> bool:
        if self.conn is None or self.gone:
            return False
        try:
            self.conn.sendall(data)
            return True
        except OSError:
            self.gone = True
            return False

    def close(self) -> None:
        if self.conn is not None:
            try:
                self.conn.shutdown(socket.SHUT_WR)
            except OSError:
                pass
            self.conn.close()
        self._listener.close()


class TrackSession:
    """source -> tracker -> (take file and/or one stream client). ``run()`` returns a Summary; every frame
    already tracked is in the take even when the source fails part way (the error is re-raised after the
    take is closed)."""

    def __init__(self, source, tracker, *, writer: TakeWriter | None = None, server: StreamServer | None = None,
                 max_frames: int | None = None, every: int = 1, preview_every: int = 3, preview_width: int = 160,
                 progress=None, stop: threading.Event | None = None, heartbeat=None):
        self.source, self.tracker = source, tracker
        self.writer, self.server = writer, server
        self.max_frames = max_frames
        self.every = max(1, int(every))
        self.preview_every = int(preview_every)
        self.preview_width = int(preview_width)
        self.progress = progress
        self.stop = stop or threading.Event()
        self.heartbeat = heartbeat or (lambda: None)
        self.summary = Summary()
        self._floor = None
        self._rng = np.random.default_rng(0)

    def header(self) -> TakeHeader:
        extra = {"tracker": self.tracker.settings(), **self.source.extra(),
                 "every": self.every, "preview_every": self.preview_every, "preview_width": self.preview_width}
        return TakeHeader(source=self.source.description, mirrored=bool(self.source.mirrored),
                          nominal_fps=float(self.source.nominal_fps) / self.every, created_utc=utc_now(), extra=extra)

    def _emit(self, record: bytes, frame: SkeletonFrame | None = None, image=None) -> None:
        if self.writer is not None:
            if frame is not None:
                self.writer.append(frame)
            elif image is not None:
                self.writer.append_image(*image)
        if self.server is not None and not self.server.send(record):
            self.stop.set()     # the client went away: stop, as the helper does

    def run(self) -> Summary:
        s = self.summary
        n = 0
        try:
            for frame in self.source.frames():
                self.heartbeat()
                s.source_frames += 1
                if (s.source_frames - 1) % self.every:
                    s.skipped += 1
                    continue
                t0 = time.perf_counter()
                est = self.tracker.process(frame.rgb, frame.depth_mm, frame.timestamp_s)
                s.track_ms.append((time.perf_counter() - t0) * 1000)
                floor = self._update_floor(frame, est)
                rec = estimate_to_frame(est, self.tracker.user_id, frame.index, frame.timestamp_s, floor)
                self._emit(encode_frame(rec), frame=rec)
                s.latencies_ms.append((time.perf_counter() - frame.arrival_s) * 1000)
                s.tracked += 1
                s.with_performer += bool(est.detected)
                if self.preview_every > 0 and (n % self.preview_every) == 0:
                    self._previews(frame)
                n += 1
                if self.progress is not None:
                    self.progress(s)
                if self.stop.is_set() or (self.max_frames is not None and s.tracked >= self.max_frames):
                    break
        finally:
            s.dropped = int(getattr(self.source, "dropped", 0))
        return s

    def _previews(self, frame) -> None:
        ts = int(round(frame.timestamp_s * 1e6))
        if frame.depth_mm is not None:
            d = preview(frame.depth_mm, self.preview_width)
            self._emit(encode_image("depth", d.shape[1], d.shape[0], ts, d), image=("depth", d.shape[1], d.shape[0], ts, d))
        c = preview(frame.rgb, self.preview_width)
        self._emit(encode_image("color", c.shape[1], c.shape[0], ts, c), image=("color", c.shape[1], c.shape[0], ts, c))

    def _update_floor(self, frame, est):
        if frame.depth_mm is None:
            fl = getattr(self.tracker, "floor", None)
            return None if fl is None else (fl[0], fl[1], 0.5)
        if self._floor is None or self.summary.tracked % FLOOR_EVERY == 0:
            h, w = frame.depth_mm.shape
            intr = self.tracker._intrinsics_for(w, h)
            box = None
            px = est.mediapipe.landmarks_px
            if est.mediapipe.detected and np.isfinite(px).all():
                box = (px.min(0) - 15, px.max(0) + 15)
            fl = floor_from_depth(frame.depth_mm, intr, box, self._rng)
            if fl is not None:
                self._floor = fl
        return self._floor


def watchdog(heartbeat_age, stall_timeout_s: float, on_stall, parent_pid: int | None, on_parent_gone,
             stop: threading.Event) -> threading.Thread:
    """A thread that calls ``on_stall()`` when ``heartbeat_age()`` exceeds ``stall_timeout_s`` (a driver or the
    model blocked) and ``on_parent_gone()`` when ``parent_pid`` is no longer alive."""
    def run():
        while not stop.wait(0.25):
            if parent_pid and not _alive(parent_pid):
                on_parent_gone()
                return
            if heartbeat_age() > stall_timeout_s:
                on_stall()
                return
    t = threading.Thread(target=run, name="track-watchdog", daemon=True)
    t.start()
    return t


def _alive(pid: int) -> bool:
    if os.getppid() == pid:
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return os.getppid() != 1 or pid == 1

"""The state of a live capture session, as the panel shows it: no bpy, thread-safe.

The stream client's reader thread calls :meth:`SessionStats.on_frame` for every frame it receives
(after recording it), so the counts are those of the stream and the take, whatever the UI skips;
the UI thread calls :meth:`SessionStats.on_applied` when it poses an armature with a frame, and
reads :meth:`SessionStats.snapshot` to draw.

Latency runs from the frame's timestamp to the pose applied. The sensor's clock is not this
machine's, so its offset is estimated as the smallest (arrival - timestamp) seen in the stream: the
latency is counted from the earliest moment a frame could have been delivered, and includes the
transport's jitter, the wait for the UI's tick and the solve.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field

from ..core.take import SKELETON_CALIBRATING, SKELETON_NONE, SKELETON_TRACKED

WINDOW_S = 5.0        # "over the last seconds": the window of fps and latency figures
LOST_AFTER_S = 1.0    # a user absent from the stream this long (stream time) is shown as lost

_STATE_NAMES = {SKELETON_NONE: "seen, not tracked", SKELETON_CALIBRATING: "calibrating",
                SKELETON_TRACKED: "tracked"}


def skeleton_state_name(state: int) -> str:
    """NiTE's skeleton state as a word: 3..7 are NiTE's calibration errors."""
    return _STATE_NAMES.get(int(state), f"calibration error {int(state)}")


@dataclass
class UserStatus:
    user_id: int
    state: str              # tracked / calibrating / seen, not tracked / calibration error N / lost
    frames_tracked: int     # frames of the stream in which this user was tracked
    first_seen_s: float     # stream time (s from the first frame) the user appeared
    present: bool           # in the newest frame


@dataclass
class SessionStatus:
    """One consistent reading of the session, for the panel and for reports."""
    state: str = "connecting"
    frames_received: int = 0
    frames_recorded: int = 0
    frames_dropped: int = 0        # frame indices missing from the stream (the source dropped them)
    frames_applied: int = 0        # frames whose pose reached an armature
    stream_fps: float = 0.0        # frames arriving per second, over the window
    source_fps: float = 0.0        # the frames' own rate, from their timestamps, over the window
    latency_median_ms: float | None = None
    latency_worst_ms: float | None = None
    latency_samples: int = 0
    users: list[UserStatus] = field(default_factory=list)
    calibration: str = ""          # what calibration waits for ("" when nobody is calibrating)
    take_path: str = ""
    take_frames: int = 0
    take_duration_s: float = 0.0
    unseen_joints: int = 0         # joint samples the live path treated as unseen (core.sensor_range)

    def lines(self) -> list[str]:
        """The panel's lines, each short enough for the sidebar."""
        out = [f"Stream: {self.stream_fps:.1f} fps (source {self.source_fps:.1f}), {self.frames_received} frames, "
               f"{self.frames_dropped} dropped"]
        if self.latency_median_ms is not None:
            out.append(f"Latency: median {self.latency_median_ms:.0f} ms, worst {self.latency_worst_ms:.0f} ms "
                       f"(last {WINDOW_S:.0f} s)")
        else:
            out.append("Latency: no pose applied yet")
        for u in self.users:
            out.append(f"User {u.user_id}: {u.state}, {u.frames_tracked} frames tracked")
        if self.calibration:
            out.append(f"Calibration: {self.calibration}")
        if self.unseen_joints:
            out.append(f"Unseen: {self.unseen_joints} joint samples treated as unseen (behind the sensor, "
                       f"beyond 8 m or NaN)")
        if self.take_path:
            out.append(f"Recording: {self.take_frames} frames, {self.take_duration_s:.1f} s")
        return out


class SessionStats:
    """Counts, rates and latencies of one capture session (see the module's docstring)."""

    def __init__(self, window_s: float = WINDOW_S, clock=time.monotonic):
        self.window_s = float(window_s)
        self.clock = clock
        self._lock = threading.Lock()
        self.state = "connecting"
        self.take_path = ""
        self.frames_received = 0
        self.frames_recorded = 0
        self.frames_dropped = 0
        self.frames_applied = 0
        self._last_index: int | None = None
        self._first_ts: int | None = None
        self._newest_ts: int | None = None
        self._take_first_ts: int | None = None
        self._take_last_ts: int | None = None
        self._offset_s: float | None = None       # min(arrival - timestamp): the clocks' offset
        self._arrivals: deque = deque()           # (arrival, timestamp_us) within the window
        self._latencies: deque = deque()          # (applied at, latency s) within the window
        self._users: dict[int, dict] = {}
        self._calibration: dict[int, str] = {}
        self.calibration_hook = None              # callable() -> str | None: another calibration's word
        self._unseen = 0                          # joint samples the live paths made unseen

    # -- the reader thread ------------------------------------------------------------------------
    def on_frame(self, frame, arrival: float | None = None, recorded: bool = False) -> None:
        now = self.clock() if arrival is None else arrival
        ts = int(frame.timestamp_us)
        with self._lock:
            self.frames_received += 1
            if self._first_ts is None:
                self._first_ts = ts
            if recorded:
                self.frames_recorded += 1
                if self._take_first_ts is None:
                    self._take_first_ts = ts
                self._take_last_ts = ts
            idx = int(frame.frame_index)
            if self._last_index is not None and idx > self._last_index + 1:
                self.frames_dropped += idx - self._last_index - 1
            self._last_index = idx if self._last_index is None else max(idx, self._last_index)
            self._newest_ts = ts if self._newest_ts is None else max(ts, self._newest_ts)
            offset = now - ts * 1e-6
            if self._offset_s is None or offset < self._offset_s:
                self._offset_s = offset
            self._arrivals.append((now, ts))
            self._prune(self._arrivals, now)
            present = set()
            for u in frame.users:
                present.add(u.user_id)
                rec = self._users.get(u.user_id)
                if rec is None:
                    rec = self._users[u.user_id] = {"tracked": 0, "first_ts": ts}
                rec["state"] = int(u.state)
                rec["last_ts"] = ts
                rec["present"] = True
                rec["tracked"] += u.state == SKELETON_TRACKED
            for uid, rec in self._users.items():
                if uid not in present:
                    rec["present"] = False

    def _prune(self, window: deque, now: float) -> None:
        while window and now - window[0][0] > self.window_s:
            window.popleft()

    # -- the UI thread ----------------------------------------------------------------------------
    def on_applied(self, timestamp_us: int, now: float | None = None) -> float | None:
        """A pose from the frame stamped ``timestamp_us`` reached an armature; its latency (s)."""
        now = self.clock() if now is None else now
        with self._lock:
            self.frames_applied += 1
            if self._offset_s is None:
                return None
            latency = max(0.0, now - (timestamp_us * 1e-6 + self._offset_s))
            self._latencies.append((now, latency))
            self._prune(self._latencies, now)
            return latency

    def set_calibration(self, user_id: int, waiting_for: str | None) -> None:
        """What calibrating ``user_id`` waits for, or None once it is done."""
        with self._lock:
            if waiting_for:
                self._calibration[user_id] = waiting_for
            else:
                self._calibration.pop(user_id, None)

    def add_unseen(self, count: int) -> None:
        """``count`` more impossible joint samples a live path has made unseen (core.sensor_range)."""
        with self._lock:
            self._unseen += int(count)

    def snapshot(self, now: float | None = None) -> SessionStatus:
        now = self.clock() if now is None else now
        with self._lock:
            self._prune(self._arrivals, now)
            self._prune(self._latencies, now)
            arrivals = list(self._arrivals)
            lat = sorted(x for _, x in self._latencies)
            stream_fps = source_fps = 0.0
            if len(arrivals) >= 2:
                span = arrivals[-1][0] - arrivals[0][0]
                stream_fps = (len(arrivals) - 1) / span if span > 0 else 0.0
                ts_span = (arrivals[-1][1] - arrivals[0][1]) * 1e-6
                source_fps = (len(arrivals) - 1) / ts_span if ts_span > 0 else 0.0
            users = []
            for uid in sorted(self._users):
                rec = self._users[uid]
                state = skeleton_state_name(rec["state"]) if rec["present"] else "lost"
                if not rec["present"] and (self._newest_ts - rec["last_ts"]) * 1e-6 < LOST_AFTER_S:
                    state = f"{skeleton_state_name(rec['state'])} (not in the last frame)"
                users.append(UserStatus(uid, state, rec["tracked"], (rec["first_ts"] - self._first_ts) * 1e-6,
                                        rec["present"]))
            calibration = "; ".join(f"user {uid}: {why}" for uid, why in sorted(self._calibration.items()))
            hook = self.calibration_hook
            take_duration = 0.0
            if self._take_first_ts is not None:
                take_duration = (self._take_last_ts - self._take_first_ts) * 1e-6
            status = SessionStatus(
                state=self.state, frames_received=self.frames_received, frames_recorded=self.frames_recorded,
                frames_dropped=self.frames_dropped, frames_applied=self.frames_applied, stream_fps=stream_fps,
                source_fps=source_fps, latency_median_ms=1000 * _median(lat) if lat else None,
                latency_worst_ms=1000 * lat[-1] if lat else None, latency_samples=len(lat), users=users,
                calibration=calibration, take_path=self.take_path, take_frames=self.frames_recorded,
                take_duration_s=take_duration, unseen_joints=self._unseen)
        if hook is not None:
            # Another calibration (helper 8's) may say what it waits for; it wins over ours.
            try:
                said = hook()
            except Exception as exc:   # a status hook must never break the capture
                said = f"calibration status unavailable ({type(exc).__name__})"
            if said:
                status.calibration = str(said)
        return status


def _median(sorted_values: list[float]) -> float:
    n = len(sorted_values)
    mid = n // 2
    return sorted_values[mid] if n % 2 else 0.5 * (sorted_values[mid - 1] + sorted_values[mid])

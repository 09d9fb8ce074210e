"""The takes in a record folder: duration, frames, users and whether each closed cleanly. No bpy.

Each take is read once per (size, mtime): a folder of long takes is listed again at the cost of a
``stat`` per file.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

from ..core.take import SKELETON_TRACKED, TAKE_SUFFIX, TakeFormatError, read_take


@dataclass(frozen=True)
class TakeSummary:
    path: Path
    frames: int
    duration_s: float
    users: tuple[int, ...]        # every user tracked in at least one frame
    complete: bool                # closed cleanly (an end record), not cut off by a crash or kill
    error: str = ""               # why it could not be read ("" when it could)

    @property
    def users_text(self) -> str:
        if not self.users:
            return "nobody tracked"
        return ("user " if len(self.users) == 1 else "users ") + ", ".join(map(str, self.users))

    @property
    def label(self) -> str:
        if self.error:
            return f"{self.path.name}: unreadable ({self.error})"
        cut = "" if self.complete else ", cut off"
        return f"{self.path.name}: {self.duration_s:.1f} s, {self.frames} frames, {self.users_text}{cut}"


_cache: dict[tuple[str, int, int], TakeSummary] = {}
_lock = threading.Lock()


def summarize(path) -> TakeSummary:
    p = Path(path)
    st = p.stat()
    key = (str(p.resolve()), st.st_size, st.st_mtime_ns)
    with _lock:
        hit = _cache.get(key)
    if hit is not None:
        return hit
    try:
        take = read_take(p)
    except (TakeFormatError, OSError) as exc:
        summary = TakeSummary(p, 0, 0.0, (), False, str(exc).replace(str(p) + ": ", ""))
    else:
        frames = take.frames
        users = sorted({u.user_id for f in frames for u in f.users if u.state == SKELETON_TRACKED})
        duration = (frames[-1].timestamp_us - frames[0].timestamp_us) * 1e-6 if len(frames) > 1 else 0.0
        summary = TakeSummary(p, len(frames), duration, tuple(users), take.complete)
    with _lock:
        _cache[key] = summary
    return summary


def list_takes(folder) -> list[TakeSummary]:
    """Every take (``*.kmt``) in ``folder``, newest first; an absent folder has none."""
    d = Path(folder)
    if not d.is_dir():
        return []
    paths = [p for p in d.iterdir() if p.suffix.lower() == TAKE_SUFFIX and p.is_file()]
    paths.sort(key=lambda p: (p.stat().st_mtime_ns, p.name), reverse=True)
    out = []
    for p in paths:
        try:
            out.append(summarize(p))
        except OSError:
            continue   # deleted while listing
    return out

"""``kinect-mocap track SOURCE [--out TAKE.kmt] [--port N] [--max-frames N] [--every K]``: the tracker in its
own process (also ``python -m kinect_mocap.tracker``, which is what the add-on launches). No bpy.

With ``--port`` it prints ``LISTENING <host> <port>`` on stdout once the source is open (as the native helper
does), waits for one client and streams to it; with ``--out`` it writes the take as it goes; both may be given.
Progress and the final summary go to stderr. Exit codes: ``sources.EXIT_MEANINGS``.
"""
from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time
from pathlib import Path

from . import sources
from .pose import DEFAULT_MONOCULAR_HFOV_DEG

HELP = "track a performer with the open tracker (MediaPipe, lifted by depth) into a take or a stream"
PROG = "kinect-mocap track"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", metavar="SOURCE",
                   help="an OpenNI2 device URI or 'any', an .oni recording, a webcam index, a video file, "
                        "or a TUM RGB-D folder")
    p.add_argument("--out", metavar="TAKE.kmt", help="write the take here (refuses to replace a file)")
    p.add_argument("--port", type=int, help="stream to one client on this port (0: a free one)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (keep it on loopback)")
    p.add_argument("--max-frames", type=int, metavar="N", help="stop after N tracked frames")
    p.add_argument("--every", type=int, default=1, metavar="K", help="track every K-th source frame (default 1)")
    p.add_argument("--speed", type=float, default=None, metavar="S",
                   help="an .oni recording's playback speed (default 1: OpenNI2 plays recordings in real time, so "
                        "a tracker slower than the recording drops frames; 0.25 plays it at a quarter)")
    p.add_argument("--monocular", action="store_true", help="ignore depth even where the source has it")
    p.add_argument("--hfov", type=float, default=None, metavar="DEG",
                   help=f"horizontal field of view of a camera without known intrinsics (webcam, video); "
                        f"default {DEFAULT_MONOCULAR_HFOV_DEG:g}")
    p.add_argument("--preview-every", type=int, default=3, metavar="K",
                   help="a depth and colour preview every K tracked frames (0: none; default 3)")
    p.add_argument("--preview-width", type=int, default=160, metavar="W", help="preview width (default 160)")
    p.add_argument("--stall-timeout", type=float, default=10.0, metavar="S",
                   help="give up when the source or the model blocks this long (default 10; exit 8)")
    p.add_argument("--parent-pid", type=int, default=0, help="stop cleanly when that process is gone")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines")


def _say(msg: str) -> None:
    print(f"{PROG}: {msg}", file=sys.stderr, flush=True)


def _bad_option(args) -> str | None:
    """The first option out of its range, said as one line; None when all are usable. (A NaN field of view
    used to end in a traceback when the header was written; a port above 65535 in one from bind().)"""
    if args.hfov is not None and not (math.isfinite(args.hfov) and 0 < args.hfov < 180):
        return f"--hfov {args.hfov:g}: a horizontal field of view is between 0 and 180 degrees"
    if args.port is not None and not 0 <= args.port <= 65535:
        return f"--port {args.port}: a TCP port is 0..65535 (0: a free one)"
    if not (math.isfinite(args.stall_timeout) and args.stall_timeout > 0):
        return f"--stall-timeout {args.stall_timeout:g}: must be a positive number of seconds"
    if args.preview_every < 0:
        return f"--preview-every {args.preview_every}: must be 0 (no previews) or more"
    if args.preview_width < 1:
        return f"--preview-width {args.preview_width}: must be at least 1 pixel"
    if args.speed is not None:
        if not args.source.lower().endswith(".oni"):
            return f"--speed: only for an .oni recording (SOURCE is {args.source})"
        if not (math.isfinite(args.speed) and 0 < args.speed <= 10):
            return f"--speed {args.speed:g}: a playback speed is above 0 and at most 10"
    return None


def run(args) -> int:
    if args.out is None and args.port is None:
        _say("error: give --out TAKE.kmt, --port N, or both")
        return sources.EXIT_USAGE
    if args.every < 1 or (args.max_frames is not None and args.max_frames < 1):
        _say("error: --every and --max-frames must be at least 1")
        return sources.EXIT_USAGE
    bad = _bad_option(args)
    if bad:
        _say(f"error: {bad}")
        return sources.EXIT_USAGE
    out = Path(args.out) if args.out else None
    if out is not None and out.exists():
        _say(f"error: {out}: already exists (a take is never replaced)")
        return sources.EXIT_USAGE
    if out is not None and not out.parent.is_dir():
        _say(f"error: {out.parent}: no such folder for --out")
        return sources.EXIT_USAGE
    if out is not None:
        # Checked before the camera is opened and the model loaded, as bake checks its outputs.
        import tempfile
        try:
            with tempfile.NamedTemporaryFile(dir=out.parent, prefix=f".{out.name}.", suffix=".probe"):
                pass
        except OSError as exc:
            _say(f"error: {out}: cannot be written ({exc.strerror or exc})")
            return sources.EXIT_USAGE
    from .session import StreamServer, TrackSession, watchdog
    server = None
    if args.port is not None:
        # Bound first: a busy port is one line at once, not after opening the camera and loading the model.
        try:
            server = StreamServer(args.host, args.port)
        except OSError as exc:
            _say(f"error: cannot listen on {args.host}:{args.port} ({exc.strerror or exc})")
            return sources.EXIT_PORT_IN_USE
    try:
        src = sources.open_source(args.source, oni_speed=args.speed or 1.0)
    except sources.SourceError as exc:
        _say(f"error: {exc}")
        if server is not None:
            server.close()
        return exc.code
    from .pose import PoseTracker, TrackerUnavailable
    intr = None if args.monocular or not src.has_depth else src.intrinsics
    opts = {}
    if args.hfov is not None:
        opts["monocular_hfov_deg"] = args.hfov
    elif src.intrinsics is not None and intr is None:
        # A source with known intrinsics tracked without depth keeps its field of view.
        opts["monocular_hfov_deg"] = math.degrees(2 * math.atan(src.intrinsics.width / 2 / src.intrinsics.fx))
    try:
        tracker = PoseTracker(intr, **opts)
    except TrackerUnavailable as exc:
        _say(f"error: {exc}")
        if server is not None:
            server.close()
        src.close()
        return sources.EXIT_NO_TRACKER

    from ..core.take import TakeWriter, encode_end, encode_header

    stop = threading.Event()
    beat = [time.monotonic()]
    total = getattr(src, "frame_count", 0) or len(getattr(src, "pairs", ())) or None
    last = [0.0]
    started = time.monotonic()

    def progress(s):
        beat[0] = time.monotonic()
        if args.quiet or beat[0] - last[0] < 1.0:
            return
        last[0] = beat[0]
        fps = s.tracked / max(beat[0] - started, 1e-6)
        pct = f" {100 * s.source_frames / total:3.0f}%" if total else ""
        _say(f"{s.tracked} frames tracked{pct} ({fps:.1f} fps, {s.with_performer} with the performer)")

    def on_signal(signum, _frame):
        stop.set()
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    session = None
    writer = None

    def finish_take(failure: str | None = None):
        # A take the source's failure cut short says so (Take.complete False, Take.interrupted the reason),
        # as a recorder's does when its stream is cut off; it keeps every frame tracked and still bakes.
        if writer is not None and not writer.closed:
            try:
                writer.close(interrupted=failure)
            except OSError:
                pass        # a full disk: the frames written stay; the take then reads as not closed cleanly

    def stall():
        why = f"no progress for {args.stall_timeout:g} s (a driver or the model blocked)"
        _say(f"error: {why}: stopping; "
             f"the take keeps the {session.summary.tracked if session else 0} frames tracked")
        try:
            finish_take(why)
        finally:
            import os
            os._exit(sources.EXIT_RUNTIME)

    def parent_gone():
        _say(f"parent process {args.parent_pid} exited: stopping")
        stop.set()

    dog_stop = threading.Event()
    # Loading the model and waiting for a client are not stalls: the watchdog starts at the first frame.
    beat_age = lambda: time.monotonic() - beat[0]  # noqa: E731
    try:
        header = None
        session = TrackSession(src, tracker, max_frames=args.max_frames, every=args.every,
                               preview_every=args.preview_every, preview_width=args.preview_width,
                               progress=progress, stop=stop, heartbeat=lambda: beat.__setitem__(0, time.monotonic()))
        header = session.header()
        if out is not None:
            try:
                writer = TakeWriter(out, header)
            except OSError as exc:
                _say(f"error: {out}: cannot be written ({exc.strerror or exc})")
                return sources.EXIT_USAGE
            session.writer = writer
        if server is not None:
            print(f"LISTENING {server.host} {server.port}", flush=True)
            if not server.wait_client(stop):
                _say("stopped before a client connected")
                finish_take()
                return sources.EXIT_OK
            server.send(encode_header(header))
            session.server = server
        beat[0] = time.monotonic() + 30.0       # first frame: the model's first run takes longer
        watchdog(beat_age, args.stall_timeout, stall, args.parent_pid or None, parent_gone, dog_stop)
        code, failure = sources.EXIT_OK, None
        try:
            summary = session.run()
        except sources.SourceError as exc:
            failure = str(exc)
            _say(f"error: {exc}")
            code, summary = exc.code, session.summary
        except ValueError as exc:       # a frame the tracker refuses (size or type): the source's fault
            failure = f"{args.source}: {exc}"
            _say(f"error: {failure}")
            code, summary = sources.EXIT_BAD_FOLDER if src.kind == "tum" else sources.EXIT_RUNTIME, session.summary
        except OSError as exc:          # the take's own writes (a full disk): every frame before it is kept
            failure = f"{out}: cannot be written ({exc.strerror or exc})"
            _say(f"error: {failure}")
            code, summary = sources.EXIT_USAGE, session.summary
        dog_stop.set()
        summary.dropped = int(getattr(src, "dropped", 0))
        if server is not None and code == sources.EXIT_OK:
            server.send(encode_end(summary.tracked))
        finish_take(failure)
        kept = out is not None
        if kept and code != 0 and writer is not None and writer.frames_written == 0:
            # Nothing tracked: no take is left behind to block the rerun ("already exists").
            out.unlink(missing_ok=True)
            kept = False
        if src.warning:
            _say(f"warning: {src.warning}")
        if src.kind == "oni" and summary.dropped and summary.tracked:
            # OpenNI2 plays a recording in real time: say how to keep up rather than leave the user guessing.
            keep = (args.speed or 1.0) * summary.tracked / (summary.tracked + summary.dropped)
            _say(f"note: {summary.dropped} of the recording's frames played before they could be tracked; "
                 f"--speed {max(0.05, math.floor(keep * 20) / 20):g} plays it slower, so fewer are dropped")
        _say(("done: " if code == 0 else "stopped: ") + summary.line()
             + (f"; take {out}" if kept else "; no take written" if out is not None else ""))
        return code
    finally:
        dog_stop.set()
        crash = sys.exc_info()[1]
        finish_take(None if crash is None or isinstance(crash, SystemExit)
                    else f"the tracker failed: {type(crash).__name__}: {crash}")
        if server is not None:
            server.close()
        src.close()
        tracker.close()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog=PROG, description=HELP)
    add_arguments(p)
    return run(p.parse_args(argv))

"""`kinect-mocap serve`: a take or skeleton file, replayed in real time over the stream protocol."""
from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

from ..cli import UserError

HELP = "serve a take or skeleton file over TCP in real time, as the capture helper would (Ctrl-C stops)"


def add_arguments(p) -> None:
    p.add_argument("take", metavar="TAKE", help="a take (.kmt) or a skeleton file kinect_mocap imports")
    p.add_argument("--port", type=int, default=7878,
                   help="TCP port to listen on (default 7878, the panel's default; 0: any free port)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1: the stream is unauthenticated)")
    p.add_argument("--speed", type=float, default=1.0,
                   help="playback speed: 1 real time, 2 twice as fast, 0 as fast as the client reads")
    p.add_argument("--loop", action="store_true", help="start the take again at its end, time running on")
    p.add_argument("--once", action="store_true", help="exit once the first client has had the whole take")


def _load(path: Path):
    from ..core.importers import ImportFormatError
    from ..core.take import TakeFormatError
    from ..capture.replay import _as_take
    if not path.exists():
        raise UserError(f"{path}: no such file")
    if not path.is_file():
        raise UserError(f"{path}: not a file")
    try:
        take = _as_take(path)
    except (ImportFormatError, TakeFormatError, ValueError) as exc:
        raise UserError(str(exc)) from None
    except OSError as exc:
        raise UserError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if not take.frames:
        raise UserError(f"{path}: holds no skeleton frames to serve")
    return take


def _interrupt(*_):
    raise KeyboardInterrupt


def run(args) -> int:
    from ..capture.replay import ReplayServer
    if not (0 <= args.port <= 65535):
        raise UserError(f"--port {args.port}: expected 0..65535")
    if not (args.speed >= 0) or args.speed == float("inf"):
        raise UserError(f"--speed {args.speed}: expected a number >= 0 (0: as fast as the client reads)")
    path = Path(args.take).expanduser()
    take = _load(path)
    try:
        server = ReplayServer(take, args.host, args.port, args.speed, args.loop)
    except OSError as exc:
        raise UserError(f"cannot listen on {args.host}:{args.port}: {exc.strerror or exc}") from None
    frames = take.frames
    span = (frames[-1].timestamp_us - frames[0].timestamp_us) * 1e-6
    print(f"kinect-mocap serve: serving {path} ({len(frames)} frames, {span:.1f} s, users "
          f"{', '.join(map(str, take.user_ids())) or 'none'}) on {server.address}", flush=True)
    # SIGTERM stops as Ctrl-C does: the clients get their connections closed, the port is freed.
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        while True:
            time.sleep(0.1)
            if args.once and server.connections and not server.active_clients:
                break
    except KeyboardInterrupt:
        pass
    finally:
        # A second Ctrl-C while the connections close must not turn a clean stop into a traceback.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        server.stop()
    print(f"kinect-mocap serve: {server.connections} clients, {server.frames_sent} frames sent", file=sys.stderr)
    return 0

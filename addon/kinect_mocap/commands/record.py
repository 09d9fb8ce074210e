"""`kinect-mocap record`: a live stream to a take, every frame written as it arrives."""
from __future__ import annotations

import re
import signal
import sys
import time
from pathlib import Path

from ..cli import UserError

HELP = ("record a stream to a take: SOURCE is host:port, an OpenNI2 device URI or an .oni recording (through the "
        "capture helper); stops with Ctrl-C or at the source's end")

_HOST_PORT = re.compile(r"^(?:\[(?P<v6>[0-9A-Fa-f:.]+)\]|(?P<host>[A-Za-z0-9_.-]+)):(?P<port>\d{1,5})$")


def add_arguments(p) -> None:
    p.add_argument("source", metavar="SOURCE",
                   help="host:port of a stream (a helper, or kinect-mocap serve), an OpenNI2 device URI "
                        "('any', 'Dummy', ...) or an .oni recording")
    p.add_argument("--out", required=True, metavar="TAKE", help="the take to write (.kmt; never overwritten)")
    p.add_argument("--nite", metavar="LIBNITE2", help="libNiTE2.so for a device or .oni source (without it the "
                   "helper streams depth previews only: no skeletons)")
    p.add_argument("--raw", action="store_true",
                   help="device sources: the helper also writes the raw depth and colour to TAKE.oni, beside the take")
    p.add_argument("--images", action="store_true", help="also store the stream's depth/colour previews in the take")
    p.add_argument("--max-frames", type=int, metavar="N", help="stop after N frames")
    p.add_argument("--speed", type=float, metavar="S",
                   help=".oni sources: 0 as fast as possible, S > 0 at S x the recorded clock (default: the helper's)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")


def parse_source(text: str) -> dict:
    """{'host', 'port'} | {'oni': path} | {'device': uri} for SOURCE."""
    m = _HOST_PORT.match(text)
    if m:
        port = int(m.group("port"))
        if not 1 <= port <= 65535:
            raise UserError(f"SOURCE {text}: port {port} out of range 1..65535")
        return {"host": m.group("v6") or m.group("host"), "port": port}
    if text.lower().endswith(".oni"):
        path = Path(text).expanduser()
        if not path.is_file():
            raise UserError(f"SOURCE {text}: no such .oni recording")
        return {"oni": str(path)}
    if not text.strip():
        raise UserError("SOURCE is empty: expected host:port, a device URI or an .oni file")
    return {"device": text}


def _out_path(raw: str) -> Path:
    out = Path(raw).expanduser()
    if out.exists():
        raise UserError(f"--out {out}: already exists (a take is never overwritten)")
    if not out.parent.is_dir():
        raise UserError(f"--out {out}: no folder {out.parent}")
    if out.suffix.lower() != ".kmt":
        raise UserError(f"--out {out}: expected a .kmt take")
    return out


def _interrupt(*_):
    raise KeyboardInterrupt


def run(args) -> int:
    from ..capture import client as C
    from ..capture.helper_process import HelperError, HelperProcess
    source = parse_source(args.source)
    out = _out_path(args.out)
    if args.max_frames is not None and args.max_frames < 1:
        raise UserError(f"--max-frames {args.max_frames}: expected at least 1")
    if args.raw and "device" not in source:
        raise UserError("--raw needs a device SOURCE (a recording or a stream has no raw depth to keep)")
    if args.nite and not Path(args.nite).expanduser().is_file():
        raise UserError(f"--nite {args.nite}: no such file")
    raw_path = out.with_suffix(".oni") if args.raw else None
    if raw_path is not None and raw_path.exists():
        raise UserError(f"--raw: {raw_path} already exists")

    helper = None
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        if "port" in source:
            client = C.StreamClient(source["host"], source["port"], recorder=out, record_images=args.images,
                                    buffer_frames=1)
            name = f"{source['host']}:{source['port']}"
        else:
            kind = "oni" if "oni" in source else "device"
            helper = HelperProcess(**{kind: source[kind]}, nite=args.nite, port=0, max_frames=args.max_frames,
                                   speed=args.speed, record_oni=raw_path)
            try:
                helper.start()
            except HelperError as exc:
                raise UserError(f"SOURCE {args.source}: {exc}") from None
            client = helper.connect(recorder=out, record_images=args.images, buffer_frames=1)
            name = f"{kind} {source[kind]}"
    except (FileNotFoundError, ValueError) as exc:   # no helper binary; a bad helper setting
        raise UserError(str(exc)) from None
    interrupted = False
    last_report = 0.0
    try:
        while client.running:
            time.sleep(0.2)   # not client.join(): a Ctrl-C inside Thread.join can leave it unjoinable
            client.drain()
            n = client.frames_recorded
            if args.max_frames and n >= args.max_frames and "port" in source:
                break
            now = time.monotonic()
            if not args.quiet and now - last_report >= 1.0 and client.state == C.STREAMING:
                last_report = now
                print(f"kinect-mocap record: {n} frames", file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        client.close()
        client.join(10)   # the reader closes the take (its end record) as it stops
        if helper is not None:
            helper.stop()
    state, message = client.state, client.message
    recorded = client.frames_recorded
    if client.recorder_error:
        print(f"kinect-mocap record: error: {out}: {client.recorder_error}", file=sys.stderr)
        return 1
    if state == C.ERROR and recorded == 0 and not out.exists():
        raise UserError(f"SOURCE {args.source}: {message}")
    how = "stopped" if interrupted else message
    print(f"kinect-mocap record: {recorded} frames from {name} to {out} ({how})", file=sys.stderr)
    print(str(out))
    if raw_path is not None and raw_path.exists():
        print(str(raw_path))
    if helper is not None and helper.returncode not in (0, None, -signal.SIGTERM):
        print(f"kinect-mocap record: {helper.message}", file=sys.stderr)
        return 1
    return 1 if state in (C.ERROR, C.DISCONNECTED) and not interrupted else 0

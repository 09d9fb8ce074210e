"""`kinect-mocap oni-info`: what an OpenNI2 recording holds, stream by stream."""
from __future__ import annotations

import json
from pathlib import Path

from ..cli import UserError

HELP = "list an .oni recording's streams: pixel format, resolution, fps and frame count"


def add_arguments(p) -> None:
    p.add_argument("file", metavar="FILE", help="an OpenNI2 recording (.oni)")
    p.add_argument("--json", action="store_true", help="one JSON object instead of text")


def run(args) -> int:
    from ..capture import openni
    path = Path(args.file).expanduser()
    if path.is_dir():
        raise UserError(f"{path}: is a folder, not a recording")
    try:
        info = openni.oni_info(path)
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None
    except OSError as exc:   # OpenNIError: not a recording, or OpenNI2 missing
        raise UserError(str(exc).splitlines()[0]) from None
    streams = [{"sensor": s.sensor, "pixel_format": s.mode.pixel_format, "width": s.mode.width,
                "height": s.mode.height, "fps": s.mode.fps, "frames": s.frames,
                "mirrored": s.mirrored} for s in info.streams]
    if args.json:
        print(json.dumps({"file": str(path), "device": info.device_name, "duration_s": info.duration_s,
                          "streams": streams}))
        return 0
    duration = f", {info.duration_s:.2f} s" if info.duration_s is not None else ""
    print(f"{path}: recorded from {info.device_name or 'an unnamed device'}{duration}")
    if not streams:
        print("  no streams")
    for s in streams:
        frames = "? frames" if s["frames"] is None else f"{s['frames']} frames"
        print(f"  {s['sensor']}: {s['pixel_format']} {s['width']}x{s['height']} at {s['fps']} fps, {frames}"
              + (", mirrored" if s["mirrored"] else ""))
    return 0

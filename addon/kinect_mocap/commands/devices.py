"""`kinect-mocap devices`: the cameras the tracker can open, and whether NiTE2 was found (and where the
search looked). Logic in ``tracker/devices.py``; no Blender needed."""
from __future__ import annotations

import json

HELP = "list the cameras the tracker can open (OpenNI2 devices, webcams) and where NiTE2 was looked for"


def add_arguments(p) -> None:
    p.add_argument("--nite", metavar="PATH", help="also check this libNiTE2.so")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--no-webcams", action="store_true", help="do not open webcams to probe them")


def run(args) -> int:
    from ..tracker import devices
    r = devices.report(args.nite, probe_webcams=not args.no_webcams)
    print(json.dumps(r, indent=1) if args.json else devices.format_report(r))
    return 0

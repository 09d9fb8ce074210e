"""Regenerate the bundled demo take from the kinectron Kinect v2 recording.

    .venv/bin/python tools/make_demo_take.py [SOURCE.json] [--out addon/kinect_mocap/data/demo_take.kmt]

SOURCE defaults to ../shared/data/kinect/kinectron_v2/recorded_skeleton.json (kinectron/kinectron,
MIT; its licence text is bundled next to the take as NOTICE_kinectron.txt). The conversion is the
project's own importer (``importers.load_kinect_v2_json``: 25 Kinect v2 joints onto NiTE's 15, metres
to millimetres, Kinect camera space to NiTE sensor axes), then the take writer; nothing else is
changed, so the bundled file is reproducible byte for byte from the same source and code.
"""
from __future__ import annotations

import argparse
import hashlib
import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "addon"))

from kinect_mocap.core import importers, take  # noqa: E402

SOURCE = REPO.parent / "shared" / "data" / "kinect" / "kinectron_v2" / "recorded_skeleton.json"
LICENCE = SOURCE.with_name("LICENSE_MIT.txt")
DATA = REPO / "addon" / "kinect_mocap" / "data"
OUT = DATA / "demo_take.kmt"
NOTICE = DATA / "NOTICE_kinectron.txt"
MAX_BYTES = 200 * 1024
# Fixed so the file does not change with the day it was regenerated.
CREATED_UTC = "2016-01-01T00:00:00Z"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("source", nargs="?", default=str(SOURCE))
    p.add_argument("--out", default=str(OUT))
    args = p.parse_args(argv)
    source, out = Path(args.source), Path(args.out)

    loaded = importers.load_kinect_v2_json(source)
    header = take.TakeHeader(
        source="kinectron/kinectron recorded_skeleton.json (Kinect v2, MIT licence)",
        mirrored=loaded.header.mirrored, nominal_fps=loaded.header.nominal_fps, created_utc=CREATED_UTC,
        extra={"converted_by": "tools/make_demo_take.py",
               "source_sha256": hashlib.sha256(source.read_bytes()).hexdigest(),
               "licence": "MIT, see NOTICE_kinectron.txt"})
    out.parent.mkdir(parents=True, exist_ok=True)
    take.write_take(out, loaded.frames, header)
    size = out.stat().st_size
    if size > MAX_BYTES:
        raise SystemExit(f"{out}: {size} bytes, over the {MAX_BYTES}-byte budget for bundled data")
    if LICENCE.is_file():
        NOTICE.write_text(
            "data/demo_take.kmt is converted from recorded_skeleton.json of kinectron/kinectron\n"
            "(https://github.com/kinectron/kinectron), distributed under the MIT licence below.\n"
            "Conversion: tools/make_demo_take.py in this repository.\n\n" + LICENCE.read_text())
    elif not NOTICE.is_file():
        shutil.copyfile(LICENCE, NOTICE)  # raises, naming the missing licence
    check = take.read_take(out, strict=True)
    print(f"{out}: {len(check.frames)} frames, {size} bytes; notice {NOTICE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Download the wheels the extension bundles and list them in its manifest.

The packages are the pins in ``addon/extension_wheels.txt`` (one a line; adding a package is adding a
line). Each is downloaded for every Blender platform below and every Python Blender ships, into
``addon/kinect_mocap/wheels/`` (gitignored), and the manifest's ``platforms`` and ``wheels`` entries
are rewritten to match (the same text every time for the same pins, so the committed manifest only
changes when the pins do). Wheels of earlier pins left in the folder are deleted: Blender's build
tool would otherwise pack them.

    python tools/extension_wheels.py            # download what is missing, update the manifest
    python tools/extension_wheels.py --check    # exit 1 when the manifest does not list the pins' wheels
"""
from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PINS = REPO / "addon" / "extension_wheels.txt"
SOURCE = REPO / "addon" / "kinect_mocap"
WHEELS = SOURCE / "wheels"
MANIFEST = SOURCE / "blender_manifest.toml"

# Blender platform -> the pip platform tags a wheel for it may carry (best first). Linux: Blender 4.2+
# needs glibc 2.28; macOS: Blender 4.2+ needs macOS 11.2 (pip also accepts older macOS tags).
PLATFORMS = {
    "linux-x64": ["manylinux_2_28_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64"],
    "windows-x64": ["win_amd64"],
    "macos-arm64": ["macosx_11_0_arm64", "macosx_12_0_arm64"],
    "macos-x64": ["macosx_11_0_x86_64", "macosx_10_15_x86_64"],
}
# The CPython of each Blender line: 3.11 in 4.2 LTS to 5.0, 3.13 from 5.1.
PYTHONS = ["3.11", "3.13"]


def pins(path: Path = PINS) -> list[str]:
    out = []
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            if "==" not in line:
                raise SystemExit(f"{path}: {line!r}: expected an exact pin, NAME==VERSION")
            out.append(line)
    return out


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "_", name).lower()


def _wheel_matches(wheel: Path, pin: str, python: str, tags: list[str]) -> bool:
    name, version = pin.split("==")
    parts = wheel.name[:-4].split("-")
    if len(parts) < 5 or _norm(parts[0]) != _norm(name) or parts[1] != version:
        return False
    py_tag, abi_tag, platform_tag = parts[-3:]
    cp = "cp" + python.replace(".", "")
    python_ok = cp in py_tag.split(".") or py_tag in ("py3", "py2.py3") or abi_tag == "abi3"
    arch = "x86_64" if tags[0].endswith("_x86_64") else tags[0].rsplit("_", 1)[1]
    family = "manylinux" if tags[0].startswith("manylinux") else tags[0].split("_", 1)[0]
    # Blender ignores the glibc / macOS version in the tag and matches the family and architecture.
    platform_ok = platform_tag == "any" or any(t in platform_tag.split(".") for t in tags) or (
        family in ("manylinux", "macosx") and platform_tag.startswith(family) and platform_tag.endswith("_" + arch))
    return python_ok and platform_ok


def _download(pin: str, python: str, tags: list[str]) -> None:
    cmd = [sys.executable, "-m", "pip", "download", "-q", "--no-cache-dir", "--no-deps", "--only-binary=:all:",
           "--implementation", "cp", "--python-version", python, "-d", str(WHEELS), pin]
    for tag in tags:
        cmd += ["--platform", tag]
    subprocess.run(cmd, check=True)


def wheel_for(pin: str, python: str, platform: str, download: bool) -> Path | None:
    tags = PLATFORMS[platform]
    found = sorted(w for w in WHEELS.glob("*.whl") if _wheel_matches(w, pin, python, tags))
    if not found and download:
        WHEELS.mkdir(parents=True, exist_ok=True)
        _download(pin, python, tags)
        found = sorted(w for w in WHEELS.glob("*.whl") if _wheel_matches(w, pin, python, tags))
    return found[0] if found else None


def manifest_text(text: str, wheels: list[str]) -> str:
    platforms = "platforms = [" + ", ".join(f'"{p}"' for p in PLATFORMS) + "]"
    block = "wheels = [\n" + "".join(f'  "./wheels/{w}",\n' for w in wheels) + "]"
    text = re.sub(r"^platforms\s*=\s*\[.*?\]", platforms, text, count=1, flags=re.S | re.M)
    if re.search(r"^wheels\s*=\s*\[", text, re.M):
        return re.sub(r"^wheels\s*=\s*\[.*?\]", block, text, count=1, flags=re.S | re.M)
    return text.replace(platforms, platforms + "\n\n" + block, 1)


def required_wheels(download: bool) -> list[Path]:
    wheels, missing = [], []
    for pin in pins():
        for platform in PLATFORMS:
            for python in PYTHONS:
                wheel = wheel_for(pin, python, platform, download)
                if wheel is None:
                    missing.append(f"{pin} for {platform} / Python {python}")
                elif wheel not in wheels:
                    wheels.append(wheel)
    if missing:
        raise SystemExit("no wheel found: " + "; ".join(missing))
    return wheels


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="only check that the manifest lists the pins' wheels")
    args = ap.parse_args(argv)
    wheels = required_wheels(download=not args.check)
    names = sorted(w.name for w in wheels)
    text = MANIFEST.read_text()
    wanted = manifest_text(text, names)
    if args.check:
        if wanted != text:
            print(f"{MANIFEST}: wheels/platforms do not match {PINS.name}; run `make addon`", file=sys.stderr)
            return 1
        return 0
    for stale in WHEELS.glob("*.whl"):
        if stale.name not in names:
            stale.unlink()
    if wanted != text:
        MANIFEST.write_text(wanted)
        print(f"{MANIFEST.relative_to(REPO)}: wheels updated ({len(names)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

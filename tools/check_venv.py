"""`make setup` helpers for the extra venvs.

    python tools/check_venv.py LINE                       # the venv of LINE (bpy42, bpy45, numpy2) holds what it should
    python tools/check_venv.py extract-bl-pkg WHEEL DIR   # only bl_pkg out of a bpy wheel, into DIR/bl_pkg
"""
from __future__ import annotations

import importlib.util
import re
import shutil
import sys
import zipfile
from pathlib import Path


def check(line: str) -> None:
    import numpy
    if line == "numpy2":
        assert importlib.util.find_spec("bpy") is None, "the numpy-2 venv must not hold bpy"
        assert numpy.__version__.startswith("2."), numpy.__version__
        print(f"{line}: numpy {numpy.__version__}, no bpy")
        return
    match = re.fullmatch(r"bpy(\d)(\d+)", line)
    assert match, f"unknown line {line!r}"
    import bpy
    want = (int(match.group(1)), int(match.group(2)))
    assert bpy.app.version[:2] == want, (bpy.app.version, want)
    assert numpy.__version__.startswith("1."), f"bpy {want} is built against numpy 1.x, got {numpy.__version__}"
    print(f"{line}: bpy {bpy.app.version_string}, numpy {numpy.__version__}")


def extract_bl_pkg(wheel: str, out: str) -> None:
    """Blender's extension code only (a few hundred kB) out of the 400 MB wheel."""
    wheels = sorted(Path().glob(wheel)) if any(c in wheel for c in "*?") else [Path(wheel)]
    assert len(wheels) == 1, f"expected one wheel matching {wheel}, got {wheels}"
    dest = Path(out) / "bl_pkg"
    shutil.rmtree(dest, ignore_errors=True)
    with zipfile.ZipFile(wheels[0]) as zf:
        for name in zf.namelist():
            m = re.match(r"bpy/\d+\.\d+/scripts/addons_core/bl_pkg/(.+)", name)
            if m and not name.endswith("/") and "__pycache__" not in name:
                target = dest / m.group(1)
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(zf.read(name))
    assert (dest / "bl_extension_utils.py").is_file(), f"no bl_pkg in {wheels[0]}"
    print(f"{dest}: bl_pkg of {wheels[0].name}")


if __name__ == "__main__":
    if sys.argv[1] == "extract-bl-pkg":
        extract_bl_pkg(sys.argv[2], sys.argv[3])
    else:
        check(sys.argv[1])

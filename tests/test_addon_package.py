"""The extension as users get it: built and validated with Blender's own extension tool, installed
headless into a throw-away user folder, and registered.

The manifest lists the scipy wheel that ``make addon`` downloads into ``addon/kinect_mocap/wheels/``
(gitignored). The test builds the real source folder when the wheel is there, downloading it the
same way ``make addon`` does when it is not: what ships is what is tested, scipy install included.
Only when the download is impossible (an offline machine) does it build a copy of the source with
the wheels entry removed, so packaging and registration are still checked; it says so on stderr.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SOURCE = REPO / "addon" / "kinect_mocap"
PY = Path(sys.executable)
BLENDER_EXT = (Path(sys.prefix) / "lib" / "python3.11" / "site-packages" / "bpy" / "5.0" / "scripts"
               / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py")
SCIPY_PIN = "scipy==1.16.3"

pytestmark = pytest.mark.slow


def _wheel_entries() -> list[str]:
    text = (SOURCE / "blender_manifest.toml").read_text()
    block = re.search(r"^wheels\s*=\s*\[(.*?)\]", text, re.S | re.M)
    return re.findall(r'"([^"]+)"', block.group(1)) if block else []


def _ensure_wheels() -> bool:
    """True when every wheel the manifest lists is present (downloaded here if needed)."""
    missing = [w for w in _wheel_entries() if not (SOURCE / w).is_file()]
    if not missing:
        return True
    result = subprocess.run(
        [str(PY), "-m", "pip", "download", "-q", "--no-deps", "--only-binary=:all:", "--python-version",
         "3.11", "--platform", "manylinux2014_x86_64", "-d", str(SOURCE / "wheels"), SCIPY_PIN],
        capture_output=True, text=True, timeout=600)
    return result.returncode == 0 and all((SOURCE / w).is_file() for w in missing)


def _source_without_wheels(tmp: Path) -> Path:
    copy = tmp / "kinect_mocap"
    shutil.copytree(SOURCE, copy, ignore=shutil.ignore_patterns("__pycache__", "wheels"))
    manifest = copy / "blender_manifest.toml"
    manifest.write_text(re.sub(r"^wheels\s*=\s*\[.*?\]\n", "", manifest.read_text(), flags=re.S | re.M))
    return copy


def _ext(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(PY), str(BLENDER_EXT), *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def package(tmp_path_factory):
    if not BLENDER_EXT.is_file():
        pytest.skip(f"Blender's extension tool not found at {BLENDER_EXT}")
    tmp = tmp_path_factory.mktemp("ext")
    source = SOURCE
    with_wheels = _ensure_wheels()
    if not with_wheels:
        print("test_addon_package: scipy wheel unavailable (offline?): building without the wheels entry",
              file=sys.stderr)
        source = _source_without_wheels(tmp)
    out = tmp / "dist"
    out.mkdir()
    build = _ext("build", "--source-dir", str(source), "--output-dir", str(out))
    assert build.returncode == 0, build.stdout + build.stderr
    zips = list(out.glob("kinect_mocap-*.zip"))
    assert len(zips) == 1, f"expected one package in {out}, got {zips}"
    return zips[0], with_wheels


def test_package_validates_and_holds_the_addon(package):
    package, with_wheels = package
    check = _ext("validate", str(package))
    assert check.returncode == 0, check.stdout + check.stderr
    with zipfile.ZipFile(package) as zf:
        names = set(zf.namelist())
    for needed in ("blender_manifest.toml", "__init__.py", "core/joints.py", "core/pipeline.py",
                   "blender/registration.py", "blender/bake.py", "data/demo_take.kmt"):
        assert needed in names, f"{needed} missing from {package.name}"
    assert not any("__pycache__" in n for n in names)
    assert with_wheels == any(n.startswith("wheels/scipy-") for n in names)


INSTALL_SCRIPT = r"""
import sys, bpy, addon_utils
result = bpy.ops.extensions.package_install_files(filepath=sys.argv[1], repo='user_default',
                                                  enable_on_install=True)
assert result == {'FINISHED'}, result
module = sys.modules.get('bl_ext.user_default.kinect_mocap')
assert module is not None, 'extension module not imported'
for op in ('load_take', 'build_armature', 'bake', 'export', 'capture', 'stop'):
    assert hasattr(bpy.ops.kinect_mocap, op), op
    bpy.ops.kinect_mocap.__getattr__(op).get_rna_type()  # raises when not registered
assert hasattr(bpy.types, 'KINECT_MOCAP_PT_main')
settings = bpy.context.scene.kinect_mocap
assert settings.bake_filter, 'no filter choices'
# The installed copy, not the editable checkout, is the one running.
assert 'extensions' in module.__file__, module.__file__
print('REGISTERED', module.__file__)
"""


def test_installs_headless_and_registers(package, tmp_path):
    package, with_wheels = package
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    run = subprocess.run([str(PY), "-c", INSTALL_SCRIPT, str(package)], capture_output=True, text=True,
                         env=env, timeout=600, cwd=tmp_path)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert "REGISTERED" in run.stdout
    if with_wheels:  # Blender unpacked the bundled scipy wheel for the extension
        site = list((tmp_path / "user" / "extensions" / ".local").glob("lib/python3.*/site-packages/scipy"))
        assert site, "scipy from the bundled wheel was not installed"

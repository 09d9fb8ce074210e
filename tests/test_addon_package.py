"""The extension as users get it, on whichever bpy line this venv holds (5.0, 4.5 LTS, 4.2 LTS): built
per platform with that Blender's own extension tool (``--split-platforms``, as ``make addon`` does),
every zip validated by it, and the linux-x64 zip installed headless into a throw-away user folder,
enabled, used to bake the bundled take and to auto-rig a figure with the scipy it bundles.

The bundled wheels are the pins of ``addon/extension_wheels.txt`` for every platform and for Python
3.11 and 3.13 (``tools/extension_wheels.py`` downloads them into ``addon/kinect_mocap/wheels/``, gitignored,
the same way ``make addon`` does). Only when the download is impossible (an offline machine) does the
test build a copy of the source with the wheels entry removed, so packaging and registration are still
checked; it says so on stderr, and the wheel and rigging checks skip.

Blender 5.3 (Python 3.13) is not on PyPI for Python 3.11, so its own compatibility and wheel-selection
code is run on the linux zip instead: ``bl_pkg`` of the bpy 5.3.1 wheel, which ``make setup`` extracts
into ``.bl_pkg-5.3.1/``, under a real Python 3.13 when the machine has one.
"""
from __future__ import annotations

import importlib.util
import json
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
BL_PKG_53 = REPO / ".bl_pkg-5.3.1" / "bl_pkg"
PLATFORMS = ("linux-x64", "windows-x64", "macos-arm64", "macos-x64")

pytestmark = pytest.mark.slow


def _blender_ext() -> Path | None:
    """This venv's Blender extension tool, whatever the bpy line (bpy/<major.minor>/scripts/...)."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or spec.origin is None:
        return None
    found = sorted(Path(spec.origin).parent.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    return found[0] if found else None


BLENDER_EXT = _blender_ext()


def _extension_wheels():
    sys.path.insert(0, str(REPO / "tools"))
    try:
        import extension_wheels
    finally:
        sys.path.pop(0)
    return extension_wheels


def _wheel_entries(manifest_text: str) -> list[str]:
    block = re.search(r"^wheels\s*=\s*\[(.*?)\]", manifest_text, re.S | re.M)
    return re.findall(r'"([^"]+)"', block.group(1)) if block else []


def _ensure_wheels() -> bool:
    """True when every wheel the pins need is present and the manifest lists them (downloaded and
    written here when needed, as ``make addon`` does)."""
    result = subprocess.run([str(PY), str(REPO / "tools" / "extension_wheels.py")],
                            capture_output=True, text=True, timeout=900)
    if result.returncode != 0:
        print(result.stdout + result.stderr, file=sys.stderr)
    return result.returncode == 0


def _source_without_wheels(tmp: Path) -> Path:
    copy = tmp / "kinect_mocap"
    shutil.copytree(SOURCE, copy, ignore=shutil.ignore_patterns("__pycache__", "wheels"))
    manifest = copy / "blender_manifest.toml"
    manifest.write_text(re.sub(r"^wheels\s*=\s*\[.*?\]\n", "", manifest.read_text(), flags=re.S | re.M))
    return copy


def _ext(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(PY), str(BLENDER_EXT), *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def packages(tmp_path_factory):
    """{platform: zip} built with --split-platforms, and whether the wheels are in them."""
    if BLENDER_EXT is None:
        pytest.skip("Blender's extension tool not found: bpy (Blender as a Python module) is not installed")
    tmp = tmp_path_factory.mktemp("ext")
    source = SOURCE
    with_wheels = _ensure_wheels()
    if not with_wheels:
        print("test_addon_package: wheels unavailable (offline?): building without the wheels entry",
              file=sys.stderr)
        source = _source_without_wheels(tmp)
    out = tmp / "dist"
    out.mkdir()
    build = _ext("build", "--split-platforms", "--source-dir", str(source), "--output-dir", str(out))
    assert build.returncode == 0, build.stdout + build.stderr
    zips = {}
    for path in out.glob("kinect_mocap-*.zip"):
        platform = path.stem.rsplit("-", 1)[1].replace("_", "-")
        zips[platform] = path
    assert sorted(zips) == sorted(PLATFORMS), f"expected one zip per platform in {out}, got {sorted(zips)}"
    return zips, with_wheels


def test_every_platform_zip_validates_and_holds_its_wheels(packages):
    zips, with_wheels = packages
    ew = _extension_wheels()
    for platform, package in zips.items():
        check = _ext("validate", str(package))
        assert check.returncode == 0, f"{package.name}: " + check.stdout + check.stderr
        with zipfile.ZipFile(package) as zf:
            names = set(zf.namelist())
            manifest = zf.read("blender_manifest.toml").decode()
        for needed in ("blender_manifest.toml", "__init__.py", "core/joints.py", "core/pipeline.py",
                       "blender/registration.py", "blender/bake.py", "blender/compat.py", "data/demo_take.kmt"):
            assert needed in names, f"{needed} missing from {package.name}"
        assert not any("__pycache__" in n for n in names)
        assert f'platforms = ["{platform}"]' in manifest, f"{package.name}: not marked for {platform} only"
        in_zip = sorted(n for n in names if n.startswith("wheels/"))
        if not with_wheels:
            assert in_zip == []
            continue
        expected = sorted(f"wheels/{ew.wheel_for(pin, python, platform, download=False).name}"
                          for pin in ew.pins() for python in ew.PYTHONS)
        # Exactly its own platform's wheels: a cp311 and a cp313 one of every pin, nothing else.
        assert in_zip == expected, f"{package.name}: {in_zip} != {expected}"
        for pin in ew.pins():
            name = pin.split("==")[0]
            for cp in ("cp311", "cp313"):
                assert any(re.match(rf"wheels/{name}-[^-]+-{cp}-", w, re.I) for w in in_zip), (package.name, pin, cp)


INSTALL_SCRIPT = r"""
import importlib.abc, importlib.machinery, os, sys
import bpy

package, repo_root = sys.argv[1], sys.argv[2]


class BundledScipyOnly(importlib.abc.MetaPathFinder):
    # The venv running this Blender holds its own scipy (the in-process tests need it); rigging here must
    # use the copy Blender unpacked from the extension's wheel, so scipy is looked up only there.
    def find_spec(self, name, path=None, target=None):
        if name != "scipy":
            return None
        bundled = [p for p in sys.path if os.sep + "extensions" + os.sep in p and ".local" in p]
        spec = importlib.machinery.PathFinder.find_spec(name, bundled)
        if spec is None:
            raise ModuleNotFoundError("scipy is not in the extension's bundled site-packages", name=name)
        return spec


sys.meta_path.insert(0, BundledScipyOnly())
assert "scipy" not in sys.modules

# Install from Disk, through the checkout's compat (the extension API as this Blender has it).
sys.path.insert(0, os.path.join(repo_root, 'addon'))
from kinect_mocap.blender import compat as checkout_compat
result = checkout_compat.install_extension_files(package)
assert result == {'FINISHED'}, result
module = sys.modules.get(checkout_compat.extension_module_name())
assert module is not None, 'extension module not imported'
# The installed copy, not the editable checkout, is the one running.
assert 'extensions' in module.__file__, module.__file__
for op in ('load_take', 'build_armature', 'bake', 'export', 'capture', 'stop'):
    assert hasattr(bpy.ops.kinect_mocap, op), op
    getattr(bpy.ops.kinect_mocap, op).get_rna_type()  # raises when not registered
assert hasattr(bpy.types, 'KINECT_MOCAP_PT_main')
settings = bpy.context.scene.kinect_mocap
assert settings.bake_filter, 'no filter choices'
print('REGISTERED', module.__file__, flush=True)

# Bake the bundled take through the panel's operators.
take = os.path.join(os.path.dirname(module.__file__), 'data', 'demo_take.kmt')
assert bpy.ops.kinect_mocap.load_take(filepath=take) == {'FINISHED'}
assert bpy.ops.kinect_mocap.build_armature() == {'FINISHED'}
assert bpy.ops.kinect_mocap.bake() == {'FINISHED'}
arm = settings.armature
action = arm.animation_data.action
compat = sys.modules[checkout_compat.extension_module_name() + '.blender.compat']
curves = compat.action_fcurves(action, arm)
bones = {pb.name for pb in arm.pose.bones}
assert len(curves) >= 4 * len(bones), (len(curves), len(bones))
assert all(c.group is not None and c.group.name in bones for c in curves), 'F-curves not grouped by bone'
keys = min(len(c.keyframe_points) for c in curves)
assert keys > 10, keys
print('BAKED', len(curves), 'curves', keys, 'keys', 'layered' if compat.is_layered(action) else 'legacy', flush=True)

if len(sys.argv) > 3 and sys.argv[3] == 'rig':
    sys.path.insert(0, repo_root)
    from blender_test_scenes.capsule_figure import capsule_figure
    v, quads, _ = capsule_figure(arm_drop_deg=60)
    me = bpy.data.meshes.new('figure')
    me.from_pydata(v.tolist(), [], quads.tolist())
    obj = bpy.data.objects.new('figure', me)
    bpy.context.scene.collection.objects.link(obj)
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    assert hasattr(bpy.ops.kinect_mocap, 'auto_rig'), 'rigging not registered (bundled scipy missing?)'
    assert bpy.ops.kinect_mocap.auto_rig() == {'FINISHED'}
    assert obj.parent is not None and obj.parent.type == 'ARMATURE'
    assert len(obj.vertex_groups) >= 15, [g.name for g in obj.vertex_groups]
    import scipy
    assert os.sep + 'extensions' + os.sep in scipy.__file__, scipy.__file__
    print('RIGGED', len(obj.vertex_groups), 'groups, scipy', scipy.__version__, 'from', scipy.__file__, flush=True)

# Leave with the script's status: bpy-as-a-module may crash at interpreter exit (see tests/conftest.py).
bpy.ops.preferences.addon_disable(module=checkout_compat.extension_module_name())
sys.stdout.flush()
os._exit(0)
"""


def test_linux_zip_installs_enables_bakes_and_rigs(packages, tmp_path):
    zips, with_wheels = packages
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    args = [str(PY), "-c", INSTALL_SCRIPT, str(zips["linux-x64"]), str(REPO)] + (["rig"] if with_wheels else [])
    run = subprocess.run(args, capture_output=True, text=True, env=env, timeout=900, cwd=tmp_path)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert "REGISTERED" in run.stdout and "BAKED" in run.stdout, run.stdout
    print(run.stdout.strip(), file=sys.stderr)
    if with_wheels:  # scipy came from the wheel Blender unpacked into extensions/.local (the script checks)
        assert "RIGGED" in run.stdout, run.stdout + run.stderr[-3000:]


def _python313() -> str | None:
    """A CPython 3.13 that runs (PATH, then pyenv's versions: its shim fails outside a 3.13 project)."""
    pyenv_root = Path(os.environ.get("PYENV_ROOT", Path.home() / ".pyenv"))
    candidates = [shutil.which("python3.13")] + sorted(map(str, pyenv_root.glob("versions/3.13*/bin/python3.13")))
    for exe in filter(None, candidates):
        probe = subprocess.run([exe, "-c", "import sys; print(sys.version_info[:2] == (3, 13))"],
                               capture_output=True, text=True)
        if probe.returncode == 0 and probe.stdout.strip() == "True":
            return exe
    return None


BLENDER_53_SCRIPT = r"""
import importlib, json, sys, types, zipfile
bl_pkg_dir, package, want_python = sys.argv[1], sys.argv[2], sys.argv[3]
# bl_pkg/__init__.py imports bpy; its bl_extension_utils and cli/blender_ext.py do not. Import them as
# submodules of a package whose __init__ is not run.
pkg = types.ModuleType("bl_pkg53")
pkg.__path__ = [bl_pkg_dir]
sys.modules["bl_pkg53"] = pkg
utils = importlib.import_module("bl_pkg53.bl_extension_utils")
assert "bpy" not in sys.modules

python = tuple(int(x) for x in want_python.split(".")) + (0,)
manifest = utils.pkg_manifest_dict_from_archive_or_error(package)
assert isinstance(manifest, dict), manifest
wheels = manifest.get("wheels") or []
versions = utils.python_versions_from_wheels(wheels)
assert not isinstance(versions, str), versions
python_versions = sorted(".".join(map(str, v)) for v in versions)
errors = []


def compatible(python_version, blender_version=(5, 3, 1)):
    # What Blender 5.3 asks before installing or enabling (bl_pkg.manifest_compatible_with_wheel_data_or_error).
    return utils.pkg_manifest_params_compatible_or_error(
        blender_version_min=manifest.get("blender_version_min", ""),
        blender_version_max=manifest.get("blender_version_max", ""),
        platforms=manifest.get("platforms", []), python_versions=python_versions,
        this_platform="linux-x64", this_blender_version=blender_version, this_python_version=python_version,
        error_fn=errors.append)


# Blender 5.3's wheel selection (bl_extension_ops._extensions_wheel_filter_for_this_system), its own source:
# the module imports bpy at the top, so only this function is taken out of it; bpy.app.debug_python is
# the one thing it reads from bpy (a stand-in says False).
import ast
src = open(bl_pkg_dir + "/bl_extension_ops.py").read()
fn = next(n for n in ast.parse(src).body
          if isinstance(n, ast.FunctionDef) and n.name == "_extensions_wheel_filter_for_this_system")
namespace = {"__package__": "bl_pkg53", "__name__": "bl_pkg53.bl_extension_ops",
             "bpy": types.SimpleNamespace(app=types.SimpleNamespace(debug_python=False))}
exec(compile(ast.Module(body=[fn], type_ignores=[]), "bl_extension_ops.py", "exec"), namespace)
selected = namespace["_extensions_wheel_filter_for_this_system"](wheels)

print(json.dumps({"python": list(sys.version_info[:3]), "python_versions": python_versions,
                  "error_here": compatible(python), "error_py312": compatible((3, 12, 0)),
                  "error_blender_41": compatible((3, 11, 0), (4, 1, 0)),
                  "error_blender_42": compatible((3, 11, 0), (4, 2, 0)),
                  "error_blender_54": compatible(python, (5, 4, 0)),
                  "selected": selected, "errors": [str(e) for e in errors]}))
"""


def test_blender_53_accepts_the_linux_zip_for_python_313(packages):
    zips, with_wheels = packages
    if not (BL_PKG_53 / "bl_extension_utils.py").is_file():
        pytest.skip(f"Blender 5.3's bl_pkg not extracted at {BL_PKG_53} (make setup downloads it)")
    if not with_wheels:
        pytest.skip("wheels unavailable (offline?): nothing for Blender 5.3 to select")
    # A real 3.13 interpreter when there is one: the wheel filter reads sys.version_info itself.
    python313 = _python313()
    interpreter, version = (python313, "3.13") if python313 else (str(PY), "3.13")
    run = subprocess.run([interpreter, "-c", BLENDER_53_SCRIPT, str(BL_PKG_53), str(zips["linux-x64"]), version],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    got = json.loads(run.stdout.strip().splitlines()[-1])
    assert got["errors"] == [], got["errors"]
    assert {"3.11", "3.13"} <= set(got["python_versions"]), got["python_versions"]
    assert got["error_here"] is None, got["error_here"]
    # The same code refuses what it should: a Python the zip has no wheels for, a Blender older than 4.2.
    assert got["error_py312"] and "3.12" in got["error_py312"], got["error_py312"]
    # The tested range, 4.2.0 up to (not including) 5.4.0, is what the manifest declares.
    assert got["error_blender_42"] is None, got["error_blender_42"]
    assert got["error_blender_41"] and "4.2.0" in got["error_blender_41"], got
    assert got["error_blender_54"] and "5.4.0" in got["error_blender_54"], got
    if python313:
        assert got["python"][:2] == [3, 13]
        selected = [w.rsplit("/", 1)[-1] for w in got["selected"]]
        ew = _extension_wheels()
        assert sorted(selected) == sorted(ew.wheel_for(pin, "3.13", "linux-x64", download=False).name
                                          for pin in ew.pins()), selected

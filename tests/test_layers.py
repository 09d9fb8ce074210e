"""The layering rule: joints, takes, filters, solver, protocol, rigging and validation maths import
without Blender, so they run in plain Python and in any process."""
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

PROBE = r"""
import importlib, pkgutil, sys
class NoBlender:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('bpy', 'mathutils', 'bmesh', 'addon_utils'):
            raise ImportError(f'{name} imported by the pure layer')
sys.meta_path.insert(0, NoBlender())
import kinect_mocap
failures = []
count = 0
for sub in ('core', 'capture', 'rig', 'validation'):
    pkg = importlib.import_module(f'kinect_mocap.{sub}')
    for info in pkgutil.walk_packages(pkg.__path__, f'kinect_mocap.{sub}.'):
        if info.name.endswith('__main__'):
            continue
        count += 1
        try:
            importlib.import_module(info.name)
        except Exception as exc:
            failures.append(f'{info.name}: {exc!r}')
print(count)
print('\n'.join(failures))
sys.exit(1 if failures else 0)
"""


def test_pure_layers_import_without_blender():
    run = subprocess.run([sys.executable, "-c", PROBE], cwd=REPO / "addon", capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    assert int(run.stdout.split()[0]) >= 20  # every module was actually visited


def test_registration_module_is_the_only_thing_init_does():
    source = (REPO / "addon/kinect_mocap/__init__.py").read_text()
    assert "import bpy" not in source.split("def register")[0]

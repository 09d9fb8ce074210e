"""The tracker is a pure layer too: it runs in its own process without Blender (``kinect-mocap track``)."""
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

PROBE = r"""
import importlib, pkgutil, sys
class NoBlender:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('bpy', 'mathutils', 'bmesh', 'addon_utils'):
            raise ImportError(f'{name} imported by the tracker')
sys.meta_path.insert(0, NoBlender())
import kinect_mocap.tracker as pkg
names = [i.name for i in pkgutil.walk_packages(pkg.__path__, 'kinect_mocap.tracker.') if not i.name.endswith('__main__')]
names += ['kinect_mocap.capture.tracker_process', 'kinect_mocap.commands.track', 'kinect_mocap.commands.devices']
for n in names:
    importlib.import_module(n)
print(len(names))
"""


def test_the_tracker_imports_without_blender():
    run = subprocess.run([sys.executable, "-c", PROBE], cwd=REPO / "addon", capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    assert int(run.stdout.split()[0]) >= 9

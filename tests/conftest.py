"""Shared test fixtures: where the third-party data lives, and a clean Blender scene."""
from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("KINECT_MOCAP_SHARED_DATA", REPO.parent / "shared" / "data"))


def shared_path(*parts: str) -> Path:
    """A file under ../shared/data, or skip the test with the reason when it is absent."""
    p = SHARED_DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"third-party data not available: {p} (set KINECT_MOCAP_SHARED_DATA)")
    return p


@pytest.fixture
def shared_data():
    return shared_path


@pytest.fixture
def blender():
    """Real Blender (bpy) with an empty factory scene; the module is imported once per process."""
    bpy = pytest.importorskip("bpy")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy


# ----------------------------------------------------------------------------------------------
# The Blender-facing tests, run on every bpy line `make test` covers (`pytest -m blender`): every test
# that uses the `blender` fixture, plus these modules, which drive Blender in subprocesses.
# A test elsewhere that runs Blender (e.g. `kinect-mocap bake` in a subprocess) carries @pytest.mark.blender.
BLENDER_FACING_MODULES = {"test_addon_package", "test_cli_bake", "test_rig_blender", "test_pipeline_blender",
                          "test_fuzz_cli"}


def pytest_collection_modifyitems(config, items):
    import importlib.util
    no_bpy = importlib.util.find_spec("bpy") is None
    for item in items:
        module = item.module.__name__.rsplit(".", 1)[-1] if item.module is not None else ""
        marked = item.get_closest_marker("blender") is not None
        if marked or module in BLENDER_FACING_MODULES or "blender" in getattr(item, "fixturenames", ()):
            if not marked:
                item.add_marker(pytest.mark.blender)
            if no_bpy:  # the CLI and the extension tool run Blender in subprocesses: nothing to run them on
                item.add_marker(pytest.mark.skip(
                    reason="bpy (Blender as a Python module) is not installed in this environment"))


def _unregister_kinect_mocap(bpy) -> None:
    """Unregister every class and property of the add-on a test left registered (tests that register
    the rigging operators directly, a test that failed between register and unregister)."""
    import sys
    registration = sys.modules.get("kinect_mocap.blender.registration")
    if registration is not None and registration._registered:
        registration.unregister()
    for name, module in list(sys.modules.items()):
        if not name.startswith("kinect_mocap.") or module is None:
            continue
        for cls in reversed(list(getattr(module, "CLASSES", ()))):
            if getattr(cls, "is_registered", False):
                bpy.utils.unregister_class(cls)


def pytest_sessionfinish(session, exitstatus):
    import sys
    bpy = sys.modules.get("bpy")
    if bpy is not None:
        _unregister_kinect_mocap(bpy)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    """bpy-as-a-module workaround: bpy 4.2 segfaults while the interpreter shuts down once Python operator
    classes or property groups with Python callbacks were ever registered, even after they are
    unregistered (exit status 139 though every test passed); 4.5 was seen to deadlock there with classes
    left registered (pytest_sessionfinish now unregisters them; 4.5 and 5.0 then exit cleanly). pytest has finished, printed its summary and
    decided its exit status by now, so when bpy was imported in this process, leave with that status
    (streams flushed) instead of going through the interpreter's teardown.
    KINECT_MOCAP_NO_EXIT_WORKAROUND=1 turns it off (to see whether a bpy line still needs it)."""
    import sys
    if "bpy" not in sys.modules or os.environ.get("KINECT_MOCAP_NO_EXIT_WORKAROUND"):
        return
    session = getattr(config, "_kinect_mocap_session", None)
    status = int(getattr(session, "exitstatus", 0) if session is not None else 0)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


@pytest.hookimpl(tryfirst=True)
def pytest_sessionstart(session):
    session.config._kinect_mocap_session = session
    # A runner started in the background by a shell without job control (`nohup make test &`) ignores
    # SIGINT, and the commands the tests start inherit that: Python then installs no Ctrl-C handler in
    # them, and every test that presses Ctrl-C on one sees it carry on. A handled SIGINT is reset to the
    # default at exec, so the children get a real Ctrl-C again.
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)

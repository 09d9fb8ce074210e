"""The panel as a user meets it. Open tracker: the install hint says what to install and where, and goes
away once MediaPipe is there; a Tracker Python picked with Blender's file browser (a "//" path relative to
the .blend) is the file it names. Capture: the joint limits the live solve uses are shown."""
from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import pytest

from kinect_mocap.capture import tracker_process

WAIT = 120.0   # a guard against hanging, never a timing assertion


def _python_at(path: Path) -> None:
    """A Python with MediaPipe at ``path``: this one, by a wrapper (a symlink would lose its venv)."""
    path.parent.mkdir(parents=True)
    path.write_text(f'#!/bin/sh\nexec {sys.executable} "$@"\n')
    path.chmod(0o755)


def _hint_when_checked(path):
    deadline = time.monotonic() + WAIT
    while tracker_process._hint_cache.get(path, [None])[0] is None:
        tracker_process.panel_hint(path)
        assert time.monotonic() < deadline, "the check never ended"
        time.sleep(0.05)
    return tracker_process.panel_hint(path)


def test_the_install_hint_says_where_and_clears_once_mediapipe_is_there(tmp_path, monkeypatch):
    pytest.importorskip("mediapipe")
    monkeypatch.setattr(tracker_process, "_hint_cache", {})
    monkeypatch.setattr(tracker_process, "HINT_RECHECK_S", 0.0)
    python = tmp_path / "tracker-venv" / "bin" / "python"
    lines = _hint_when_checked(str(python))
    text = " ".join(lines)
    # What to install, and where: the venv to make, the pins, the path to give.
    assert "python3.11 -m venv ~/kinect-mocap-tracker" in text, lines
    assert "mediapipe==0.10.21" in text and "~/kinect-mocap-tracker/bin/python" in text, lines
    # The user installs it (here: a Python that has it appears at that path); the hint goes away.
    _python_at(python)
    deadline = time.monotonic() + WAIT
    while tracker_process.panel_hint(str(python)):
        assert time.monotonic() < deadline, "the hint stayed after MediaPipe was installed"
        time.sleep(0.05)


@pytest.mark.blender
def test_a_blend_relative_tracker_python_is_resolved(blender, tmp_path):
    pytest.importorskip("mediapipe")
    import kinect_mocap
    from kinect_mocap.blender.ops_capture import CaptureSession
    kinect_mocap.register()
    try:
        blend = tmp_path / "shot" / "scene.blend"
        blend.parent.mkdir()
        blender.ops.wm.save_as_mainfile(filepath=str(blend))
        s = blender.context.scene.kinect_mocap
        _python_at(blend.parent / "py" / "bin" / "python")
        with warnings.catch_warnings():   # Blender 5 warns that the property has no "//" flag; 4.2 LTS takes it
            warnings.simplefilter("ignore", RuntimeWarning)
            s.source, s.tracker_python = 'TRACKER', "//py/bin/python"
        s.tracker_source, s.record_dir = str(tmp_path / "missing.mp4"), str(tmp_path / "takes")
        session = CaptureSession(blender.context)
        deadline = time.monotonic() + WAIT
        while session.step(blender.context):
            assert time.monotonic() < deadline, "stream never ended"
            time.sleep(0.02)
        session.stop()
        # The tracker ran (it could not open the video); not "no Python with MediaPipe found".
        assert "no such video file" in s.status and "no Python" not in s.status, s.status
    finally:
        kinect_mocap.unregister()


class _Layout:
    """Records what a panel's draw() shows."""

    def __init__(self, shown):
        self.shown = shown
        self.use_property_split = self.use_property_decorate = self.enabled = False
        self.scale_y = 1.0

    def prop(self, _data, name, **_kw):
        self.shown.append(name)

    def label(self, **kw):
        self.shown.append(("label", kw.get("text", "")))

    def operator(self, idname, **_kw):
        self.shown.append(idname)
        return type("Op", (), {})()

    def row(self, **_kw):
        return self

    column = box = row


@pytest.mark.blender
def test_the_capture_panel_shows_the_joint_limits_it_uses(blender):
    """Live capture solves with the Joint limits enum, so the Capture panel shows it, not only Take."""
    import types

    import kinect_mocap
    from kinect_mocap.blender import panel
    kinect_mocap.register()
    try:
        shown = {}
        for cls in (panel.KINECT_MOCAP_PT_capture, panel.KINECT_MOCAP_PT_take):
            shown[cls.__name__] = []
            cls.draw(types.SimpleNamespace(layout=_Layout(shown[cls.__name__])), blender.context)
        assert "limits" in shown["KINECT_MOCAP_PT_take"] and "limits" in shown["KINECT_MOCAP_PT_capture"], shown
    finally:
        kinect_mocap.unregister()


@pytest.mark.blender
def test_a_file_saved_with_the_old_limits_box_off_opens_with_limits_off(blender, tmp_path):
    """Before the presets, Joint limits was an on/off box (``use_limits``); a file saved with it off
    must not open as anatomical. One saved with it on keeps the default, and the stale key goes."""
    import kinect_mocap
    kinect_mocap.register()
    try:
        for old, expected in ((False, 'off'), (True, 'anatomical')):
            blender.ops.wm.read_factory_settings(use_empty=True)
            settings = blender.context.scene.kinect_mocap
            settings.limits = 'anatomical'
            settings["use_limits"] = old          # what the old BoolProperty left in the file
            blend = tmp_path / f"old_{old}.blend"
            blender.ops.wm.save_as_mainfile(filepath=str(blend))
            blender.ops.wm.open_mainfile(filepath=str(blend))
            settings = blender.context.scene.kinect_mocap
            assert settings.limits == expected
            assert "use_limits" not in settings.keys()
    finally:
        kinect_mocap.unregister()

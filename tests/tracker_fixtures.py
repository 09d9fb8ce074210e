"""Rendered people for the tracker tests: a few frames of the MakeHuman body posed by a real mocap clip,
rendered by real Blender (7b's ``blender.render_people``), made once per test session."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from conftest import shared_path


def render_folder(tmp_path_factory, name: str, frames: int, depth: bool = True, every: int = 20):
    pytest.importorskip("bpy")
    pytest.importorskip("mediapipe")
    clip = shared_path("bvh", "bandai_namco", "dataset-1_bye_normal_001.bvh")
    from kinect_mocap.blender import render_people
    out = tmp_path_factory.mktemp(name)
    render_people.render_tum(out, clip=clip, frames=frames, every=every, depth=depth)
    return out


@pytest.fixture(scope="module")
def pose():
    """``kinect_mocap.tracker.pose`` (the test is skipped without MediaPipe). A test module uses it by importing it
    from here: ``from tracker_fixtures import pose``."""
    pytest.importorskip("mediapipe")
    from kinect_mocap.tracker import pose
    return pose


def load_frames(folder):
    from kinect_mocap.tracker.sources import TumSource
    src = TumSource(str(folder))
    frames = list(src.frames())
    truth = np.array(json.loads((folder / "truth.json").read_text())["positions_mm"], float)
    return src, frames, truth


def copy_folder(src, dst):
    shutil.copytree(src, dst)
    return dst

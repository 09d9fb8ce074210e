"""Shared test fixtures: where the third-party data lives, and a clean Blender scene."""
from __future__ import annotations

import os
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

"""The panel's Load / Bake / Export as an animator uses them: the status always tells the latest
outcome, a failed load never lets Bake silently bake the take loaded before, the numbers shown are
the frame rule's (the same as the CLI's), and Export writes the BVH/FBX conventions."""
from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DEMO_TAKE = REPO / "addon" / "kinect_mocap" / "data" / "demo_take.kmt"


@pytest.fixture
def addon(blender):
    import kinect_mocap
    kinect_mocap.register()
    try:
        yield blender
    finally:
        kinect_mocap.unregister()


def test_errors_replace_the_status_and_bake_never_uses_the_previous_take(addon, tmp_path):
    bpy = addon
    s = bpy.context.scene.kinect_mocap
    assert bpy.ops.kinect_mocap.load_take(filepath=str(DEMO_TAKE)) == {'FINISHED'}
    assert s.status == "demo_take.kmt: 289 frames at 30 fps (286 samples over 9.60 s), 286 samples with a skeleton"

    gap = tmp_path / "gap.csv"
    from kinect_mocap.core.joints import JOINTS
    rows = ["frame,time_s,user,joint,x_mm,y_mm,z_mm,confidence"]
    for f, t in enumerate([0.0, 0.033, 86400.0]):
        rows += [f"{f},{t},1,{n},{j * 10},{1000 + j * 20},2500,1" for j, n in enumerate(JOINTS)]
    gap.write_text("\n".join(rows) + "\n")
    with pytest.raises(RuntimeError, match="gap.csv"):
        bpy.ops.kinect_mocap.load_take(filepath=str(gap))
    assert s.status.startswith("Error: ") and "gap.csv" in s.status and "split the take" in s.status
    actions = set(bpy.data.actions)
    with pytest.raises(RuntimeError, match="gap.csv"):      # not the demo take loaded before
        bpy.ops.kinect_mocap.bake()
    assert set(bpy.data.actions) == actions and s.status.startswith("Error: ")

    assert bpy.ops.kinect_mocap.load_take(filepath=str(DEMO_TAKE)) == {'FINISHED'}
    assert bpy.ops.kinect_mocap.bake() == {'FINISHED'}
    assert s.status.startswith("Baked 289 frames at 30 fps (286 samples over 9.60 s) into ")
    scene = bpy.context.scene
    assert (scene.frame_start, scene.frame_end) == (1, 289)

    out = tmp_path / "panel.bvh"
    assert bpy.ops.kinect_mocap.export(filepath=str(out), format='BVH', bvh_unit='m') == {'FINISHED'}
    text = out.read_text()
    assert "Frames: 289" in text and s.status == f"Wrote {out}"
    root_offset = next(ln for ln in text.splitlines() if "OFFSET" in ln).split()[1:]
    assert [float(v) for v in root_offset][1] > 0.5            # Y up: the pelvis is ~1 m above the floor
    cut = tmp_path / "cut.kmt"
    data = DEMO_TAKE.read_bytes()
    cut.write_bytes(data[: len(data) // 3])
    assert bpy.ops.kinect_mocap.load_take(filepath=str(cut)) == {'FINISHED'}
    assert "Warning: take is truncated" in s.status and "rest of the recording is missing" in s.status

"""Our BVH parser and forward kinematics, against Blender's own BVH importer on the same real clips,
and the parser's handling of small hand-written files (good and bad)."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

from kinect_mocap.validation.bvh import (BvhError, detect_convention, is_reference_frame, load_bvh,
                                         map_to_nite15, mocap_to_nite_track, parse_bvh)
from kinect_mocap.validation.reimport import import_bvh_joint_heads
from tests.conftest import shared_path


def _our_heads_in_blender(clip, frames):
    from bpy_extras.io_utils import axis_conversion
    conv = np.array(axis_conversion(from_forward="-Z", from_up="Y").to_3x3())
    pos = clip.global_positions()[frames] @ conv.T
    return pos


@pytest.mark.blender
@pytest.mark.parametrize("parts", [
    ("bvh", "bandai_namco", "dataset-1_walk_normal_002.bvh"),   # 6 channels on every joint, ZXY
    ("bvh", "cmu", "cmu_131_01_start_walk_stop.bvh"),           # mixed ZYX / ZXY per joint
])
def test_forward_kinematics_matches_blender_importer(blender, parts):
    path = shared_path(*parts)
    clip = load_bvh(path)
    joint_ids = [i for i, e in enumerate(clip.end_site) if not e]
    # Blender's importer (default axes: BVH Y up -> Blender Z up), every frame, every joint's bone
    theirs = import_bvh_joint_heads(path, names=[clip.names[j] for j in joint_ids])
    assert theirs.shape == (clip.frame_count, len(joint_ids), 3) and np.isfinite(theirs).all()
    ours = _our_heads_in_blender(clip, slice(None))[:, joint_ids]
    unit_mm = clip.unit_to_metres * 1000.0
    worst = float(np.max(np.linalg.norm(theirs - ours, axis=-1))) * unit_mm
    print(f"{parts[-1]}: worst {worst:.2e} mm over {len(joint_ids)} joints x {clip.frame_count} frames")
    assert worst < 1.0, f"worst joint difference {worst:.3f} mm"


def test_mixed_rotation_orders_are_read_per_joint(shared_data):
    clip = load_bvh(shared_data("bvh", "cmu", "cmu_131_01_start_walk_stop.bvh"))
    orders = {"".join(c[0] for c in ch if c.endswith("rotation")) for ch in clip.channels if ch}
    assert orders == {"ZYX", "ZXY"}
    assert sum(1 for ch in clip.channels if [c for c in ch if c.endswith("rotation")] and
               "".join(c[0] for c in ch if c.endswith("rotation")) == "ZXY") == 12


def test_conventions_units_and_reference_frames(shared_data):
    bandai = load_bvh(shared_data("bvh", "bandai_namco", "dataset-1_bow_normal_001.bvh"))
    mb = load_bvh(shared_data("bvh", "cmu", "cmu_01_01_forward_jumps.bvh"))
    mx = load_bvh(shared_data("bvh", "cmu", "cmu_131_01_start_walk_stop.bvh"))
    metres = load_bvh(shared_data("bvh", "cmu", "cmu_131_01_scaled_metres.bvh"))
    assert [detect_convention(c.names) for c in (bandai, mb, mx)] == \
        ["bandai_namco", "cmu_motionbuilder", "cmu_3dsmax"]
    assert bandai.unit_name == "cm" and mb.unit_name == "cmu" and mx.unit_name == "cmu"
    assert metres.unit_name == "m"
    assert is_reference_frame(mb) and not is_reference_frame(mx) and not is_reference_frame(bandai)
    # The same performance in two units maps onto the same metres.
    a = map_to_nite15(mx)
    b = map_to_nite15(metres)[: len(a)]
    assert np.nanmax(np.abs(a - b)) < 0.002


def test_truth_in_sensor_space_faces_the_camera(shared_data):
    path = shared_data("bvh", "bandai_namco", "dataset-1_walk_normal_001.bvh")
    t = mocap_to_nite_track(path, distance_mm=3000.0, camera_height_mm=800.0)
    p = t.positions_mm
    hips = 0.5 * (p[:, 9] + p[:, 10])
    assert abs(hips[0, 0]) < 1e-6 and abs(hips[0, 2] - 3000.0) < 1e-6
    assert np.all(p[:, 2, 0] > p[:, 3, 0] - 50)   # left shoulder at larger X (walking, facing us)
    assert hips[-1, 2] < hips[0, 2] - 2000.0        # walking forward = toward the camera
    assert np.allclose(t.floor_normal, [0, 1, 0]) and np.allclose(t.floor_point_mm[:, 1], -800.0)
    assert p[..., 1].min() > -800.0 and p[..., 1].min() < -650.0   # ankles just above the floor
    assert np.allclose(np.diff(t.time_s), 1 / 30, atol=1e-4)


def test_facing_yaw_turns_the_performer_left(shared_data):
    path = shared_data("bvh", "bandai_namco", "dataset-1_bow_normal_001.bvh")
    left = mocap_to_nite_track(path, facing=90.0).positions_mm[0]
    # turned 90 deg to their left, their left shoulder is nearer the camera... no: it points away
    # from where they now face; they face +X (camera's right), so their left side is at larger Z.
    assert left[2, 2] > left[3, 2] + 100
    away = mocap_to_nite_track(path, facing="away").positions_mm[0]
    assert away[2, 0] < away[3, 0] - 100


def test_reference_frame_dropped_by_default(shared_data):
    path = shared_data("bvh", "cmu", "cmu_01_01_forward_jumps.bvh")
    clip = load_bvh(path)
    t = mocap_to_nite_track(path, clip=clip)
    assert len(t) == clip.frame_count - 1 and t.frame_index[0] == 1 and t.meta["reference_frame_dropped"]
    kept = mocap_to_nite_track(path, clip=clip, skip_reference_frame=False)
    assert len(kept) == clip.frame_count


# -- small self-made files -----------------------------------------------------------------------

GOOD = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Chest
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 3 Xrotation Yrotation Zrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 5 0
\t\t}
\t}
\tJOINT Leg
\t{
\t\tOFFSET 2 -10 0
\t\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 -8 0
\t\t}
\t}
}
MOTION
Frames:\t{frames}
Frame Time:\t0.04
1 2 3 0 0 0 90 0 0 2 -10 0 0 0 0
1 2 3 90 0 0 0 0 0 5 -10 0 90 0 0
"""


def test_parse_small_file_and_known_kinematics():
    clip = parse_bvh(GOOD.replace("{frames}", "2"), "good.bvh")
    assert clip.names == ["Hips", "Chest", "Chest_End", "Leg", "Leg_End"]
    assert clip.parents == [-1, 0, 1, 0, 3]
    assert clip.end_site == [False, False, True, False, True]
    assert clip.frame_time == 0.04 and clip.notes == []
    p = clip.global_positions()
    # frame 0: chest rotated 90 deg about X -> its end site (0,5,0) goes to (0,0,5)
    assert np.allclose(p[0, 1], [1, 12, 3]) and np.allclose(p[0, 2], [1, 12, 8])
    # leg: position channels replace the offset
    assert np.allclose(p[0, 3], [3, -8, 3]) and np.allclose(p[0, 4], [3, -16, 3])
    # frame 1: root turned 90 deg about Z: chest offset (0,10,0) -> (-10,0,0); leg translation
    # (5,-10,0) -> (10,5,0); the leg's own 90 deg about Z plus the root's turn its end (0,-8,0) by 180
    assert np.allclose(p[1, 1], [-9, 2, 3])
    assert np.allclose(p[1, 3], [11, 7, 3]) and np.allclose(p[1, 4], [11, 15, 3])


def test_header_frame_count_mismatch_trusts_rows():
    with pytest.warns(UserWarning, match="Frames: 5 but there are 2 data rows"):
        clip = parse_bvh(GOOD.replace("{frames}", "5"), "short.bvh")
    assert clip.frame_count == 2 and clip.header_frames == 5
    assert "short.bvh:" in clip.notes[0]


def test_braces_on_the_joint_line_and_names_with_spaces():
    text = GOOD.replace("{frames}", "2").replace("JOINT Chest\n\t{", "JOINT Upper Chest {").replace(
        "End Site\n\t\t{\n\t\t\tOFFSET 0 5 0", "End Site {\n\t\t\tOFFSET 0 5 0")
    clip = parse_bvh(text)
    assert clip.names[:3] == ["Hips", "Upper Chest", "Upper Chest_End"]
    assert np.allclose(clip.global_positions()[0, 2], [1, 12, 8])


def test_crlf_and_glued_header():
    text = GOOD.replace("{frames}", "2").replace("Frames:\t2", "Frames:2").replace("\n", "\r\n")
    clip = parse_bvh(text)
    assert clip.frame_count == 2


@pytest.mark.parametrize("mutate, line, message", [
    (lambda s: s.replace("OFFSET 0 10 0", "OFFSET 0 ten 0"), 8, "OFFSET value"),
    (lambda s: s.replace("CHANNELS 3 Xrotation", "CHANNELS 3 Wrotation"), 9, "unknown channel 'Wrotation'"),
    (lambda s: s.replace("5 -10 0 90 0 0", "5 -10 0 90 0"), 29,
     "14 values, the hierarchy's channels need 15"),
    (lambda s: s.replace("1 2 3 0 0 0 90", "1 2 3 0 zero 0 90"), 28, "'zero' is not a number"),
    (lambda s: s.replace("HIERARCHY", "HIERARCH"), 1, "expected 'HIERARCHY'"),
    (lambda s: s.split("MOTION")[0], 24, "unexpected end of file, expected 'MOTION'"),
    (lambda s: s.replace("Frame Time:\t0.04", "Frame Time:\t0"), 27, "frame time must be positive"),
])
def test_bad_files_name_file_and_line(mutate, line, message):
    text = mutate(GOOD.replace("{frames}", "2"))
    with pytest.raises(BvhError) as err:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            parse_bvh(text, "bad.bvh")
    assert str(err.value).startswith(f"bad.bvh:{line}: "), str(err.value)
    assert message in str(err.value)
    assert err.value.line == line


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(BvhError, match="nope.bvh: cannot read"):
        load_bvh(tmp_path / "nope.bvh")


def test_unknown_skeleton_names_what_is_missing():
    clip = parse_bvh(GOOD.replace("{frames}", "2"))
    with pytest.raises(ValueError, match="matches no known naming convention"):
        map_to_nite15(clip)

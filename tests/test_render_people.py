"""Rendered people for the tracker validation: the MakeHuman body posed by real mocap, rendered by
real Blender (Workbench) as colour plus registered depth in the TUM RGB-D layout, with its truth."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import shared_path
from kinect_mocap.core import joints
from kinect_mocap.validation import depth_image as di
from kinect_mocap.validation import people


# -- pure parts ---------------------------------------------------------------------------------

def test_rasterized_depth_of_a_tilted_square_is_exact_planar_depth():
    cam = di.KINECT_V1
    # A square 2 m wide, 1 m to 3 m away along its height (tilted), centred on the optical axis.
    v = np.array([[-1000, -500, 1000], [1000, -500, 1000], [1000, 500, 3000], [-1000, 500, 3000]], float)
    depth = di.rasterize_depth(v, np.array([[0, 1, 2], [0, 2, 3]]), cam)
    # Every pixel centre's ray meets the plane y = (z - 2000) / 2 at z = 2000 / (1 - 2 ray_y).
    vv, uu = np.mgrid[0:cam.height, 0:cam.width]
    ray_y = -(vv - cam.cy) / cam.fy
    expect = 2000.0 / (1.0 - 2.0 * ray_y)
    hit = np.isfinite(depth)
    assert hit.sum() > 0.3 * depth.size
    assert np.allclose(depth[hit], expect[hit], rtol=1e-9)
    # and the pixels covered are the ones inside the projected square (left/right edges x = +-z/2)
    inside = (np.abs((uu - cam.cx) / cam.fx * expect) < 1000 - 1e-6) & (expect > 1000) & (expect < 3000)
    assert (hit == inside).mean() > 0.995


def test_depth_noise_quantisation_grows_with_square_of_depth_and_shadow_falls_left_of_an_edge():
    noise = di.KinectDepthNoise(disparity_sigma_px=0.0, edge_dropout_p=0.0, dropout_p=0.0)
    steps = {}
    for z in (1000.0, 2000.0, 4000.0):
        ramp = np.linspace(z, z + 300.0, 400)[None, :]
        levels = np.unique(di.apply_depth_noise(ramp, noise)[0])
        steps[z] = float(np.median(np.diff(levels[levels > 0])))
    assert 3.5 < steps[2000.0] / steps[1000.0] < 4.5
    assert 3.5 < steps[4000.0] / steps[2000.0] < 4.5
    # A box 1.5 m away in front of a wall at 3 m: no reading in a band on its left only, as wide
    # as f b (1/z_front - 1/z_back) pixels.
    img = np.full((10, 200), 3000.0)
    img[:, 100:150] = 1500.0
    out = di.apply_depth_noise(img, noise)
    band = 580 * 0.075 * (1 / 1.5 - 1 / 3.0)
    holes = np.flatnonzero(out[5] == 0)
    assert holes.min() >= 100 - band - 1 and holes.max() < 100
    assert len(holes) == pytest.approx(band, abs=1.5)


def test_png_writer_round_trips_16_bit_depth_and_8_bit_colour(tmp_path):
    rng = np.random.default_rng(1)
    depth = rng.integers(0, 65535, size=(7, 9)).astype(np.uint16)
    rgb = rng.integers(0, 255, size=(7, 9, 3)).astype(np.uint8)
    di.write_png(tmp_path / "d.png", depth)
    di.write_png(tmp_path / "c.png", rgb)
    assert np.array_equal(di.read_png(tmp_path / "d.png"), depth)
    assert np.array_equal(di.read_png(tmp_path / "c.png"), rgb)


@pytest.mark.parametrize("clip", ["bandai_namco/dataset-1_bye_normal_001.bvh",   # every chain along X at rest
                                  "cmu/cmu_01_01_forward_jumps.bvh",              # MotionBuilder names, T-pose rest
                                  "cmu/cmu_131_01_start_walk_stop.bvh"])          # 3ds Max names, mixed orders
def test_posed_body_follows_the_clip_with_its_own_bone_lengths(clip):
    data = shared_path()
    body = people.load_body(data)
    posed = people.pose_clip(body, shared_path("bvh", *clip.split("/")), frames=slice(0, 400), every=10)
    j = posed.joints_mm()
    # the rig's bone lengths are kept in every frame (rigid bones)
    arm = np.linalg.norm(j[:, joints.L_ELBOW] - j[:, joints.L_SHOULDER], axis=1)
    assert np.ptp(arm) < 1e-6 and 200 < arm[0] < 350
    # facing the camera at the first frame (left at +X), head up, about 2.6 m away, feet mostly near
    # the floor (a jump leaves it)
    assert j[0, joints.L_SHOULDER, 0] > j[0, joints.R_SHOULDER, 0]
    assert (j[:, joints.HEAD, 1] > j[:, joints.TORSO, 1]).all()
    assert 1500 < np.median(j[..., 2]) < 3500
    assert np.median(np.minimum(j[:, joints.L_FOOT, 1], j[:, joints.R_FOOT, 1]) - posed.floor_z * 1000) < 150
    # skinning: the skin stays near its bones (the wrist joint is inside the hand's skin)
    v = joints.blender_to_nite(posed.vertices(0))
    d = np.linalg.norm(v - j[0, joints.L_HAND], axis=1).min()
    assert d < 40


# -- Blender -----------------------------------------------------------------------------------

def test_render_tum_writes_registered_colour_depth_and_truth(blender, tmp_path):
    from kinect_mocap.blender import render_people
    data = shared_path()
    truth = render_people.render_tum(tmp_path / "take", frames=2, every=30, shared_data=data, seed=3)
    take = tmp_path / "take"
    cam = json.loads((take / "camera.json").read_text())
    assert cam == {"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480,
                   "depth_scale": 5000.0}
    rgb_lines = [l for l in (take / "rgb.txt").read_text().splitlines() if not l.startswith("#")]
    depth_lines = [l for l in (take / "depth.txt").read_text().splitlines() if not l.startswith("#")]
    assert len(rgb_lines) == len(depth_lines) == 2
    t0, f0 = rgb_lines[0].split()
    t1, _ = rgb_lines[1].split()
    assert float(t1) - float(t0) == pytest.approx(30 / 30.0, abs=1e-6)  # Bandai is 30 fps, every 30th row
    rgb = di.read_png(take / f0)
    assert rgb.shape == (480, 640, 3) and rgb.dtype == np.uint8
    depth = di.read_png(take / depth_lines[0].split()[1])
    assert depth.shape == (480, 640) and depth.dtype == np.uint16
    pos = truth["positions_mm"]
    assert pos.shape == (2, 15, 3) and all(truth["in_view"])
    # Registered: at the torso joint's pixel the depth reads the belly, a little in front of the joint;
    # the colour there is the shirt or trousers, not the wall; a pixel well off the body reads the wall.
    u, v = np.round(di.KINECT_V1.project(pos[0, joints.TORSO])).astype(int)
    z = depth[v - 2:v + 3, u - 2:u + 3].astype(float) / 5000 * 1000
    z = z[z > 0]
    assert z.size and 30 < pos[0, joints.TORSO, 2] - np.median(z) < 200
    body_px = rgb[v, u].astype(int)
    wall_px = rgb[40, 20].astype(int)
    assert np.abs(body_px - wall_px).sum() > 60
    assert depth[40, 20] / 5000 > pos[0, :, 2].max() / 1000 + 0.5
    # The truth file holds the same joints.
    saved = people.load_truth(take)
    assert np.allclose(saved["positions_mm"], pos)
    assert saved["joints"] == list(joints.JOINTS)


def test_render_tum_without_depth_writes_colour_only(blender, tmp_path):
    from kinect_mocap.blender import render_people
    truth = render_people.render_tum(tmp_path / "mono", frames=1, shared_data=shared_path(), depth=False)
    assert (tmp_path / "mono" / "rgb.txt").is_file()
    assert not (tmp_path / "mono" / "depth.txt").exists() and not (tmp_path / "mono" / "depth").exists()
    assert truth["depth"] is False

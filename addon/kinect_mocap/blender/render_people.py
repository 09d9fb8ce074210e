"""Render the MakeHuman body, posed by a BVH clip, as a Kinect v1 would see it: colour plus registered
depth in the TUM RGB-D folder layout the tracker reads, and the rendered body's own 15 joints as truth.

Colour is Blender's Workbench (flat studio light, shadows and cavity, a skin-coloured body in a shirt,
trousers and shoes, on a floor in front of a wall) through a pinhole camera with Kinect v1's
intrinsics (640x480, fx = fy = 525, principal point 319.5, 239.5). Depth comes from
``validation.depth_image`` (exact z-buffer of the same triangles and planes, then the Kinect noise
model), so it is registered to colour by construction. The posing and the truth come from
``validation.people``; this module only turns them into pixels.

Output folder::

    rgb.txt, depth.txt         "timestamp_s filename" lines (depth.txt only with depth)
    rgb/NNNNNN.png             8-bit RGB
    depth/NNNNNN.png           16-bit, metres x 5000, 0 = no reading
    camera.json                {fx, fy, cx, cy, width, height, depth_scale}
    truth.json                 the rendered body's joints (sensor mm, NiTE axes) per frame
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..core import joints
from ..validation import depth_image as di
from ..validation import people

SCENE_NAME = "kinect_mocap_render_people"
DEFAULT_CLIP = ("bvh", "bandai_namco", "dataset-1_bye_normal_001.bvh")
TIME_ORIGIN_S = 1.0  # TUM timestamps: seconds, here from the clip's first rendered row plus this

# Linear RGB diffuse colours of the outfit.
COLOURS = {
    "skin": (0.62, 0.38, 0.27), "shirt": (0.08, 0.20, 0.55), "trousers": (0.12, 0.12, 0.14),
    "shoes": (0.03, 0.03, 0.03), "eyes": (0.02, 0.015, 0.01), "hair": (0.05, 0.03, 0.02),
    "floor": (0.35, 0.25, 0.16), "wall": (0.70, 0.68, 0.62),
}
_OUTFIT = ("skin", "shirt", "trousers", "shoes", "eyes", "hair")


def _category(bone: str) -> str:
    if bone.startswith(("spine_02", "spine_03", "clavicle", "upperarm")):
        return "shirt"
    if bone.startswith(("pelvis", "spine_01", "thigh", "calf", "Root")):
        return "trousers"
    if bone.startswith(("foot", "ball")):
        return "shoes"
    return "skin"


def face_materials(body: people.Body) -> np.ndarray:
    """(P,) index into ``_OUTFIT`` per polygon: eyes and hair by OBJ group, the rest by bone."""
    out = np.array([_OUTFIT.index(_category(body.bone_names[b])) for b in body.face_bone], np.int64)
    groups = np.asarray(body.groups)[body.face_group]
    out[np.char.find(groups.astype(str), "eye") >= 0] = _OUTFIT.index("eyes")
    out[groups == "helper-hair"] = _OUTFIT.index("hair")
    return out


def _material(bpy, name: str, colour) -> object:
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    mat.diffuse_color = (*colour, 1.0)
    mat.roughness = 0.8
    return mat


def _plane(bpy, name: str, corners, material):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(c) for c in corners], [], [(0, 1, 2, 3)])
    mesh.materials.append(material)
    obj = bpy.data.objects.new(name, mesh)
    return obj


class PeopleScene:
    """A scene holding the body, floor, wall and camera; ``render(vertices, path)`` per frame."""

    def __init__(self, body: people.Body, floor_z: float, wall_y: float, cam: di.Intrinsics = di.KINECT_V1,
                 samples: str = "FXAA"):
        import bpy
        self.bpy = bpy
        self.cam = cam
        old = bpy.data.scenes.get(SCENE_NAME)
        if old is not None:
            bpy.data.scenes.remove(old)
        scene = bpy.data.scenes.new(SCENE_NAME)
        self.scene = scene
        r = scene.render
        r.engine = "BLENDER_WORKBENCH"
        r.resolution_x, r.resolution_y, r.resolution_percentage = cam.width, cam.height, 100
        r.pixel_aspect_x = r.pixel_aspect_y = 1.0
        r.film_transparent = False
        r.image_settings.file_format = "PNG"
        r.image_settings.color_mode = "RGB"
        r.image_settings.color_depth = "8"
        r.image_settings.compression = 15
        scene.display_settings.display_device = "sRGB"
        scene.view_settings.view_transform = "Standard"
        scene.display.render_aa = samples
        shading = scene.display.shading
        shading.light = "STUDIO"
        shading.color_type = "MATERIAL"
        shading.show_shadows = True
        shading.shadow_intensity = 0.35
        shading.show_cavity = True
        shading.cavity_type = "WORLD"
        scene.display.light_direction = (-0.35, -0.45, 0.82)
        world = bpy.data.worlds.new(SCENE_NAME)
        world.color = COLOURS["wall"]
        scene.world = world

        mesh = bpy.data.meshes.new(SCENE_NAME + "_body")
        mesh.from_pydata([tuple(v) for v in body.rest], [], [tuple(f) for f in body.faces])
        for name in _OUTFIT:
            mesh.materials.append(_material(bpy, f"{SCENE_NAME}_{name}", COLOURS[name]))
        mesh.polygons.foreach_set("material_index", face_materials(body).astype(np.int32))
        mesh.polygons.foreach_set("use_smooth", np.ones(len(body.faces), bool))
        mesh.update()
        self.mesh = mesh
        self.body_obj = bpy.data.objects.new(SCENE_NAME + "_body", mesh)
        scene.collection.objects.link(self.body_obj)

        half_w = wall_y * (cam.width / 2 + 2) / cam.fx + 1.0
        floor = _plane(bpy, SCENE_NAME + "_floor", [(-half_w, 0.05, floor_z), (half_w, 0.05, floor_z),
                                                      (half_w, wall_y, floor_z), (-half_w, wall_y, floor_z)],
                       _material(bpy, f"{SCENE_NAME}_floor", COLOURS["floor"]))
        top = wall_y * (cam.height / 2 + 2) / cam.fy + 2.0
        wall = _plane(bpy, SCENE_NAME + "_wall", [(-half_w, wall_y, floor_z), (half_w, wall_y, floor_z),
                                                    (half_w, wall_y, top), (-half_w, wall_y, top)],
                      _material(bpy, f"{SCENE_NAME}_wall", COLOURS["wall"]))
        scene.collection.objects.link(floor)
        scene.collection.objects.link(wall)

        cam_data = bpy.data.cameras.new(SCENE_NAME + "_camera")
        cam_data.sensor_fit = "HORIZONTAL"
        cam_data.sensor_width = 32.0
        cam_data.lens = cam.fx * cam_data.sensor_width / cam.width
        # Principal point away from the image centre (Blender's is at (W/2 - 0.5, H/2 - 0.5) in
        # pixel-centre coordinates), as a shift in units of the larger image side.
        cam_data.shift_x = (cam.cx - (cam.width / 2 - 0.5)) / max(cam.width, cam.height)
        cam_data.shift_y = -(cam.cy - (cam.height / 2 - 0.5)) / max(cam.width, cam.height)
        cam_data.clip_start, cam_data.clip_end = 0.05, 100.0
        cam_obj = bpy.data.objects.new(SCENE_NAME + "_camera", cam_data)
        cam_obj.rotation_euler = (math.pi / 2, 0.0, 0.0)   # looking along +Y, Z up
        scene.collection.objects.link(cam_obj)
        scene.camera = cam_obj

    def render(self, vertices_world: np.ndarray, path: Path) -> None:
        self.mesh.vertices.foreach_set("co", np.asarray(vertices_world, np.float32).ravel())
        self.mesh.update()
        self.scene.render.filepath = str(path)
        self.bpy.ops.render.render(write_still=True, scene=self.scene.name)
        if not Path(path).is_file():
            raise RuntimeError(f"Blender did not write {path}")

    def close(self) -> None:
        bpy = self.bpy
        for obj in list(self.scene.collection.objects):
            data = obj.data
            bpy.data.objects.remove(obj)
            if isinstance(data, bpy.types.Mesh):
                bpy.data.meshes.remove(data)
            elif isinstance(data, bpy.types.Camera):
                bpy.data.cameras.remove(data)
        if self.scene.world is not None:
            bpy.data.worlds.remove(self.scene.world)
        bpy.data.scenes.remove(self.scene)


def default_shared_data() -> Path:
    env = os.environ.get("KINECT_MOCAP_SHARED_DATA")
    if env:
        return Path(env)
    from ..validation.__main__ import shared_data_dir
    return shared_data_dir()


_BODY_CACHE: dict = {}


def cached_body(shared_data: Path) -> people.Body:
    key = str(Path(shared_data).resolve())
    if key not in _BODY_CACHE:
        _BODY_CACHE[key] = people.load_body(shared_data)
    return _BODY_CACHE[key]


def render_tum(out_dir, clip=None, frames: int | None = 4, start: int = 0, every: int = 1,
               depth: bool = True, noise: di.KinectDepthNoise | None = di.KinectDepthNoise(),
               placement: people.Placement = people.Placement(), shared_data=None, seed: int = 0,
               cam: di.Intrinsics = di.KINECT_V1, samples: str = "FXAA", posed: people.PosedClip | None = None,
               progress=None) -> dict:
    """Render ``frames`` frames (every ``every``-th BVH row from ``start``; None = to the end) of a clip
    on the MakeHuman body into a TUM RGB-D folder ``out_dir``, plus ``truth.json``. Returns the truth
    dict (also what ``truth.json`` holds) with ``positions_mm`` as an (F, 15, 3) array.

    ``clip``: a BVH path (default: a Bandai Namco wave, ``DEFAULT_CLIP`` under the shared data).
    ``depth=False`` writes colour only (no ``depth.txt``, no ``depth/``): the monocular variant.
    ``noise=None`` writes the exact depth (range limits only). Deterministic for a given ``seed``.
    """
    shared = Path(shared_data) if shared_data else default_shared_data()
    if posed is None:
        body = cached_body(shared)
        clip_path = Path(clip) if clip else shared.joinpath(*DEFAULT_CLIP)
        stop = None if frames is None else start + frames * every
        posed = people.pose_clip(body, clip_path, frames=slice(start, stop), every=every, placement=placement)
    body = posed.body
    truth_mm = posed.joints_mm()
    out = Path(out_dir)
    (out / "rgb").mkdir(parents=True, exist_ok=True)
    if depth:
        (out / "depth").mkdir(parents=True, exist_ok=True)
    tris = body.triangles
    far = float(np.max(posed.heads[..., 1])) + 1.2
    wall_y = max(far, 4.0)
    floor_y_mm = posed.floor_z * 1000.0
    planes = di.plane_depth(cam, floor_y_mm, wall_y * 1000.0)
    noise_model = noise if noise is not None else di.KinectDepthNoise.none()
    rng = np.random.default_rng(seed)
    scene = PeopleScene(body, posed.floor_z, wall_y, cam, samples=samples)
    times = TIME_ORIGIN_S + posed.time_s
    names = [f"{i:06d}.png" for i in range(len(posed))]
    t0 = time.perf_counter()
    try:
        for i in range(len(posed)):
            verts = posed.vertices(i)
            scene.render(verts, out / "rgb" / names[i])
            if depth:
                d = np.minimum(di.rasterize_depth(joints.blender_to_nite(verts), tris, cam), planes)
                d = di.apply_depth_noise(d, noise_model, rng)
                di.write_png(out / "depth" / names[i], di.depth_to_png_units(d, cam.depth_scale))
            if progress is not None:
                progress(i + 1, len(posed))
    finally:
        scene.close()
    di.write_tum_index(out, "rgb", times, [f"rgb/{n}" for n in names])
    if depth:
        di.write_tum_index(out, "depth", times, [f"depth/{n}" for n in names])
    di.write_camera_json(out, cam)
    in_view = cam.in_view(truth_mm).all(axis=1)
    floor_normal = [0.0, 1.0, 0.0]
    truth = {
        "joints": list(joints.JOINTS),
        "units": "sensor millimetres, NiTE axes (X right, Y up, Z away from the camera)",
        "definition": "rig.accuracy.GAME_ENGINE_JOINTS on the posed MakeHuman game_engine rig",
        "clip": posed.source, "convention": posed.convention, "bvh_rows": posed.frame_rows.tolist(),
        "timestamps_s": times.tolist(), "files": names,
        "positions_mm": truth_mm.tolist(), "in_view": in_view.tolist(),
        "floor_point_mm": [0.0, floor_y_mm, 0.0], "floor_normal": floor_normal,
        "camera": cam.as_json(), "depth": bool(depth),
        "depth_noise": None if noise is None else asdict(noise), "seed": seed,
        "placement": asdict(placement), "scale": posed.scale,
        "render_s": time.perf_counter() - t0,
    }
    (out / "truth.json").write_text(json.dumps(truth) + "\n")
    truth["positions_mm"] = truth_mm
    return truth


load_truth = people.load_truth

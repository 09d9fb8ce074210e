"""`python -m kinect_mocap.demo --out out`: the whole pipeline on the bundled take, no camera.

Bakes ``data/demo_take.kmt`` (a real Kinect v2 recording, see ``data/NOTICE_kinectron.txt``) with
the default filter onto a fitted armature, exports BVH, FBX and a .blend, and renders one frame with
Workbench. Each output is written atomically; the paths are printed as they are written.
"""
from __future__ import annotations

import argparse
import contextlib
import math
import sys
from pathlib import Path

DATA = Path(__file__).resolve().parent / "data"
DEMO_TAKE = DATA / "demo_take.kmt"
DEMO_CHARACTER = DATA / "demo_character.obj"   # MakeHuman base body, CC0 (NOTICE_makehuman.txt)
CHARACTER_OFFSET_M = 1.1                       # the character stands this far to the skeleton's left (+X)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m kinect_mocap.demo", description=__doc__.splitlines()[0])
    p.add_argument("--out", default="out", help="output folder (created; default ./out)")
    p.add_argument("--take", default=str(DEMO_TAKE), help="take or skeleton file (default: the bundled take)")
    p.add_argument("--filter", default=None, help="filter name (default: the bake default)")
    p.add_argument("--frame", type=float, default=0.5,
                   help="frame to render, as a fraction of the take (default 0.5)")
    p.add_argument("--character", default=str(DEMO_CHARACTER),
                   help="mesh to auto-rig and drive beside the skeleton (default: the bundled body)")
    p.add_argument("--no-character", action="store_true", help="skeleton only")
    p.add_argument("--strip", type=int, default=4,
                   help="also render this many frames spread over the take into OUT/demo_frames/ (default 4)")
    return p


def _stage(name: str) -> None:
    print(f"demo: {name}", file=sys.stderr, flush=True)


def _setup_render(scene, arm_obj, frame: int, character=None):
    """Camera, light, floor and Workbench settings so the skeleton (and the character beside it)
    fill the frame."""
    import bpy
    import numpy as np

    from .blender.armature import bone_mesh

    body = bone_mesh(arm_obj, name="KinectMocap_bones")
    body.color = (0.95, 0.55, 0.15, 1.0)

    from .blender.apply import sample_heads
    from .core import joints

    # Frame the whole performance, not one pose: the joints over the take, every 10th frame.
    frames = range(scene.frame_start, scene.frame_end + 1, 10)
    pts = sample_heads(arm_obj, list(joints.JOINTS), frames).reshape(-1, 3)
    scene.frame_set(frame)
    if character is not None:
        rig = character[1]
        pts = np.vstack([pts, sample_heads(rig, list(joints.JOINTS), frames).reshape(-1, 3)])
        mesh = character[0]
        depsgraph = bpy.context.evaluated_depsgraph_get()
        evaluated = mesh.evaluated_get(depsgraph)
        m = np.array(evaluated.matrix_world)
        co = np.array([v.co for v in evaluated.data.vertices])
        pts = np.vstack([pts, co @ m[:3, :3].T + m[:3, 3]])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = 0.5 * (lo + hi)
    height = max(hi[2], 1.0)

    floor_mesh = bpy.data.meshes.new("Floor")
    s = 20.0  # wide enough that its edge stays out of the picture
    floor_mesh.from_pydata([(-s, -s, 0), (s, -s, 0), (s, s, 0), (-s, s, 0)], [], [(0, 1, 2, 3)])
    floor = bpy.data.objects.new("Floor", floor_mesh)
    floor.location = (centre[0], centre[1], 0.0)
    floor.color = (0.55, 0.57, 0.6, 1.0)
    scene.collection.objects.link(floor)

    target = bpy.data.objects.new("CameraTarget", None)
    target.location = (centre[0], centre[1], 0.5 * height)
    scene.collection.objects.link(target)
    cam_data = bpy.data.cameras.new("Camera")
    cam_data.lens = 50.0
    cam = bpy.data.objects.new("Camera", cam_data)
    # Three-quarter front view (the performer faces -Y), far enough that a 2 m figure fits.
    extent = max(height, float(hi[0] - lo[0]), float(hi[1] - lo[1]))
    distance = 0.95 * extent / (2 * math.tan(cam_data.angle_y / 2))
    azimuth = math.radians(30.0)  # toward the performer's left (+X)
    cam.location = (centre[0] + distance * math.sin(azimuth), centre[1] - distance * math.cos(azimuth),
                    0.55 * height + 0.25)
    track = cam.constraints.new('TRACK_TO')
    track.target = target
    track.track_axis = 'TRACK_NEGATIVE_Z'
    track.up_axis = 'UP_Y'
    scene.collection.objects.link(cam)
    scene.camera = cam

    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", 'SUN'))
    sun.rotation_euler = (math.radians(50), 0.0, math.radians(30))
    scene.collection.objects.link(sun)

    world = bpy.data.worlds.new("World")
    world.color = (0.62, 0.68, 0.76)
    scene.world = world
    scene.render.engine = 'BLENDER_WORKBENCH'
    scene.display.shading.light = 'STUDIO'
    scene.display.shading.color_type = 'OBJECT'
    scene.display.shading.show_shadows = True
    scene.display.shading.show_cavity = True
    scene.render.resolution_x = 960
    scene.render.resolution_y = 720
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    scene.render.image_settings.file_format = 'PNG'
    return body


def rig_character(context, processed, path: Path, plan):
    """Import the character, auto-rig it (Pinocchio embedding + heat skinning, ``ops_rig``), and
    drive it with the take through ``pipeline.retarget_motion``. Returns (mesh, armature), or
    raises with the reason (the demo then renders the skeleton alone and says why)."""
    import bpy

    from .blender import bake, ops_rig
    from .blender.armature import rest_pose
    from .core import pipeline, timing

    before = set(bpy.data.objects)
    result = bpy.ops.wm.obj_import(filepath=str(path), forward_axis='NEGATIVE_Z', up_axis='Y')
    meshes = [o for o in bpy.data.objects if o not in before and o.type == 'MESH']
    if 'FINISHED' not in result or not meshes:
        raise RuntimeError(f"{path}: no mesh imported")
    mesh = meshes[0]
    mesh.name = "Character"
    try:
        rig, _ = ops_rig.auto_rig(context, [mesh])
    except Exception:
        bpy.data.objects.remove(mesh, do_unlink=True)
        raise
    rig.name = "CharacterRig"
    heads, frames = rest_pose(rig)
    moved = pipeline.retarget_motion(processed.fit, processed.motion, heads, frames)
    moved = timing.resample_motion(moved, processed.time_s, plan)   # the same frames as the skeleton's
    bake.bake_motion(rig, moved, plan.fps, frame_start=bpy.context.scene.frame_start,
                     action_name="Character_mocap", set_scene=False)
    rig.location.x += CHARACTER_OFFSET_M
    mesh.color = (0.55, 0.75, 0.95, 1.0)
    return mesh, rig


def _render(scene, path: Path) -> Path:
    import bpy

    from .blender.export import atomic_target
    with atomic_target(path) as tmp:
        scene.render.filepath = str(tmp)
        with contextlib.redirect_stdout(sys.stderr):
            bpy.ops.render.render(write_still=True)
    return path


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)

    from .core import pipeline
    _stage(f"reading {args.take}")
    try:
        track = pipeline.load_input(args.take)
        processed = pipeline.process_track(track, filter_name=args.filter)
    except pipeline.PipelineInputError as exc:
        print(f"demo: error: {exc}", file=sys.stderr)
        return 2
    from .core import timing
    plan = timing.plan_frames(processed.time_s, processed.fps)
    _stage(f"{plan.describe()}, filter {processed.filter_name}")

    import bpy

    from .blender import bake, export
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    arm_obj, action = bake.build_and_bake(processed, name="KinectMocap")
    _stage(f"baked {plan.describe()} into action {action.name}")

    frame = int(round(scene.frame_start + args.frame * (scene.frame_end - scene.frame_start)))
    character = None
    if not args.no_character:
        try:
            with contextlib.redirect_stdout(sys.stderr):
                character = rig_character(bpy.context, processed, Path(args.character), plan)
            _stage(f"auto-rigged {Path(args.character).name} and drove it with the take")
        except Exception as exc:  # the skeleton demo stands on its own; say why the character is missing
            _stage(f"character skipped: {type(exc).__name__}: {exc}")
    _setup_render(scene, arm_obj, frame, character)
    outputs = {"bvh": out / "demo.bvh", "fbx": out / "demo.fbx", "blend": out / "demo.blend"}
    with contextlib.redirect_stdout(sys.stderr):
        written = export.export_all(arm_obj, outputs)
    for kind, path in written.items():
        print(f"{kind}: {path}", flush=True)
    scene.frame_set(frame)
    png = _render(scene, out / "demo_frame.png")
    print(f"frame {frame}: {png}", flush=True)
    if args.strip > 0:
        strip = out / "demo_frames"
        strip.mkdir(exist_ok=True)
        span = scene.frame_end - scene.frame_start
        for k in range(args.strip):
            f = int(round(scene.frame_start + span * (k + 0.5) / args.strip))
            scene.frame_set(f)
            path = _render(scene, strip / f"frame_{f:04d}.png")
            print(f"frame {f}: {path}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Pipeline throughput: BVH parse + forward kinematics, offline filter + solve, and bake, each
against a baseline run in the same process (Blender's own BVH importer, or real time)."""
from __future__ import annotations

import tempfile
import time
from pathlib import Path


from . import best_time

CLIP = ("bvh", "cmu", "cmu_01_01_forward_jumps.bvh")   # the longest clip: 2752 frames, 31 joints
FK_SAMPLE_FRAMES = 300
REAL_TIME_FPS = 30.0


def _data() -> Path:
    from kinect_mocap.validation.__main__ import shared_data_dir
    return shared_data_dir()


def _bpy():
    try:
        import bpy
        import addon_utils
        addon_utils.enable("io_anim_bvh", default_set=False)
        return bpy
    except ImportError:
        return None


def _blender_import(bpy, path) -> tuple[float, object]:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    import addon_utils
    addon_utils.enable("io_anim_bvh", default_set=False)
    t0 = time.perf_counter()
    bpy.ops.import_anim.bvh(filepath=str(path), global_scale=1.0, rotate_mode="NATIVE", frame_start=1,
                            use_fps_scale=False)
    dt = time.perf_counter() - t0
    ob = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")
    return dt, ob


def bench_bvh(report, bpy) -> None:
    from kinect_mocap.validation.bvh import load_bvh
    path = _data().joinpath(*CLIP)
    if not path.exists():
        report.skip("BVH parse / FK", f"{path} not found")
        return
    clip = load_bvh(path)
    f, j = clip.frame_count, len(clip.names)
    parse_s = best_time(lambda: load_bvh(path), repeat=3)
    fk_s = best_time(clip.global_positions, repeat=3)
    if bpy is None:
        report.add(f"BVH parse ({f} frames, {j} joints)", f / parse_s, "frames/s", note="bpy missing: no baseline")
        report.add("BVH forward kinematics (all joints)", f / fk_s, "frames/s", note="bpy missing: no baseline")
        return
    imp_s, ob = _blender_import(bpy, path)
    report.add(f"BVH parse ({f} frames, {j} joints incl. End Sites)", f / parse_s, "frames/s",
               "Blender BVH importer (parse + armature + F-curves)", f / imp_s,
               note="ours parses only; Blender's also builds its armature and action")
    scene = bpy.context.scene
    bones = list(ob.pose.bones)
    n = min(FK_SAMPLE_FRAMES, f)

    def blender_fk():
        for frame in range(1, n + 1):
            scene.frame_set(frame)
            for pb in bones:
                _ = pb.head
    bl_s = best_time(blender_fk, repeat=1)
    report.add("BVH forward kinematics (every joint, every frame)", f / fk_s, "frames/s",
               f"Blender: frame_set + pose-bone heads ({n} frames)", n / bl_s)
    bpy.ops.wm.read_factory_settings(use_empty=True)


def _noisy_track(frames: int | None = None):
    from kinect_mocap.validation.bvh import mocap_to_nite_track
    from kinect_mocap.validation.noise import apply_noise
    truth = mocap_to_nite_track(_data().joinpath(*CLIP), frame_rate=30.0, anchor="centre", distance_mm=4000.0)
    if frames:
        truth = truth.slice(0, frames)
    return apply_noise(truth, seed=0)


def bench_offline(report, bpy) -> None:
    from kinect_mocap.core.filters import DEFAULT_BAKE_FILTER, DEFAULT_LIVE_FILTER
    from kinect_mocap.core.pipeline import process_track
    track = _noisy_track()
    out = {}
    for name in dict.fromkeys((DEFAULT_BAKE_FILTER, DEFAULT_LIVE_FILTER)):
        result = {}

        def once():
            result["p"] = process_track(track, filter_name=name)
        dt = best_time(once, repeat=2)
        out[name] = result["p"]
        report.add(f"offline filter + fit + solve, filter {name!r} ({len(track)} frames)", len(track) / dt,
                   "frames/s", "real time (30 Hz sensor)", REAL_TIME_FPS)
    return out


def bench_bake(report, bpy, processed: dict | None) -> None:
    if bpy is None:
        report.skip("bake", "bpy missing")
        return
    if not processed:
        report.skip("bake vs Blender BVH importer", "no processed take (pipeline missing)")
        return
    try:
        from kinect_mocap.blender.bake import build_and_bake
        from kinect_mocap.blender.export import export_bvh
    except ImportError as exc:
        report.skip("bake vs Blender BVH importer", f"kinect_mocap.blender missing ({exc})")
        return
    take = next(iter(processed.values()))
    frames = len(take.time_s)
    with tempfile.TemporaryDirectory() as tmp:
        times = []
        for _ in range(2):
            bpy.ops.wm.read_factory_settings(use_empty=True)
            t0 = time.perf_counter()
            arm, _ = build_and_bake(take, name="Bench")
            times.append(time.perf_counter() - t0)
        bvh = Path(tmp) / "same_frames.bvh"
        export_bvh(arm, bvh)
        imp = min(_blender_import(bpy, bvh)[0] for _ in range(2))
    bake_s = min(times)
    report.add(f"bake: armature + action ({frames} frames)", frames / bake_s, "frames/s",
               "Blender BVH importer, same frames", frames / imp)
    bpy.ops.wm.read_factory_settings(use_empty=True)


def run(report) -> None:
    bpy = _bpy()
    bench_bvh(report, bpy)
    processed = bench_offline(report, bpy)
    bench_bake(report, bpy, processed)

"""The live path's per-frame cost inside Blender: filter, solve and pose apply (with the depsgraph
update the viewport would do), against the 30 Hz frame budget and against Blender's own cost of
playing one frame of the same motion imported from a BVH (scene.frame_set)."""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

CLIP = ("bvh", "bandai_namco", "dataset-1_kick_normal_001.bvh")
BUDGET_MS = 1000.0 / 30.0
FRAMES = 300


def _per_frame_ms(fn, n: int) -> float:
    """Median per-call time (ms) over n calls: a noisy neighbour on the shared cores skews the mean."""
    times = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn(i)
        times[i] = time.perf_counter() - t0
    return float(np.median(times) * 1000.0)


def run(report) -> None:
    try:
        import bpy
        import addon_utils
    except ImportError:
        report.skip("live path per frame", "bpy missing")
        return
    try:
        from kinect_mocap.core import joints
        from kinect_mocap.core.filters import DEFAULT_LIVE_FILTER, make_filter
        from kinect_mocap.core.pipeline import apply_matrix, process_track
        from kinect_mocap.core.solve import PoseSolver
        from kinect_mocap.blender.apply import PoseApplier
        from kinect_mocap.blender.armature import build_armature
        from kinect_mocap.blender.bake import build_and_bake
        from kinect_mocap.blender.export import export_bvh
    except ImportError as exc:
        report.skip("live path per frame", f"a module is missing ({exc})")
        return
    from kinect_mocap.validation.__main__ import shared_data_dir
    from kinect_mocap.validation.bvh import mocap_to_nite_track
    from kinect_mocap.validation.noise import apply_noise

    path = shared_data_dir().joinpath(*CLIP)
    if not path.exists():
        report.skip("live path per frame", f"{path} not found")
        return
    track = apply_noise(mocap_to_nite_track(path, frame_rate=30.0), seed=0)
    n = min(FRAMES, len(track))
    processed = process_track(track, filter_name="none")   # the fit a calibration would give
    fit, floor = processed.fit, processed.floor_matrix

    flt = make_filter(DEFAULT_LIVE_FILTER)
    flt.reset()
    filtered = np.empty((n, 15, 3))

    def do_filter(i):
        filtered[i] = flt.update(track.time_s[i], track.positions_mm[i], track.confidence[i])
    filter_ms = _per_frame_ms(do_filter, n)

    solver = PoseSolver(fit, limits=True)
    valid = np.isfinite(filtered).all(axis=-1) & (track.confidence[:n] > 0)
    on_floor = apply_matrix(floor, joints.nite_to_blender(filtered))
    solved = [None] * n

    def do_solve(i):
        solved[i] = solver.solve_frame(on_floor[i], valid[i])
    solve_ms = _per_frame_ms(do_solve, n)
    # Baselines in the same process: the thesis's table (the previous default) and no limits,
    # interleaved frame by frame with the default (a neighbour's burst on the shared cores then
    # slows all three alike), medians over the frames.
    solvers = {"anatomical": PoseSolver(fit, limits="anatomical"), "thesis": PoseSolver(fit, limits="thesis"),
               "off": PoseSolver(fit, limits="off")}
    solvers["thesis"].calibrate_from(on_floor, valid)
    times = {k: np.empty(n) for k in solvers}
    for i in range(n):
        for k, sv in solvers.items():
            t0 = time.perf_counter()
            sv.solve_frame(on_floor[i], valid[i])
            times[k][i] = time.perf_counter() - t0
    others = {k: float(np.median(v) * 1000.0) for k, v in times.items()}
    # The whole core live step as the capture operator calls it: sensor-range check, filter, solve.
    from kinect_mocap.core.pipeline import LivePipeline
    live = LivePipeline(fit=fit, floor_matrix=floor)
    push_ms = _per_frame_ms(lambda i: live.push(track.time_s[i], track.positions_mm[i], track.confidence[i]), n)
    old_filter = make_filter(DEFAULT_LIVE_FILTER)
    if hasattr(old_filter, "noise_adaptive"):
        old_filter.noise_adaptive = False
    old_filter_ms = _per_frame_ms(lambda i: old_filter.update(track.time_s[i], track.positions_mm[i],
                                                              track.confidence[i]), n)

    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm = build_armature(fit, name="BenchLive")
    applier = PoseApplier(arm)
    layer = bpy.context.view_layer

    def do_apply(i):
        q, root = solved[i]
        applier.apply(q, root)
        layer.update()
    apply_ms = _per_frame_ms(do_apply, n)
    total = filter_ms + solve_ms + apply_ms

    # Blender's own cost of showing one frame of the same motion: bake, export, import, frame_set.
    with tempfile.TemporaryDirectory() as tmp:
        baked, _ = build_and_bake(processed, name="BenchBaked")
        bvh = export_bvh(baked, Path(tmp) / "live_same_frames.bvh")
        bpy.ops.wm.read_factory_settings(use_empty=True)
        addon_utils.enable("io_anim_bvh", default_set=False)
        bpy.ops.import_anim.bvh(filepath=str(bvh), rotate_mode="NATIVE", frame_start=1, use_fps_scale=False)
    scene = bpy.context.scene
    playback_ms = _per_frame_ms(lambda i: scene.frame_set(1 + (i % n)), n)
    bpy.ops.wm.read_factory_settings(use_empty=True)

    label = f"({n} frames of {path.name}, median)"
    report.add(f"live: filter {DEFAULT_LIVE_FILTER!r} per frame {label}", filter_ms, "ms",
               "30 Hz frame budget", BUDGET_MS, better="lower")
    report.add(f"live: solve per frame {label}", solve_ms, "ms", "30 Hz frame budget", BUDGET_MS, better="lower")
    report.add(f"live: pose apply + depsgraph update per frame {label}", apply_ms, "ms",
               "30 Hz frame budget", BUDGET_MS, better="lower")
    report.add(f"live: filter + solve + apply per frame {label}", total, "ms",
               "Blender frame_set of the same motion imported from BVH", playback_ms, better="lower")
    report.add("live: filter + solve + apply per frame (share of budget)", total, "ms",
               "30 Hz frame budget", BUDGET_MS, better="lower")
    report.add(f"live: solve per frame, anatomical limits (default), interleaved {label}", others["anatomical"],
               "ms", "the same solve with the thesis's Table 1 (previous default)", others["thesis"], better="lower")
    report.add(f"live: solve per frame, anatomical limits, interleaved {label}", others["anatomical"], "ms",
               "the same solve without limits", others["off"], better="lower")
    report.add(f"live: {DEFAULT_LIVE_FILTER!r} with its noise-scaled One Euro stage {label}", filter_ms, "ms",
               "the same filter without it (previous)", old_filter_ms, better="lower")
    report.add(f"live: filter + solve + apply per frame, after issue 8 {label}",
               filter_ms + others["anatomical"] + apply_ms, "ms", "before (thesis limits, previous filter), same process",
               old_filter_ms + others["thesis"] + apply_ms, better="lower")
    report.add(f"live: LivePipeline.push (range check + filter + solve) + apply per frame {label}",
               push_ms + apply_ms, "ms", "1.5 ms (issue 8's bar in Blender)", 1.5, better="lower")

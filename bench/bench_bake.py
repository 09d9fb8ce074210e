"""Bake throughput against Blender's own BVH importer, and the pipeline's error with and without ADWIN.

``run(report)`` calls ``report(row)`` once per figure with a dict: ``name``, ``value``, ``unit`` and,
for ratios, ``baseline`` (what it is measured against, in the same process) and ``ratio``.
``python -m bench.bench_bake`` prints the rows.

Bake: the same frames twice, in one process. Ours: ``bake_motion`` writing the solved motion into a
new action (F-curve points in bulk). Baseline: ``bpy.ops.import_anim.bvh`` reading a BVH of exactly
those frames (exported from our baked armature), which also ends in an action on an armature. Best
of ``REPEATS`` for each, so a noisy neighbour on the shared cores does not decide the ratio.

Error: each BVH clip -> truth (forward kinematics, NiTE space) -> Kinect-like noise (seeded) ->
pipeline (filter, floor, fit, solve with limits) -> joints by the solver's forward kinematics
(equal to Blender's baked pose to < 1 mm, tests/test_pipeline_blender.py) -> mean joint position
error (mm) and bone direction error (degrees) after one rigid alignment per take.
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
BAKE_CLIP = SHARED / "bvh" / "cmu" / "cmu_01_01_forward_jumps.bvh"   # 2752 frames at 120 Hz
# The scaled_metres file is the same motion as cmu_131_01 in other units: counted once.
ERROR_CLIPS = sorted((SHARED / "bvh" / "bandai_namco").glob("*.bvh")) + sorted(
    p for p in (SHARED / "bvh" / "cmu").glob("*.bvh") if "scaled" not in p.name)
REPEATS = 3
NOISE_SEED = 5


def _best_of(fn, repeats=REPEATS) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bake_throughput(report) -> None:
    import bpy

    from kinect_mocap.blender import bake, export
    from kinect_mocap.core import pipeline
    from kinect_mocap.validation.bvh import mocap_to_nite_track
    from kinect_mocap.validation.noise import KinectNoise, apply_noise

    track = apply_noise(mocap_to_nite_track(BAKE_CLIP), KinectNoise(), seed=NOISE_SEED)
    t0 = time.perf_counter()
    processed = pipeline.process_track(track)
    process_s = time.perf_counter() - t0
    n = len(track)
    report({"name": "offline pipeline (filter+fit+solve)", "value": n / process_s, "unit": "frames/s",
            "note": f"{BAKE_CLIP.name}, {n} frames, filter {processed.filter_name}"})

    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm, _ = bake.build_and_bake(processed, name="Bench")
    fps = processed.fps

    def ours():
        bake.bake_motion(arm, processed.motion, fps, action_name="bench")

    with tempfile.TemporaryDirectory() as tmp:
        bvh = export.export_bvh(arm, Path(tmp) / "same_frames.bvh")

        def blenders():
            bpy.ops.import_anim.bvh(filepath=str(bvh), update_scene_fps=False, update_scene_duration=False)

        ours_s = _best_of(ours)
        theirs_s = _best_of(blenders)
    report({"name": "bake to action", "value": n / ours_s, "unit": "frames/s",
            "baseline": f"Blender BVH importer on the same {n} frames: {n / theirs_s:.0f} frames/s",
            "ratio": theirs_s / ours_s})


def pipeline_errors(report, clips=None) -> dict:
    from kinect_mocap.core import joints, pipeline
    from kinect_mocap.core.solve import forward_kinematics
    from kinect_mocap.validation.bvh import mocap_to_nite_track
    from kinect_mocap.validation.metrics import bone_direction_error_deg, mean_position_error_mm
    from kinect_mocap.validation.noise import KinectNoise, apply_noise

    from kinect_mocap.core.filters import DEFAULT_LIVE_FILTER
    filters = ["none", pipeline.default_bake_filter(), DEFAULT_LIVE_FILTER, "one_euro", "adwin"]
    filters = [f for i, f in enumerate(filters) if f in pipeline.filter_names() and f not in filters[:i]]
    sums = {f: [] for f in filters}
    failures: dict[str, list[str]] = {}
    for clip in clips or ERROR_CLIPS:
        truth = mocap_to_nite_track(clip, frame_rate=30.0)
        noisy = apply_noise(truth, KinectNoise(), seed=NOISE_SEED)
        truth_mm = joints.nite_to_blender(truth.positions_mm) * 1000.0
        for name in filters:
            try:
                result = pipeline.process_track(noisy, filter_name=name)
            except pipeline.PipelineInputError as exc:
                failures.setdefault(name, []).append(f"{clip.name}: {exc}")
                continue
            fk = forward_kinematics(result.fit, result.motion.local_quats, result.motion.root_location) * 1000.0
            sums[name].append((mean_position_error_mm(fk, truth_mm), bone_direction_error_deg(fk, truth_mm),
                               len(truth)))
    out = {}
    for name, rows in sums.items():
        if not rows:
            report({"name": f"pipeline error, filter {name}", "value": float("nan"), "unit": "mm",
                    "note": "not measured: " + " | ".join(failures.get(name, []))})
            continue
        a = np.array(rows)
        w = a[:, 2] / a[:, 2].sum()   # frame-weighted over clips
        out[name] = (float(w @ a[:, 0]), float(w @ a[:, 1]))
        failed = failures.get(name, [])
        note = f"bone direction {out[name][1]:.1f} deg, {len(rows)} clips at 30 Hz, noise seed {NOISE_SEED}"
        if failed:
            note += f"; FAILED on {len(failed)}: " + " | ".join(failed)
        report({"name": f"pipeline error, filter {name}", "value": out[name][0], "unit": "mm",
                "better": "lower", "note": note})
    return out


def run(report) -> None:
    bake_throughput(report)
    pipeline_errors(report)


def _print(row: dict) -> None:
    extra = f"  x{row['ratio']:.1f} vs {row['baseline']}" if "ratio" in row else ""
    note = f"  ({row['note']})" if "note" in row else ""
    print(f"{row['name']:<42s} {row['value']:10.1f} {row['unit']}{extra}{note}", flush=True)


if __name__ == "__main__":
    sys.path.insert(0, str(REPO / "addon"))
    run(_print)

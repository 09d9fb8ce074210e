"""The measured check of retargeting (issue 9): DEV BVH clips -> take -> bake onto every preset
armature in a T-pose and an A-pose; the mean angle between each mapped target bone's world
direction (head to the head of the next mapped bone) and the truth bone's, the same for the capture
armature, and foot sliding. `python tools/measure_retarget.py [--clips A B ...] [--frames N]`."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "addon"))

from kinect_mocap.core import joints, pipeline, retarget_map as rmap  # noqa: E402
from kinect_mocap.core.solve import forward_kinematics  # noqa: E402
from kinect_mocap.validation.__main__ import shared_data_dir  # noqa: E402
from kinect_mocap.validation.bvh import mocap_to_nite_track  # noqa: E402

MEASURED = [c for c in rmap.NEXT_BONE]


def truth_directions(truth_track, processed) -> np.ndarray:
    """(F, 13, 3) truth bone directions in the armature (floor) frame."""
    p = joints.nite_to_blender(truth_track.positions_mm, truth_track.mirrored)
    m = processed.floor_matrix
    p = p @ m[:3, :3].T + m[:3, 3]
    pts = np.concatenate([p, joints.pelvis_point(p)[:, None]], axis=1)  # index 15: the pelvis point
    head_joint = {b.name: (b.head if b.head >= 0 else 15) for b in joints.BONES}
    out = []
    for c in MEASURED:
        out.append(pts[:, head_joint[rmap.NEXT_BONE[c]]] - pts[:, head_joint[c]])
    return np.stack(out, axis=1)


def angles(a, b) -> np.ndarray:
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1, 1)))


def capture_directions(processed) -> np.ndarray:
    _, _, heads = forward_kinematics(processed.fit, processed.motion.local_quats, processed.motion.root_location,
                                     return_world=True)
    i = joints.BONE_INDEX
    return np.stack([heads[:, i[rmap.NEXT_BONE[c]]] - heads[:, i[c]] for c in MEASURED], axis=1), heads


def preset_armature(preset, pose, data_dir):
    from kinect_mocap.blender.retarget import build_rest_armature
    if "skeleton_file" in preset:
        if pose != "A":
            return None
        names, parents, heads, tails, rolls = rmap.mpfb_rest(data_dir / "meshes/makehuman_mpfb2/rigs" / preset["skeleton_file"])
        return build_rest_armature(preset["key"], names, parents, heads, tails, rolls)
    names, parents, heads, tails = rmap.preset_rest(preset, pose)
    rolls = np.random.default_rng(len(names)).uniform(-np.pi, np.pi, len(names))  # any roll must do
    return build_rest_armature(preset["key"], names, parents, heads, tails, rolls)


def measure_target(obj, processed, truth_dirs, take_name="take"):
    import bpy
    from kinect_mocap.blender.apply import sample_heads
    from kinect_mocap.blender.retarget import bake_onto
    _action, rt = bake_onto(obj, processed, take_name, frame_start=1)
    mapped = rt.bone_map.mapped()
    usable = [k for k, c in enumerate(MEASURED) if mapped.get(c) and mapped.get(rmap.NEXT_BONE[c])]
    names = sorted({mapped[c] for c in MEASURED if mapped.get(c)} | {mapped[rmap.NEXT_BONE[c]] for c in MEASURED
                                                                      if mapped.get(rmap.NEXT_BONE[c])})
    foot_names = [mapped[f] for f in ("LEFT_FOOT", "RIGHT_FOOT")]
    names = sorted(set(names) | set(foot_names))
    frames = np.arange(1, len(processed.motion.local_quats) + 1)
    h = sample_heads(obj, names, frames)
    col = {n: k for k, n in enumerate(names)}
    F = rt.plan.facing
    errs = []
    for k in usable:
        c = MEASURED[k]
        d = h[:, col[mapped[rmap.NEXT_BONE[c]]]] - h[:, col[mapped[c]]]
        errs.append(angles(d @ F.T, truth_dirs[:, k]))
    feet = h[:, [col[n] for n in foot_names]]
    bpy.context.scene.frame_set(1)
    return np.stack(errs, axis=1), usable, feet @ F.T, rt.plan.scale


def sliding_mm(feet, truth_feet_z, scale=1.0) -> float:
    """Mean horizontal travel per frame (mm) of a foot while the truth has it on the floor (within
    3 cm of its lowest), divided by ``scale`` (mm of the performer)."""
    out = []
    for k in range(feet.shape[1]):
        z = truth_feet_z[:, k]
        down = z < np.percentile(z, 2) + 0.015
        both = down[1:] & down[:-1]
        step = np.linalg.norm(np.diff(feet[:, k, :2], axis=0), axis=-1)[both] * 1000.0 / scale
        if len(step):
            out.append(step)
    return float(np.mean(np.concatenate(out))) if out else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clips", nargs="*", default=None)
    ap.add_argument("--exclude", nargs="*", default=["walk_normal_001"],
                    help="clips left out (default: the one the foot-contact threshold was chosen on)")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--presets", nargs="*", default=None)
    ap.add_argument("--json", default=None)
    ap.add_argument("--poses", nargs="*", default=["T", "A"], help="rest poses of the characters: T, A, relaxed")
    args = ap.parse_args(argv)
    import bpy
    data = shared_data_dir()
    clips = sorted((data / "bvh").rglob("*.bvh"))
    if args.clips:
        clips = [c for c in clips if any(p in c.name for p in args.clips)]
    clips = [c for c in clips if not any(x in c.name for x in (args.exclude or ()))]
    presets = rmap.load_presets()
    if args.presets:
        presets = {k: v for k, v in presets.items() if v["key"] in args.presets}
    rows = {}
    for clip in clips:
        truth = mocap_to_nite_track(clip, frame_rate=30.0)
        if len(truth) > args.frames:
            truth = truth.slice(0, args.frames)
        processed = pipeline.process_track(truth)
        tdirs = truth_directions(truth, processed)
        cdirs, cheads = capture_directions(processed)
        cap_err = angles(cdirs, tdirs)
        p = joints.nite_to_blender(truth.positions_mm)
        m = processed.floor_matrix
        p = p @ m[:3, :3].T + m[:3, 3]
        truth_feet = p[:, [joints.L_FOOT, joints.R_FOOT]]
        cap_feet = cheads[:, [joints.BONE_INDEX["LEFT_FOOT"], joints.BONE_INDEX["RIGHT_FOOT"]]]
        for preset in presets.values():
            for pose in args.poses:
                bpy.ops.wm.read_factory_settings(use_empty=True)
                obj = preset_armature(preset, pose, data)
                if obj is None:
                    continue
                err, usable, feet, scale = measure_target(obj, processed, tdirs)
                key = f"{preset['key']}/{pose}"
                r = rows.setdefault(key, {"target": [], "capture": [], "slide": [], "slide_capture": [],
                                          "slide_truth": []})
                r["target"].append(float(err.mean()))
                r["capture"].append(float(cap_err[:, usable].mean()))
                r["slide"].append(sliding_mm(feet, truth_feet[..., 2], scale))
                r["slide_capture"].append(sliding_mm(cap_feet, truth_feet[..., 2]))
                r["slide_truth"].append(sliding_mm(truth_feet, truth_feet[..., 2]))
                print(f"{clip.name:40s} {key:28s} target {err.mean():6.2f} deg  capture {cap_err[:, usable].mean():6.2f}"
                      f"  slide {r['slide'][-1]:5.2f} (capture {r['slide_capture'][-1]:5.2f}, truth "
                      f"{r['slide_truth'][-1]:5.2f}) mm/frame", flush=True)
    print("\n| preset / pose | target deg | capture deg | added deg | foot slide mm/frame (target, capture, truth) |")
    print("|---|---|---|---|---|")
    for key, r in rows.items():
        t, c = np.mean(r["target"]), np.mean(r["capture"])
        print(f"| {key} | {t:.2f} | {c:.2f} | {t - c:+.2f} | {np.nanmean(r['slide']):.2f}, "
              f"{np.nanmean(r['slide_capture']):.2f}, {np.nanmean(r['slide_truth']):.2f} |")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

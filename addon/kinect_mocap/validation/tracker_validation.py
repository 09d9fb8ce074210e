"""`python -m kinect_mocap.validation.tracker_validation --out out/validate_tracker` (``make validate-tracker``):
the open tracker on rendered people, against its three naive baselines, with depth and monocular.

1. Render (cached): every clip of the split below on the MakeHuman body (``blender/render_people``),
   colour plus Kinect-like depth, into ``OUT/frames/<clip>/`` (TUM layout + truth.json). A folder is
   reused when its ``render_key.json`` says it was rendered with the same settings.
2. Track: the tracker (``tracker.pose.PoseTracker``) on every frame, with the depth (depth mode) and
   without it (monocular mode); the baselines from the same MediaPipe results (``tracker_eval``).
3. Measure (``tracker_eval``): detection, aligned / absolute error, bone direction, jitter, p99.9,
   per joint; then the tracker's joints through every filter and filter + solve
   (``core.pipeline.process_track``), and the default bake filter's solve baked in Blender, exported as BVH
   and re-imported (``validation.reimport``; ``--no-bake`` skips it).
4. Report: ``OUT/report.md`` and ``OUT/results.json`` with the issue's bars and whether each is met.

Split: the Bandai Namco clips in ``TUNE`` are the ones the tracker's parameters may be tuned on; the
held-out set, ``HELD_OUT_CMU`` (CMU, both naming conventions) plus ``HELD_OUT_BANDAI`` (other Bandai
clips), is what the bars are judged on (reported pooled and per part).
Blender is imported only by the render stage (``blender.render_people``), so this module stays pure.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import traceback
from dataclasses import asdict
from pathlib import Path

import numpy as np

from . import depth_image as di
from . import people

# (clip file, first BVH row, rows step, frames). Bandai is 30 fps (step 1); CMU 120 fps (step 4 = 30 Hz).
TUNE = (
    ("bandai_namco/dataset-1_bye_normal_001.bvh", 0, 1, 75),
    ("bandai_namco/dataset-1_punch_normal_001.bvh", 40, 1, 75),
    ("bandai_namco/dataset-1_kick_normal_001.bvh", 60, 1, 75),
    ("bandai_namco/dataset-1_walk_normal_001.bvh", 0, 1, 75),
)
HELD_OUT_CMU = (
    ("cmu/cmu_01_01_forward_jumps.bvh", 200, 4, 100),
    ("cmu/cmu_131_01_start_walk_stop.bvh", 0, 4, 100),
)
HELD_OUT_BANDAI = (
    ("bandai_namco/dataset-1_call_normal_001.bvh", 20, 1, 75),
    ("bandai_namco/dataset-1_slash_normal_001.bvh", 100, 1, 75),
    ("bandai_namco/dataset-1_respond_normal_001.bvh", 0, 1, 75),
)
# More Bandai clips to tune on (``--split tune-wide``: these and ``TUNE``): the tune split's p99.9 is its 5 worst of
# 4,500 joint-frames, too few to tell a change from noise. Not in ``all``, so the report stays comparable.
TUNE_MORE = (
    ("bandai_namco/dataset-1_bow_normal_001.bvh", 30, 1, 75),
    ("bandai_namco/dataset-1_byebye_normal_001.bvh", 20, 1, 75),
    ("bandai_namco/dataset-1_guide_normal_001.bvh", 5, 1, 75),
    ("bandai_namco/dataset-1_walk-left_normal_001.bvh", 30, 1, 75),
    ("bandai_namco/dataset-1_walk-right_normal_001.bvh", 30, 1, 75),
)
RENDER_VERSION = 1
SEED_OFFSET = {"tune": 0, "tune_more": 200, "held_out_cmu": 100, "held_out_bandai": 102}


def _render_key(entry, noise: di.KinectDepthNoise, seed: int) -> dict:
    clip, start, step, frames = entry
    return {"clip": clip, "start": start, "every": step, "frames": frames, "noise": asdict(noise),
            "seed": seed, "version": RENDER_VERSION}


def render_split(entries, data: Path, frames_dir: Path, noise: di.KinectDepthNoise, seed: int,
                 log=print) -> dict[str, Path]:
    """Render (or reuse) every clip; clip name -> its TUM folder."""
    out = {}
    for i, entry in enumerate(entries):
        clip, start, step, frames = entry
        name = Path(clip).stem
        folder = frames_dir / name
        key = _render_key(entry, noise, seed + i)
        stamp = folder / "render_key.json"
        if stamp.is_file() and (folder / "truth.json").is_file():
            try:
                if json.loads(stamp.read_text()) == key:
                    out[name] = folder
                    log(f"validate-tracker: {name}: cached frames reused")
                    continue
            except ValueError:
                pass
        from ..blender import render_people   # Blender only here
        t0 = time.perf_counter()
        render_people.render_tum(folder, clip=data / "bvh" / clip, frames=frames, start=start, every=step,
                                 noise=noise, shared_data=data, seed=seed + i)
        stamp.write_text(json.dumps(key) + "\n")
        log(f"validate-tracker: {name}: rendered {frames} frames in {time.perf_counter() - t0:.1f} s")
        out[name] = folder
    return out


def _code_version() -> str:
    """The checkout's commit (and whether the tracker or the validation had uncommitted changes)."""
    import subprocess
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True, text=True,
                              timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "../tracker", "."], cwd=here,
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + (" (uncommitted changes in tracker/ or validation/)" if dirty else "") if head else "unknown"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m kinect_mocap.validation.tracker_validation",
                                description=__doc__.splitlines()[0])
    p.add_argument("--out", default="out/validate_tracker", help="output folder (report.md, results.json, frames/)")
    p.add_argument("--data", type=Path, default=None, help="the shared data folder (default ../shared/data)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--render-only", action="store_true", help="render (or check the cache) and stop")
    p.add_argument("--split", choices=("all", "tune", "tune-wide", "held_out"), default="all")
    p.add_argument("--no-bake", dest="bake", action="store_false",
                   help="skip the Blender bake / BVH export / re-import of the default bake filter")
    p.add_argument("--verbose", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    from .__main__ import shared_data_dir
    args = build_parser().parse_args(argv)
    code = _code_version()   # before the long run: what is measured is what was checked out at its start
    data = args.data or shared_data_dir()
    if not (data / "bvh").is_dir() or not (data / "meshes" / "makehuman_mpfb2").is_dir():
        print(f"validate-tracker: no BVH clips or MakeHuman body under {data} (set KINECT_MOCAP_SHARED_DATA)",
              file=sys.stderr)
        return 2
    out = Path(args.out)
    frames_dir = out / "frames"
    frames_dir.mkdir(parents=True, exist_ok=True)
    noise = di.KinectDepthNoise()
    splits = {"tune": TUNE, "held_out_cmu": HELD_OUT_CMU, "held_out_bandai": HELD_OUT_BANDAI}
    groups = {"held_out": ("held_out_cmu", "held_out_bandai")}
    if args.split == "tune":
        splits = {"tune": TUNE}
    elif args.split == "tune-wide":
        splits = {"tune": TUNE, "tune_more": TUNE_MORE}
        groups = {"tune_wide": ("tune", "tune_more")}
    elif args.split == "held_out":
        splits = {k: v for k, v in splits.items() if k != "tune"}
    folders = {}
    # Noise seeds per clip: seed + SEED_OFFSET[split] + the clip's place in its split.
    for split, entries in splits.items():
        folders[split] = render_split(entries, data, frames_dir, noise, args.seed + SEED_OFFSET[split])
    if args.render_only:
        return 0
    from .tracker_eval import evaluate_splits, write_tracker_report
    t0 = time.perf_counter()
    try:
        bake_root = None
        if args.bake:
            from .reimport import available
            ok, why = available()
            bake_root = out / "bake" if ok else None
            if not ok:
                print(f"validate-tracker: no bake stage: {why}", file=sys.stderr)
        results = evaluate_splits(folders, log=print, bake_root=bake_root,
                                  groups=groups)
    except Exception:
        traceback.print_exc()
        return 1
    results["config"] = {
        "command": "python -m kinect_mocap.validation.tracker_validation " +
                   " ".join(argv if argv is not None else sys.argv[1:]),
        "split": {k: [list(e) for e in v] for k, v in splits.items()}, "depth_noise": asdict(noise),
        "seed": args.seed, "placement": asdict(people.Placement()), "data": str(data),
        "elapsed_eval_s": time.perf_counter() - t0, "code": code,
    }
    report = write_tracker_report(results, out)
    print(f"validate-tracker: report written to {report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

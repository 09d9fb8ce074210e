"""Measure the tracker's 33 -> 15 mapping on rendered people: fit HEAD_TOWARD_SHOULDERS and NECK_TOWARD_EARS
(``tracker.mapping.measure_fractions``) on the depth-lifted landmarks of one DEV clip, then report the joint
errors with the current and the fitted fractions on another clip (depth and monocular).

    .venv/bin/python tools/measure_tracker_mapping.py [--fit-clip NAME] [--check-clip NAME]

Renders with ``blender.render_people`` (real Blender) into a temporary folder; needs ../shared/data.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "addon"))

from kinect_mocap.blender import render_people  # noqa: E402
from kinect_mocap.tracker import mapping, sources  # noqa: E402
from kinect_mocap.tracker.pose import PoseTracker  # noqa: E402


def track(folder: Path, mode: str, weights=None):
    truth = np.array(json.loads((folder / "truth.json").read_text())["positions_mm"])
    src = sources.TumSource(str(folder))
    lm, joints = [], []
    with PoseTracker(None if mode == "mono" else src.intrinsics, weights=weights, monocular_hfov_deg=62.7) as tr:
        for f in src.frames():
            e = tr.process(f.rgb, None if mode == "mono" else f.depth_mm, f.timestamp_s)
            lm.append(e.landmarks_mm)
            joints.append(e.joints_mm)
    return np.array(lm), np.array(joints), truth


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--fit-clip", default="dataset-1_bye_normal_001.bvh")
    p.add_argument("--check-clip", default="dataset-1_bow_normal_001.bvh")
    args = p.parse_args()
    shared = render_people.default_shared_data() / "bvh" / "bandai_namco"
    tmp = Path(tempfile.mkdtemp(prefix="tracker_mapping_"))
    fit_dir, check_dir = tmp / "fit", tmp / "check"
    render_people.render_tum(fit_dir, clip=shared / args.fit_clip, frames=20, every=5)
    render_people.render_tum(check_dir, clip=shared / args.check_clip, frames=10, every=12)
    lm, _, truth = track(fit_dir, "depth")
    fit = mapping.measure_fractions(lm, truth)
    print(f"fit on {args.fit_clip}: head_toward_shoulders {fit['head_toward_shoulders']:.3f}, "
          f"neck_toward_ears {fit['neck_toward_ears']:.3f} ({fit['frames']} frames)")
    fitted = mapping.weight_matrix(fit["head_toward_shoulders"], fit["neck_toward_ears"])
    for name, w in (("current", None), ("fitted", fitted)):
        for mode in ("depth", "mono"):
            _, est, truth = track(check_dir, mode, w)
            err = np.linalg.norm(est - truth, axis=2)
            print(f"{name:8s} {mode:5s} on {args.check_clip}: mean {np.nanmean(err):.1f} mm, "
                  f"HEAD {np.nanmean(err[:, 0]):.1f}, NECK {np.nanmean(err[:, 1]):.1f}, TORSO {np.nanmean(err[:, 8]):.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""`python -m kinect_mocap.validation --out out/validate`: the fidelity report (``make validate``).

For every BVH clip in ../shared/data/bvh (every naming convention): truth in NiTE sensor space ->
Kinect-like noise -> each registered filter -> the solver -> (with Blender) bake, BVH export and
re-import -> metrics against the truth. For the real Kinect recordings in ../shared/data/kinect:
bone-length stability and jitter before and after filtering. Stages whose modules are missing are
skipped with a note in the report.
"""
from __future__ import annotations

import argparse
import fnmatch
import os
import sys
import time
import traceback
import warnings
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..core.joints import JOINT_INDEX, JOINTS, blender_to_nite
from . import metrics
from .bvh import load_bvh, mocap_to_nite_track
from .noise import KinectNoise, apply_noise
from .report import write_report

RAW = "none"
QUICK_FRAMES = 240
TRACE_JOINT = "RIGHT_HAND"
MIN_DEPTH_MM = 1200.0


def shared_data_dir() -> Path:
    env = os.environ.get("KINECT_MOCAP_SHARED_DATA")
    if env:
        return Path(env)
    here = Path(__file__).resolve()
    for parent in here.parents:
        cand = parent.parent / "shared" / "data"
        if (parent / "addon").is_dir() and cand.is_dir():
            return cand
    return Path.cwd().parent / "shared" / "data"


def discover_clips(data: Path, patterns: list[str] | None, quick: bool) -> list[Path]:
    every = sorted((data / "bvh").rglob("*.bvh"))
    if patterns:
        chosen = []
        for pat in patterns:
            p = Path(pat)
            if p.is_file():
                chosen.append(p)
                continue
            hits = [c for c in every if fnmatch.fnmatch(c.name, pat) or pat in c.name]
            if not hits:
                raise SystemExit(f"validation: --clips {pat!r} matches no BVH file under {data / 'bvh'}")
            chosen.extend(h for h in hits if h not in chosen)
        return chosen
    if quick:  # one clip of each naming convention
        picks, seen = [], set()
        for c in every:
            try:
                from .bvh import detect_convention, load_bvh as _lb
                conv = detect_convention(_lb(c).names)
            except Exception:  # a broken clip is reported by the full run
                continue
            if conv not in seen and "scaled" not in c.name:
                seen.add(conv)
                picks.append(c)
        return picks
    return every


def discover_recordings(data: Path) -> list[Path]:
    k = data / "kinect"
    found = sorted((k / "msrc12").glob("*.csv")) + sorted((k / "utkinect").glob("joints_*.txt")) + \
        sorted((k / "kinectfaker_v1").glob("*.csv")) + sorted((k / "kinectron_v2").glob("*.json"))
    return found


class Stages:
    """The other engineers' modules, imported defensively: a missing one becomes a note."""

    def __init__(self, notes: list[str]):
        self.notes = notes
        self.filters: dict = {}
        self.filter_track = None
        self.default_live = None
        self.default_bake = None
        self.process_track = None
        self.load_input = None
        self.fk = None
        self.limits = None
        try:
            from ..core import filters as f
            self.filters = dict(getattr(f, "FILTERS"))
            self.filter_track = getattr(f, "filter_track")
            self.default_live = getattr(f, "DEFAULT_LIVE_FILTER", None)
            self.default_bake = getattr(f, "DEFAULT_BAKE_FILTER", None)
        except (ImportError, AttributeError) as exc:
            notes.append(f"filters not measured: kinect_mocap.core.filters.FILTERS/filter_track unavailable ({exc})")
        try:
            from ..core.pipeline import process_track, load_input
            self.process_track = process_track
            self.load_input = load_input
        except ImportError as exc:
            notes.append(f"solver not measured: kinect_mocap.core.pipeline unavailable ({exc})")
        try:
            from ..core import solve
            self.fk = getattr(solve, "forward_kinematics")
        except (ImportError, AttributeError) as exc:
            notes.append(f"solver output not measured: kinect_mocap.core.solve.forward_kinematics unavailable ({exc})")
            self.process_track = None
        try:
            from ..core import limits
            self.limits = limits
        except ImportError:
            notes.append("DOF-limit violations not measured: kinect_mocap.core.limits does not exist yet")

    def solved_positions_mm(self, processed) -> np.ndarray:
        """(F, 15, 3) the solved skeleton's joints in sensor mm (the floor transform undone)."""
        m = processed.motion
        stretch = getattr(m, "stretch", None)   # the solver's length channels, when it has them
        out = self.fk(processed.fit, m.local_quats, m.root_location, **({} if stretch is None else {"stretch": stretch}))
        arm = np.asarray(out if not isinstance(out, (tuple, list)) else out[0], float)
        if arm.ndim != 3 or arm.shape[1:] != (len(JOINTS), 3):
            raise ValueError(f"forward_kinematics returned shape {arm.shape}, expected (F, 15, 3)")
        inv = np.linalg.inv(np.asarray(processed.floor_matrix, float))
        blender_m = arm @ inv[:3, :3].T + inv[:3, 3]
        return blender_to_nite(blender_m, bool(processed.track_filtered.mirrored))

    def dof(self, processed) -> dict | None:
        """DOF-limit violations of the solved motion, measured afresh from its rotations.

        A bone's parent-relative armature-space rotation is ``Q = R_rest L R_rest^T`` (L its local
        pose rotation, R_rest its rest frame), which core.limits decomposes into the thesis's ASF
        angles; each angle is compared with its range (a locked DOF with its lock value). Measured
        twice: against the limits the solver applied (the default, anatomical preset on this fitted
        skeleton: this checks the clamp) and against Table 1 as printed, from the T-pose (what the
        thesis's table would have clamped)."""
        if self.limits is None:
            return None
        from ..core.rotations import quat_to_matrix
        table = self.limits.thesis_limits()
        applied = self.limits.make_limits(self.limits.DEFAULT_LIMITS, processed.fit)
        rest = np.asarray(processed.fit.rest_frames, float)
        quats = np.asarray(processed.motion.local_quats, float)
        out = {}
        for label, lim in (("applied", applied), ("table", table)):
            angles, ranges = {}, {}
            for b, jl in lim.joints.items():
                q = rest[b] @ quat_to_matrix(quats[:, b]) @ rest[b].T
                angles[jl.bone] = np.degrees(lim.angles(b, q))
                lo, hi = jl.bounds()
                ranges[jl.bone] = [None if not (np.isfinite(a) and np.isfinite(c)) else
                                   (float(np.degrees(a)), float(np.degrees(c))) for a, c in zip(lo, hi)]
            out[label] = metrics.dof_violations(angles, ranges, tolerance_deg=0.5)
        return out


def figures(pred_mm: np.ndarray, truth_mm: np.ndarray) -> dict:
    aligned = metrics.align_to(pred_mm, truth_mm)
    out = metrics.summary(aligned, truth_mm, align=False)
    out["per_bone_deg"] = metrics.bone_direction_error_deg(aligned, truth_mm, align=False, per_bone=True)
    return out


def placed_truth(path: Path, clip, rate: float):
    """The truth with its hip-centre travel centred at 2.5 m, pushed back until nothing is nearer
    the camera than MIN_DEPTH_MM (a Kinect sees 0.8-4 m; long walks would walk through it)."""
    truth = mocap_to_nite_track(path, clip=clip, frame_rate=rate, anchor="centre", distance_mm=2500.0)
    near = float(np.nanmin(truth.positions_mm[..., 2]))
    if near < MIN_DEPTH_MM:
        truth = mocap_to_nite_track(path, clip=clip, frame_rate=rate, anchor="centre",
                                    distance_mm=2500.0 + MIN_DEPTH_MM - near)
    return in_sensor_range(truth)


def in_sensor_range(truth):
    """The longest run of frames a depth sensor could see whole: a walk longer than its range
    (core.sensor_range: 8 m) is cut to the part within it, as a real recording would be."""
    from ..core.sensor_range import out_of_range
    inside = ~out_of_range(truth.positions_mm).any(axis=1)
    if inside.all() or not inside.any():
        return truth
    edges = np.flatnonzero(np.diff(np.concatenate([[0], inside.astype(int), [0]])))
    starts, stops = edges[::2], edges[1::2]
    k = int(np.argmax(stops - starts))
    cut = truth.slice(int(starts[k]), int(stops[k]))
    cut.time_s = cut.time_s - cut.time_s[0]
    cut.meta = dict(cut.meta, cut_to_sensor_range=(int(starts[k]), int(stops[k]), len(truth)))
    return cut


def run_clip(path: Path, index: int, args, stages: Stages, noise: KinectNoise, filters: list[str],
             out_dir: Path, results: dict) -> None:
    notes: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        clip = load_bvh(path)
    notes += [str(w.message).split(": ", 1)[-1] for w in caught]
    truth = placed_truth(path, clip, args.rate)
    if truth.meta.get("reference_frame_dropped"):
        notes.append("T-pose reference frame 1 dropped")
    if truth.meta.get("cut_to_sensor_range"):
        a, b, n = truth.meta["cut_to_sensor_range"]
        notes.append(f"frames {a}..{b - 1} of {n} kept: the rest is beyond the sensor's 8 m")
    if args.quick and len(truth) > QUICK_FRAMES:
        truth = truth.slice(0, QUICK_FRAMES)
    noisy = apply_noise(truth, noise, seed=args.seed + index)
    t_mm = truth.positions_mm
    if args.limits_tables and stages.process_track is not None and stages.filter_track is not None:
        from .limits_tables import measure_clip
        measure_clip(path, index, truth, noise, args.seed, stages, results,
                     stages.default_live or RAW, stages.default_bake or RAW)
    entry = {"clip": path.name, "convention": truth.meta["convention"], "unit": truth.meta["unit"],
             "frames": len(truth), "source_fps": 1.0 / clip.frame_time,
             "distance_mm": truth.meta["distance_mm"], "notes": notes, "stages": {}}
    results["clips"].append(entry)
    st = entry["stages"]
    st["raw"] = figures(noisy.positions_mm, t_mm)
    trace = {"clip": path.name, "joint": TRACE_JOINT, "time_s": truth.time_s,
             "truth": None, "raw": None, "filters": {}}
    j = JOINT_INDEX[TRACE_JOINT]
    axis = int(np.argmax(np.nanvar(t_mm[:, j], axis=0)))
    trace["axis"] = "XYZ"[axis]
    trace["truth"] = t_mm[:, j, axis]
    trace["raw"] = noisy.positions_mm[:, j, axis]

    processed_for_bake = {}
    if stages.process_track is not None:
        # The solver on the noise-free truth: the error floor of the skeleton model itself.
        try:
            clean = stages.solved_positions_mm(stages.process_track(truth, filter_name=RAW))
            st["solve:truth (no noise)"] = figures(clean, t_mm)
        except Exception as exc:
            results["notes"].append(f"{path.name}: solver on the noise-free truth failed: {exc!r}")
    for name in filters:
        label = name
        if name != RAW:
            if stages.filter_track is None:
                continue
            try:
                t0 = time.perf_counter()
                filtered = stages.filter_track(noisy, name)
                dt = time.perf_counter() - t0
            except Exception as exc:
                results["notes"].append(f"{path.name}: filter {name!r} failed: {exc!r}")
                continue
            st[f"filter:{label}"] = figures(filtered.positions_mm, t_mm)
            st[f"filter:{label}"]["seconds"] = dt
            trace["filters"][label] = filtered.positions_mm[:, j, axis]
        if stages.process_track is None:
            continue
        try:
            t0 = time.perf_counter()
            processed = stages.process_track(noisy, filter_name=name)
            solved = stages.solved_positions_mm(processed)
            dt = time.perf_counter() - t0
        except Exception as exc:
            results["notes"].append(f"{path.name}: solver with filter {name!r} failed: {exc!r}")
            if args.verbose:
                traceback.print_exc()
            continue
        st[f"solve:{label}"] = figures(solved, t_mm)
        st[f"solve:{label}"]["seconds"] = dt
        try:
            v = stages.dof(processed)
            if v is not None:
                fig = st[f"solve:{label}"]
                fig["dof_violation_fraction"] = v["applied"]["_all"]["fraction"]
                fig["dof_violation_max_deg"] = v["applied"]["_all"]["max_deg"]
                fig["dof_table_violation_fraction"] = v["table"]["_all"]["fraction"]
                fig["dof_table_violation_max_deg"] = v["table"]["_all"]["max_deg"]
                fig["dof_worst_bones"] = sorted(
                    (k for k in v["applied"] if k != "_all" and v["applied"][k]["fraction"] > 0),
                    key=lambda k: -v["applied"][k]["fraction"])[:3]
        except Exception as exc:
            results["notes"].append(f"{path.name}: DOF violations with filter {name!r} failed: {exc!r}")
        processed_for_bake[label] = (processed, solved)
    if results.get("trace") is None or path.name == args.trace_clip:
        results["trace"] = trace

    if args.blender and processed_for_bake:
        if args.reimport_all:
            wanted = list(processed_for_bake)
        else:  # the bake default only, so the table's rows cover the same takes
            first = stages.default_bake if stages.default_bake in filters else next(iter(processed_for_bake))
            wanted = [first] if first in processed_for_bake else []
            if not wanted:
                results["notes"].append(f"{path.name}: no Blender re-import: the solver failed with {first!r}")
        for label in wanted:
            processed, solved = processed_for_bake[label]
            try:
                from .reimport import bake_export_reimport
                bvh_dir = out_dir / "bvh"
                bvh_dir.mkdir(parents=True, exist_ok=True)
                r = bake_export_reimport(processed, bvh_dir / f"{path.stem}__{label}.bvh")
            except Exception as exc:
                results["notes"].append(f"{path.name}: Blender bake/export/re-import with {label!r} failed: {exc!r}")
                if args.verbose:
                    traceback.print_exc()
                continue
            back = r["positions_mm"]
            n = min(len(back), len(t_mm))
            if len(back) != len(t_mm):
                notes.append(f"re-imported BVH has {len(back)} frames, the take {len(t_mm)}")
            fig = figures(back[:n], t_mm[:n])
            fig["vs_solver_mm"] = float(np.nanmean(np.linalg.norm(back[:n] - solved[:n], axis=-1)))
            fig.update({k: r[k] for k in ("bake_s", "export_s", "import_s")})
            st[f"reimport:{label}"] = fig


def run_recording(path: Path, stages: Stages, filters: list[str], results: dict, quick: bool,
                  args_limits_tables: bool = False) -> None:
    if stages.load_input is None:
        return
    try:
        track = stages.load_input(path)
    except Exception as exc:
        results["notes"].append(f"{path.name}: could not load the Kinect recording: {exc}")
        return
    if quick and len(track) > 2 * QUICK_FRAMES:
        track = track.slice(0, 2 * QUICK_FRAMES)
    rec = {"recording": f"{path.parent.name}/{path.name}", "frames": len(track), "stages": {}}
    if args_limits_tables and stages.filter_track is not None:
        from .limits_tables import measure_recording
        measure_recording(rec["recording"], track, stages, results, stages.default_live or RAW,
                          stages.default_bake or RAW)
    results["kinect"].append(rec)

    def stat(p):
        return {"bone_std_mm": metrics.mean_bone_length_std_mm(p), "jitter": metrics.jitter(p)}

    rec["stages"]["raw"] = stat(track.positions_mm)
    for name in filters:
        if name == RAW or stages.filter_track is None:
            continue
        try:
            rec["stages"][f"filter:{name}"] = stat(stages.filter_track(track, name).positions_mm)
        except Exception as exc:
            results["notes"].append(f"{path.name}: filter {name!r} failed: {exc!r}")
    if stages.process_track is not None:
        name = stages.default_bake or (filters[0] if filters else RAW)
        try:
            solved = stages.solved_positions_mm(stages.process_track(track, filter_name=name))
            rec["stages"][f"solve:{name}"] = stat(solved)
        except Exception as exc:
            results["notes"].append(f"{path.name}: solver with filter {name!r} failed: {exc!r}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m kinect_mocap.validation", description=__doc__.splitlines()[0])
    p.add_argument("--out", default="out/validate", help="output folder (report.md, results.json, PNGs)")
    p.add_argument("--clips", nargs="*", help="BVH files, or names / globs of clips under ../shared/data/bvh")
    p.add_argument("--filters", nargs="*", help="filter names (default: every registered filter and 'none')")
    p.add_argument("--quick", action="store_true",
                   help=f"one clip per naming convention, first {QUICK_FRAMES} frames, fewer recordings")
    p.add_argument("--seed", type=int, default=0, help="noise seed (clip i uses seed + i)")
    p.add_argument("--rate", type=float, default=30.0, help="resample the truth to this sensor rate (Hz)")
    p.add_argument("--no-blender", dest="blender", action="store_false",
                   help="skip the Blender bake / BVH export / re-import stage")
    p.add_argument("--reimport-all", action="store_true", help="re-import every filter's bake, not only the default")
    p.add_argument("--no-kinect", dest="kinect", action="store_false", help="skip the real Kinect recordings")
    p.add_argument("--trace-clip", default="dataset-1_punch_normal_001.bvh", help="clip whose joint trace is plotted")
    p.add_argument("--data", type=Path, default=None, help="the shared data folder (default ../shared/data)")
    p.add_argument("--no-limits-tables", dest="limits_tables", action="store_false",
                   help="skip the joint-limit tables (clean solve per preset, noise sweep, cross-dataset split)")
    p.add_argument("--verbose", action="store_true")
    for f in KinectNoise.__dataclass_fields__.values():
        if isinstance(f.default, (int, float)) and not isinstance(f.default, bool):
            p.add_argument(f"--noise-{f.name.replace('_', '-')}", dest=f"noise_{f.name}", type=float,
                           default=None, help=f"noise model: {f.name} (default {f.default})")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    started = time.perf_counter()
    data = args.data or shared_data_dir()
    if not (data / "bvh").is_dir():
        print(f"validation: no BVH clips: {data / 'bvh'} does not exist (set KINECT_MOCAP_SHARED_DATA)",
              file=sys.stderr)
        return 2
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    changes = {k[len("noise_"):]: v for k, v in vars(args).items() if k.startswith("noise_") and v is not None}
    noise = KinectNoise(**{k: (int(v) if isinstance(KinectNoise.__dataclass_fields__[k].default, int) else v)
                           for k, v in changes.items()})
    results: dict = {"clips": [], "kinect": [], "notes": [], "trace": None}
    stages = Stages(results["notes"])
    registered = list(stages.filters)
    filters = args.filters if args.filters else [RAW] + [n for n in registered if n != RAW]
    unknown = [f for f in filters if f != RAW and f not in stages.filters]
    if unknown and stages.filters:
        print(f"validation: unknown filter(s) {', '.join(unknown)}; registered: {', '.join(registered)}",
              file=sys.stderr)
        return 2
    if args.blender:
        from .reimport import available
        ok, why = available()
        if not ok:
            results["notes"].append(f"Blender re-import not measured: {why}")
            args.blender = False
    clips = discover_clips(data, args.clips, args.quick)
    results["config"] = {
        "command": "python -m kinect_mocap.validation " + " ".join(argv if argv is not None else sys.argv[1:]),
        "noise": asdict(noise), "seed": args.seed, "rate_hz": args.rate, "filters": filters,
        "placement": f"hip-centre travel centred 2.5 m from the camera (further if any joint came nearer "
                     f"than {MIN_DEPTH_MM / 1000:g} m), camera 0.8 m above the floor",
        "quick": args.quick, "data": str(data),
        "default_live_filter": stages.default_live, "default_bake_filter": stages.default_bake,
    }
    for i, path in enumerate(clips):
        t0 = time.perf_counter()
        try:
            run_clip(path, i, args, stages, noise, filters, out_dir, results)
        except Exception as exc:
            results["notes"].append(f"{path.name}: failed: {exc!r}")
            if args.verbose:
                traceback.print_exc()
        print(f"validation: {path.name}: {time.perf_counter() - t0:.1f} s", flush=True)
    if args.kinect:
        recordings = discover_recordings(data)
        if args.quick:
            recordings = recordings[:: max(1, len(recordings) // 4)][:4]
        for path in recordings:
            run_recording(path, stages, filters, results, args.quick, args.limits_tables)
    results["elapsed_s"] = time.perf_counter() - started
    report = write_report(results, out_dir)
    print(f"validation: report written to {report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

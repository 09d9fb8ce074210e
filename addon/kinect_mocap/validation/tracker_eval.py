"""The tracker against the rendered body's truth, next to three naive baselines from the same MediaPipe run.

Pure (no bpy); runs the tracker (``tracker.pose.PoseTracker``) on a rendered TUM folder in depth and in
monocular mode. The baselines use the very MediaPipe results the tracker saw in the depth run (MediaPipe
never sees the depth, so both modes get the same landmarks), each mapped to the 15 joints with the
tracker's own 33 -> 15 mapping (``tracker.mapping``):

* (a) ``world_2d``: MediaPipe's world landmarks placed by the translation that best fits the 2D landmarks
  (weighted least squares on the projection, visibility weights);
* (b) ``depth_5x5``: each 2D landmark lifted by the median of the valid depth in its 5x5 window
  (NaN without one: the joint is missing);
* (c) ``world_on_depth``: the world-landmark shape placed rigidly (Kabsch rotation + translation) on the
  landmarks (b) lifted.

Figures per take: detection rate over the frames where the whole body is in view (every truth joint
projects inside the image), mean joint error after one similarity alignment per take (rotation,
translation and scale, Umeyama), absolute error in sensor space (no alignment: what depth buys), bone
direction error (aligned), jitter (RMS second difference, aligned, mm/frame²) and p99.9 (aligned).
A method's error figures cover the joint-frames it reported; ``coverage`` says how many that was.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from ..core.joints import JOINTS
from . import metrics

METHODS = ("tracker", "world_2d", "depth_5x5", "world_on_depth")
BASELINES = ("world_2d", "depth_5x5", "world_on_depth")
BASELINE_LABEL = {"world_2d": "(a) world landmarks placed by the 2D fit",
                  "depth_5x5": "(b) 2D landmarks lifted by the 5x5 median depth",
                  "world_on_depth": "(c) world shape placed rigidly on (b)"}
MODES = ("depth", "monocular")
BARS_DEPTH = {"aligned_mm": 0.7, "absolute_mm": 0.7, "direction_deg": 0.75, "p999_mm": 0.5}
BARS_MONO = {"direction_deg": 0.85, "aligned_mm": 0.8}
MIN_DETECTION = 0.99


# -- geometry ------------------------------------------------------------------------------------

def similarity_align(pred, truth) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) minimising sum |s R p + t - q|^2 over the joint-frames finite in both (Umeyama 1991)."""
    p = np.asarray(pred, float).reshape(-1, 3)
    q = np.asarray(truth, float).reshape(-1, 3)
    ok = np.isfinite(p).all(1) & np.isfinite(q).all(1)
    p, q = p[ok], q[ok]
    if len(p) < 3:
        raise ValueError(f"similarity_align: need at least 3 valid points, got {len(p)}")
    pc, qc = p.mean(0), q.mean(0)
    a, b = p - pc, q - qc
    u, sv, vt = np.linalg.svd(a.T @ b / len(p))
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    dm = np.diag([1.0, 1.0, d])
    r = vt.T @ dm @ u.T
    var = (a ** 2).sum() / len(p)
    s = float((sv * np.diag(dm)).sum() / var) if var > 0 else 1.0
    return s, r, qc - s * r @ pc


def apply_similarity(points, s, r, t) -> np.ndarray:
    return s * np.asarray(points, float) @ np.asarray(r).T + t


def back_project(px, z_mm, fx, fy, cx, cy) -> np.ndarray:
    px = np.asarray(px, float)
    z = np.asarray(z_mm, float)
    return np.stack([(px[..., 0] - cx) * z / fx, -(px[..., 1] - cy) * z / fy, z], axis=-1)


def fit_translation(shape_mm, px, weight, cam) -> np.ndarray:
    """Baseline (a)'s placement: the translation t for which ``shape_mm + t`` projects onto ``px`` best
    (weighted linear least squares of the cross-multiplied projection, reweighted twice by 1/depth)."""
    ok = np.isfinite(px).all(1) & np.isfinite(shape_mm).all(1) & (weight > 0)
    if ok.sum() < 3:
        return np.full(3, np.nan)
    s, p, w = shape_mm[ok], px[ok], weight[ok]
    du, dv = p[:, 0] - cam["cx"], -(p[:, 1] - cam["cy"])
    t = np.array([0.0, 0.0, 2500.0])
    for _ in range(3):
        sw = np.repeat(np.sqrt(w) / np.maximum(s[:, 2] + t[2], 100.0), 2)
        a = np.zeros((2 * len(s), 3))
        b = np.zeros(2 * len(s))
        a[0::2, 0], a[0::2, 2], b[0::2] = cam["fx"], -du, du * s[:, 2] - cam["fx"] * s[:, 0]
        a[1::2, 1], a[1::2, 2], b[1::2] = cam["fy"], -dv, dv * s[:, 2] - cam["fy"] * s[:, 1]
        t = np.linalg.lstsq(a * sw[:, None], b * sw, rcond=None)[0]
    return t


def median_depth_5x5(depth_mm: np.ndarray, px: np.ndarray) -> np.ndarray:
    """(33,) the median valid depth (mm) in the 5x5 window at each landmark's pixel, NaN without one."""
    h, w = depth_mm.shape
    out = np.full(len(px), np.nan)
    for i, (u, v) in enumerate(px):
        if not (np.isfinite(u) and np.isfinite(v)):
            continue
        ui, vi = int(round(u)), int(round(v))
        if not (0 <= ui < w and 0 <= vi < h):
            continue
        win = depth_mm[max(vi - 2, 0):vi + 3, max(ui - 2, 0):ui + 3]
        vals = win[win > 0]
        if vals.size:
            out[i] = float(np.median(vals))
    return out


def kabsch(src, dst) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) with R src + t ~ dst (rigid, no scale) over rows finite in both."""
    ok = np.isfinite(src).all(1) & np.isfinite(dst).all(1)
    a, b = src[ok], dst[ok]
    ac, bc = a.mean(0), b.mean(0)
    u, _, vt = np.linalg.svd((a - ac).T @ (b - bc))
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r, bc - r @ ac


def baselines(mp, depth_mm, cam, weights) -> dict[str, np.ndarray]:
    """The three baselines' (15, 3) joints (sensor mm) from one MediaPipeResult-like object."""
    from ..tracker.mapping import map_points
    from ..tracker.pose import mp_world_to_sensor
    nan = np.full((len(JOINTS), 3), np.nan)
    if not mp.detected:
        return {k: nan.copy() for k in BASELINES}
    shape = mp_world_to_sensor(mp.world_m)
    out = {}
    t = fit_translation(shape, mp.landmarks_px, np.asarray(mp.visibility, float), cam)
    out["world_2d"] = map_points(shape + t, weights)
    if depth_mm is None:
        out["depth_5x5"] = nan.copy()
        out["world_on_depth"] = nan.copy()
        return out
    z = median_depth_5x5(depth_mm, mp.landmarks_px)
    lifted = back_project(mp.landmarks_px, z, cam["fx"], cam["fy"], cam["cx"], cam["cy"])
    out["depth_5x5"] = map_points(lifted, weights)
    if (np.isfinite(lifted).all(1)).sum() >= 3:
        r, tt = kabsch(shape, lifted)
        out["world_on_depth"] = map_points(shape @ r.T + tt, weights)
    else:
        out["world_on_depth"] = nan.copy()
    return out


# -- running the tracker on a rendered folder ----------------------------------------------------

def _read_index(path: Path) -> list[tuple[float, str]]:
    rows = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            t, f = line.split()[:2]
            rows.append((float(t), f))
    return rows


def track_folder(folder, log=None) -> dict:
    """Run the tracker on a rendered folder in both modes, and the baselines from the depth run's
    MediaPipe results. Returns arrays per method and mode: (F, 15, 3) sensor mm, NaN where missing."""
    import cv2
    from ..tracker import mapping
    from ..tracker.pose import Intrinsics, PoseTracker
    from .people import load_truth
    folder = Path(folder)
    truth = load_truth(folder)
    cam = json.loads((folder / "camera.json").read_text())
    intr = Intrinsics(cam["fx"], cam["fy"], cam["cx"], cam["cy"], int(cam["width"]), int(cam["height"]))
    rgb_rows = _read_index(folder / "rgb.txt")
    depth_rows = _read_index(folder / "depth.txt")
    n = len(rgb_rows)
    hfov = math.degrees(2 * math.atan(cam["width"] / 2 / cam["fx"]))
    res = {m: {k: np.full((n, len(JOINTS), 3), np.nan) for k in METHODS} for m in MODES}
    conf = {m: np.zeros((n, len(JOINTS))) for m in MODES}
    detected = {m: np.zeros(n, bool) for m in MODES}
    from_depth = np.zeros((n, len(JOINTS)), bool)
    seconds = {m: [] for m in MODES}
    trackers = {"depth": PoseTracker(intr), "monocular": PoseTracker(None, monocular_hfov_deg=hfov)}
    weights = trackers["depth"].weights if getattr(trackers["depth"], "weights", None) is not None \
        else mapping.WEIGHTS
    info = {"monocular_hfov_deg": hfov, "settings": {}}
    try:
        for k in MODES:
            s = getattr(trackers[k], "settings", None)
            info["settings"][k] = s() if callable(s) else s
    except Exception:   # settings are diagnostics only
        pass
    try:
        for i in range(n):
            bgr = cv2.imread(str(folder / rgb_rows[i][1]), cv2.IMREAD_COLOR)
            if bgr is None:
                raise ValueError(f"{folder / rgb_rows[i][1]}: cannot read the colour frame")
            rgb = np.ascontiguousarray(bgr[..., ::-1])
            raw = cv2.imread(str(folder / depth_rows[i][1]), cv2.IMREAD_UNCHANGED)
            depth_mm = np.round(raw.astype(np.float64) * (1000.0 / cam["depth_scale"])).astype(np.uint16)
            t = rgb_rows[i][0]
            for mode in MODES:
                t0 = time.perf_counter()
                est = trackers[mode].process(rgb, depth_mm if mode == "depth" else None, t)
                seconds[mode].append(time.perf_counter() - t0)
                detected[mode][i] = bool(est.detected)
                if est.detected:
                    res[mode]["tracker"][i] = est.joints_mm
                    conf[mode][i] = est.confidence
                    if mode == "depth" and getattr(est, "from_depth", None) is not None:
                        from_depth[i] = np.asarray(est.from_depth, bool)
                b = baselines(est.mediapipe, depth_mm if mode == "depth" else None, cam, weights)
                for key, val in b.items():
                    res[mode][key][i] = val
    finally:
        for tr in trackers.values():
            tr.close()
    # The baselines of monocular mode are (a) only; (b) and (c) need depth.
    return {"truth": truth, "results": res, "confidence": conf, "detected": detected, "from_depth": from_depth,
            "process_ms": {m: 1000.0 * float(np.mean(seconds[m])) if seconds[m] else float("nan") for m in MODES},
            "process_ms_p95": {m: 1000.0 * float(np.percentile(seconds[m], 95)) if seconds[m] else float("nan")
                               for m in MODES},
            "info": info, "frames": n}


# -- figures -------------------------------------------------------------------------------------

def take_figures(pred, truth, in_view, detected=None) -> dict:
    """The headline figures of one method on one take, plus the per-joint errors and raw error pools."""
    p = np.asarray(pred, float)
    t = np.asarray(truth, float)
    have = np.isfinite(p).all(-1)
    frame_ok = have.all(1) if detected is None else np.asarray(detected, bool) & have.any(1)
    iv = np.asarray(in_view, bool)
    out = {"frames": int(len(p)), "in_view_frames": int(iv.sum()),
           "detection": float(frame_ok[iv].mean()) if iv.any() else float("nan"),
           "coverage": float(have.mean()),
           "per_joint_coverage": {j: float(have[:, k].mean()) for k, j in enumerate(JOINTS)}}
    if have.sum() < 3:
        out.update({k: float("nan") for k in ("aligned_mm", "absolute_mm", "direction_deg", "p999_mm", "jitter")})
        out["errors_aligned"] = np.zeros(0)
        out["errors_absolute"] = np.zeros(0)
        out["errors_direction"] = np.zeros(0)
        return out
    s, r, tr = similarity_align(p, t)
    a = apply_similarity(p, s, r, tr)
    e_al = np.linalg.norm(a - t, axis=-1)
    e_abs = np.linalg.norm(p - t, axis=-1)
    dirs = metrics.bone_direction_errors_deg(a, t, align=False)
    e_dir = np.concatenate(list(dirs.values()))
    e_dir = e_dir[np.isfinite(e_dir)]
    out.update({
        "aligned_mm": float(np.nanmean(e_al)), "absolute_mm": float(np.nanmean(e_abs)),
        "direction_deg": float(e_dir.mean()) if e_dir.size else float("nan"),
        "p999_mm": float(np.nanpercentile(e_al, 99.9)), "jitter": metrics.jitter(a),
        "truth_jitter": metrics.jitter(t), "scale": s,
        "per_joint_aligned_mm": {j: float(np.nanmean(e_al[:, k])) if np.isfinite(e_al[:, k]).any() else float("nan")
                                 for k, j in enumerate(JOINTS)},
        "per_joint_absolute_mm": {j: float(np.nanmean(e_abs[:, k])) if np.isfinite(e_abs[:, k]).any()
                                  else float("nan") for k, j in enumerate(JOINTS)},
        "per_bone_deg": {b: float(np.nanmean(v)) if np.isfinite(v).any() else float("nan") for b, v in dirs.items()},
        "errors_aligned": e_al[np.isfinite(e_al)], "errors_absolute": e_abs[np.isfinite(e_abs)],
        "errors_direction": e_dir,
    })
    return out


def pooled(takes: list[dict]) -> dict:
    """Figures over several takes: errors pooled over every joint-frame, detection over every in-view frame."""
    def cat(key):
        arrs = [t[key] for t in takes if key in t and len(t[key])]
        return np.concatenate(arrs) if arrs else np.zeros(0)
    al, ab, di = cat("errors_aligned"), cat("errors_absolute"), cat("errors_direction")
    iv = sum(t["in_view_frames"] for t in takes)
    det = sum(t["detection"] * t["in_view_frames"] for t in takes if np.isfinite(t["detection"]))
    jit = [t["jitter"] for t in takes if np.isfinite(t.get("jitter", np.nan))]
    tj = [t["truth_jitter"] for t in takes if np.isfinite(t.get("truth_jitter", np.nan))]
    out = {"takes": len(takes), "in_view_frames": iv, "detection": det / iv if iv else float("nan"),
           "aligned_mm": float(al.mean()) if al.size else float("nan"),
           "absolute_mm": float(ab.mean()) if ab.size else float("nan"),
           "direction_deg": float(di.mean()) if di.size else float("nan"),
           "p999_mm": float(np.percentile(al, 99.9)) if al.size else float("nan"),
           "jitter": float(np.mean(jit)) if jit else float("nan"),
           "truth_jitter": float(np.mean(tj)) if tj else float("nan"),
           "coverage": float(np.mean([t["coverage"] for t in takes])) if takes else float("nan")}
    per = {}
    for key in ("per_joint_aligned_mm", "per_joint_absolute_mm", "per_bone_deg", "per_joint_coverage"):
        names = takes[0].get(key, {}).keys() if takes else []
        per[key] = {n: float(np.nanmean([t[key][n] for t in takes if key in t])) for n in names}
    out.update(per)
    return out


def _strip(fig: dict) -> dict:
    return {k: v for k, v in fig.items() if not k.startswith("errors_")}


def pipeline_figures(track_mm, conf, times, truth, in_view, filters=None, bake_dir=None) -> dict:
    """The tracker's joints through each filter and through filter + solve (core.pipeline); with
    ``bake_dir``, the default bake filter's solve also baked in Blender, exported as BVH and re-imported
    (``validation.reimport``), measured as ``bake:<filter>``."""
    from ..core.filters import FILTERS, filter_track
    from ..core.pipeline import process_track
    from ..core.track import JointTrack
    from .__main__ import Stages
    stages = Stages([])
    p = np.asarray(track_mm, float).copy()
    c = np.asarray(conf, float).copy()
    bad = ~np.isfinite(p).all(-1)
    p[bad] = np.nan
    c[bad] = 0.0
    t = np.asarray(times, float) - float(times[0])
    track = JointTrack(time_s=t, frame_index=np.arange(len(t), dtype=np.int64), positions_mm=p, confidence=c,
                       source="rendered", meta={"nominal_fps": 30.0})
    out = {}
    names = list(filters) if filters else ["none"] + [n for n in FILTERS if n != "none"]
    for name in names:
        try:
            if name != "none":
                f = filter_track(track, name)
                out[f"filter:{name}"] = take_figures(f.positions_mm, truth, in_view)
            processed = process_track(track, filter_name=name)
            out[f"solve:{name}"] = take_figures(stages.solved_positions_mm(processed), truth, in_view)
        except Exception as exc:   # a stage failing on tracker noise is itself a finding
            out[f"solve:{name}"] = {"error": repr(exc)}
            continue
        if bake_dir is not None and name == stages.default_bake:
            try:
                from .reimport import bake_export_reimport
                Path(bake_dir).mkdir(parents=True, exist_ok=True)
                r = bake_export_reimport(processed, Path(bake_dir) / f"{name}.bvh")
                back = r["positions_mm"]
                n = min(len(back), len(truth))
                out[f"bake:{name}"] = take_figures(back[:n], np.asarray(truth)[:n], np.asarray(in_view)[:n])
            except Exception as exc:
                out[f"bake:{name}"] = {"error": repr(exc)}
    return out


def paired_figures(tracker, baseline, truth, in_view) -> tuple[dict, dict]:
    """The tracker and a baseline measured on the same joint-frames: those both reported (a baseline that
    drops the hard joint-frames, (b) at a silhouette edge, is not compared with the tracker on all of them)."""
    both = np.isfinite(tracker).all(-1) & np.isfinite(baseline).all(-1)
    t = np.where(both[..., None], tracker, np.nan)
    b = np.where(both[..., None], baseline, np.nan)
    return take_figures(t, truth, in_view), take_figures(b, truth, in_view)


def _summarise(per_method, pipe_takes, speed, per_pair=None) -> dict:
    sp = {"methods": {}, "pipeline": {}, "paired": {},
          "process_ms": {m: float(np.mean(speed[m])) if speed[m] else float("nan") for m in MODES}}
    for mode in MODES:
        sp["methods"][mode] = {k: pooled(v) for k, v in per_method[mode].items() if v}
        sp["paired"][mode] = {k: {"tracker": pooled(v["tracker"]), "baseline": pooled(v["baseline"])}
                              for k, v in (per_pair or {}).get(mode, {}).items() if v["tracker"]}
    for key, v in pipe_takes.items():
        ok = [x for x in v if "error" not in x]
        if ok:
            sp["pipeline"][key] = pooled(ok)
        errors = [x["error"] for x in v if "error" in x]
        if errors:
            sp["pipeline"].setdefault(key, {})["errors"] = errors
    sp["bars"] = bars(sp["methods"], sp["paired"])
    return sp


def _from_depth(takes: dict, splits) -> dict:
    """Per joint, the share of the depth tracker's frames whose 3D came from the depth image (frame-weighted)."""
    chosen = [t for t in takes.values() if t["split"] in splits and "from_depth" in t]
    total = sum(t["frames"] for t in chosen)
    return {j: sum(t["from_depth"][j] * t["frames"] for t in chosen) / total if total else float("nan")
            for j in JOINTS}


def evaluate_splits(folders: dict[str, dict[str, Path]], log=print, bake_root=None,
                    groups: dict[str, tuple[str, ...]] | None = None) -> dict:
    """Track and measure every rendered folder; figures per take, pooled per split, and pooled per
    group of splits (``groups``: name -> the splits it pools, e.g. every held-out split)."""
    results = {"splits": {}, "takes": {}}
    pools = {}
    for split, takes in folders.items():
        per_method = {m: {k: [] for k in METHODS} for m in MODES}
        per_pair = {m: {k: {"tracker": [], "baseline": []} for k in BASELINES} for m in MODES}
        pipe_takes: dict[str, list] = {}
        speed = {m: [] for m in MODES}
        for name, folder in takes.items():
            t0 = time.perf_counter()
            run = track_folder(folder)
            truth = run["truth"]
            iv = np.asarray(truth["in_view"], bool)
            tpos = truth["positions_mm"]
            entry = {"split": split, "frames": run["frames"], "process_ms": run["process_ms"],
                     "process_ms_p95": run["process_ms_p95"], "methods": {},
                     "from_depth": {j: float(run["from_depth"][:, k].mean()) for k, j in enumerate(JOINTS)}}
            for mode in MODES:
                entry["methods"][mode] = {}
                for k in METHODS:
                    if mode == "monocular" and k in ("depth_5x5", "world_on_depth"):
                        continue
                    det = run["detected"][mode] if k == "tracker" else None
                    fig = take_figures(run["results"][mode][k], tpos, iv, det)
                    per_method[mode][k].append(fig)
                    entry["methods"][mode][k] = _strip(fig)
                    if k != "tracker":
                        ft, fb = paired_figures(run["results"][mode]["tracker"], run["results"][mode][k], tpos, iv)
                        per_pair[mode][k]["tracker"].append(ft)
                        per_pair[mode][k]["baseline"].append(fb)
                speed[mode].append(run["process_ms"][mode])
            for mode in MODES:
                pf = pipeline_figures(run["results"][mode]["tracker"], run["confidence"][mode],
                                      np.asarray(truth["timestamps_s"]), tpos, iv,
                                      bake_dir=None if bake_root is None else Path(bake_root) / name / mode)
                for k, v in pf.items():
                    pipe_takes.setdefault(f"{mode}|{k}", []).append(v)
                entry.setdefault("pipeline", {})[mode] = {k: _strip(v) for k, v in pf.items()}
            results["takes"][name] = entry
            log(f"validate-tracker: {name}: tracked {run['frames']} frames in {time.perf_counter() - t0:.1f} s "
                f"(depth {run['process_ms']['depth']:.0f} ms/frame, monocular {run['process_ms']['monocular']:.0f})")
        pools[split] = (per_method, pipe_takes, speed, per_pair)
        results["splits"][split] = _summarise(per_method, pipe_takes, speed, per_pair)
        results["splits"][split]["from_depth"] = _from_depth(results["takes"], [split])
    for group, members in (groups or {}).items():
        members = [m for m in members if m in pools]
        if not members:
            continue
        per_method = {m: {k: [x for s in members for x in pools[s][0][m][k]] for k in METHODS} for m in MODES}
        keys = {k for s in members for k in pools[s][1]}
        pipe_takes = {k: [x for s in members for x in pools[s][1].get(k, [])] for k in keys}
        speed = {m: [x for s in members for x in pools[s][2][m]] for m in MODES}
        per_pair = {m: {k: {w: [x for s in members for x in pools[s][3][m][k][w]] for w in ("tracker", "baseline")}
                        for k in BASELINES} for m in MODES}
        results["splits"][group] = _summarise(per_method, pipe_takes, speed, per_pair)
        results["splits"][group]["members"] = members
        results["splits"][group]["from_depth"] = _from_depth(results["takes"], members)
    return results


def bars(methods: dict, paired: dict | None = None) -> dict:
    """The issue's bars on pooled figures. With depth, each figure against the baseline it is hardest to
    beat: for every baseline the tracker and the baseline are measured on the joint-frames both reported
    (``paired``), and the largest tracker / baseline ratio is the one judged. Monocular: against (a)."""
    out = {"depth": {}, "monocular": {}}
    paired = paired or {}
    d = methods.get("depth", {})
    tr = d.get("tracker")
    if tr:
        for fig, ratio in BARS_DEPTH.items():
            cands = {}
            for b in BASELINES:
                pr = paired.get("depth", {}).get(b)
                t_v, b_v = (pr["tracker"][fig], pr["baseline"][fig]) if pr else (tr[fig], d.get(b, {}).get(fig, np.nan))
                if np.isfinite(t_v) and np.isfinite(b_v) and b_v > 0:
                    cands[b] = (t_v / b_v, t_v, b_v)
            if not cands:
                continue
            best = max(cands, key=lambda k: cands[k][0])
            got, t_v, b_v = cands[best]
            out["depth"][fig] = {"tracker": t_v, "best_baseline": best, "baseline": b_v, "ratio": got, "bar": ratio,
                                 "met": bool(got <= ratio),
                                 "ratios": {k: v[0] for k, v in cands.items()}}
        out["depth"]["detection"] = {"tracker": tr["detection"], "bar": MIN_DETECTION,
                                     "met": bool(tr["detection"] >= MIN_DETECTION)}
    m = methods.get("monocular", {})
    if m.get("tracker") and m.get("world_2d"):
        pr = paired.get("monocular", {}).get("world_2d")
        for fig, ratio in BARS_MONO.items():
            t_v, base = (pr["tracker"][fig], pr["baseline"][fig]) if pr else (m["tracker"][fig], m["world_2d"][fig])
            got = t_v / base if base > 0 else float("nan")
            out["monocular"][fig] = {"tracker": t_v, "best_baseline": "world_2d", "baseline": base,
                                     "ratio": got, "bar": ratio, "met": bool(got <= ratio)}
    return out


# -- report --------------------------------------------------------------------------------------

def _f(v, spec="{:.1f}"):
    try:
        v = float(v)
    except (TypeError, ValueError):
        return "–"
    return "–" if not math.isfinite(v) else spec.format(v)


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def method_table(methods: dict) -> str:
    rows = ["| mode | method | detection | coverage | aligned (mm) | absolute (mm) | bone dir. (°) | p99.9 (mm) | jitter (mm/f²) |",
            "|---|---|---|---|---|---|---|---|---|"]
    for mode in MODES:
        for k in METHODS:
            f = methods.get(mode, {}).get(k)
            if not f:
                continue
            label = "tracker" if k == "tracker" else BASELINE_LABEL[k]
            rows.append(f"| {mode} | {label} | {_f(100 * f['detection'], '{:.1f}%')} | {_f(100 * f['coverage'], '{:.1f}%')} | "
                        f"{_f(f['aligned_mm'])} | {_f(f['absolute_mm'])} | {_f(f['direction_deg'], '{:.2f}')} | "
                        f"{_f(f['p999_mm'], '{:.0f}')} | {_f(f['jitter'])} |")
    return "\n".join(rows)


def bars_table(b: dict) -> str:
    rows = ["| mode | figure | tracker | judged against | baseline | ratio | bar | met | ratio to each baseline |",
            "|---|---|---|---|---|---|---|---|---|"]
    for mode in MODES:
        for fig, v in b.get(mode, {}).items():
            if fig == "detection":
                rows.append(f"| {mode} | detection | {_f(100 * v['tracker'], '{:.1f}%')} | | | | ≥ {100 * v['bar']:.0f}% | "
                            f"{'yes' if v['met'] else '**no**'} | |")
                continue
            each = ", ".join(f"{k} {_f(r, '{:.2f}')}×" for k, r in v.get("ratios", {}).items())
            rows.append(f"| {mode} | {fig} | {_f(v['tracker'], '{:.2f}')} | {v['best_baseline']} | {_f(v['baseline'], '{:.2f}')} | "
                        f"{_f(v['ratio'], '{:.2f}')}× | ≤ {v['bar']}× | {'yes' if v['met'] else '**no**'} | {each} |")
    return "\n".join(rows)


def per_joint_table(methods: dict, from_depth: dict | None = None) -> str:
    head = "| joint | " + " | ".join(f"{m} {k}" for m in MODES for k in ("tracker", "world_2d")) + \
           " | depth depth_5x5 | depth world_on_depth | tracker 3D from depth | depth tracker reported |"
    rows = [head, "|" + "---|" * (len(head.split("|")) - 2)]
    for j in JOINTS:
        cells = []
        for m in MODES:
            for k in ("tracker", "world_2d"):
                cells.append(_f(methods.get(m, {}).get(k, {}).get("per_joint_aligned_mm", {}).get(j)))
        for k in ("depth_5x5", "world_on_depth"):
            cells.append(_f(methods.get("depth", {}).get(k, {}).get("per_joint_aligned_mm", {}).get(j)))
        cells.append(_f(100 * (from_depth or {}).get(j, float("nan")), "{:.0f}%"))
        cells.append(_f(100 * methods.get("depth", {}).get("tracker", {}).get("per_joint_coverage", {}).get(j, float("nan")),
                        "{:.1f}%"))
        rows.append(f"| {j} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def per_bone_table(methods: dict) -> str:
    """Each bone's direction error for the tracker and baseline (a), in both modes."""
    cols = [(m, k) for m in MODES for k in ("tracker", "world_2d")]
    rows = ["| bone | " + " | ".join(f"{m} {k}" for m, k in cols) + " |", "|" + "---|" * (len(cols) + 1)]
    names = list(methods.get("monocular", {}).get("tracker", {}).get("per_bone_deg", {}))
    for b in names:
        cells = [_f(methods.get(m, {}).get(k, {}).get("per_bone_deg", {}).get(b), "{:.2f}") for m, k in cols]
        rows.append(f"| {b} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def pipeline_table(pipe: dict) -> str:
    rows = ["| mode | stage | aligned (mm) | absolute (mm) | bone dir. (°) | p99.9 (mm) | jitter (mm/f²) |",
            "|---|---|---|---|---|---|---|"]
    for key in sorted(pipe):
        f = pipe[key]
        mode, stage = key.split("|", 1)
        if "aligned_mm" not in f:
            rows.append(f"| {mode} | {stage} | failed: {'; '.join(f.get('errors', []))[:120]} | | | | |")
            continue
        rows.append(f"| {mode} | {stage} | {_f(f['aligned_mm'])} | {_f(f['absolute_mm'])} | {_f(f['direction_deg'], '{:.2f}')} | "
                    f"{_f(f['p999_mm'], '{:.0f}')} | {_f(f['jitter'])} |")
    return "\n".join(rows)


def write_tracker_report(results: dict, out_dir) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(_jsonable(results), indent=1) + "\n")
    cfg = results.get("config", {})
    lines = ["# Open tracker on rendered people", "",
             f"Command: `{cfg.get('command', 'make validate-tracker')}` (code {cfg.get('code', '?')}).", "",
             "The MakeHuman body (MPFB2, CC0) with its ground-truth game_engine rig and skin weights, posed by the BVH "
             "clips, rendered by Blender (Workbench) with Kinect v1 intrinsics (640×480, fx = fy = 525) as colour plus "
             "registered depth with the Kinect v1 depth-image noise model (`validation/depth_image.py`: disparity noise "
             "and 1/8 px quantisation, projector shadow, edge dropouts). Truth: the posed rig's own 15 joints "
             "(`rig.accuracy.GAME_ENGINE_JOINTS`). Monocular mode: the same colour frames, no depth, the camera's "
             f"true horizontal field of view given to the tracker. Errors in mm; aligned = after one similarity "
             "alignment per take; absolute = sensor space as reported. Timings were measured on a shared, loaded "
             "2-core machine.", ""]
    titles = {"held_out": "Held out, all (judged)", "held_out_cmu": "Held out: CMU (both naming conventions)",
              "held_out_bandai": "Held out: Bandai Namco clips not tuned on",
              "tune": "Tuning set (Bandai Namco; the tracker may be tuned on it)"}
    for split in ("held_out", "held_out_cmu", "held_out_bandai", "tune"):
        sp = results["splits"].get(split)
        if not sp:
            continue
        title = titles[split]
        members = sp.get("members", [split])
        clips = [name for name, t in results["takes"].items() if t["split"] in members]
        lines += [f"## {title}", "", f"Clips: {', '.join(clips)}.", "",
                  method_table(sp["methods"]), "",
                  f"Jitter of the truth itself (the motion's own acceleration): "
                  f"{_f(sp['methods'].get('depth', {}).get('tracker', {}).get('truth_jitter'))} mm/frame² "
                  "(30 Hz frames).", "", "### Bars", "",
                  "Each figure of the tracker against each baseline on the joint-frames both reported; the baseline "
                  "it is hardest to beat (the largest ratio) is the one judged.", "", bars_table(sp["bars"]), "",
                  f"Tracker time per frame (mean over clips): depth {_f(sp['process_ms']['depth'])} ms, monocular "
                  f"{_f(sp['process_ms']['monocular'])} ms (MediaPipe included, under load).", "",
                  "### Per joint (aligned error, mm)", "",
                  "*reported*: the share of the joint-frames the depth tracker reported (a joint it neither measured "
                  "in depth nor saw clearly is sent as not tracked, NaN with confidence 0); the error figures cover "
                  "those.", "", per_joint_table(sp["methods"], sp.get("from_depth")), "",
                  "### Per bone (direction error, degrees)", "", per_bone_table(sp["methods"]), "",
                  "### Through filter + solve (the tracker's joints)", "", pipeline_table(sp["pipeline"]), ""]
    lines += ["## Per take", "", "| take | split | mode | method | detection | aligned | absolute | bone dir. | p99.9 |",
              "|---|---|---|---|---|---|---|---|---|"]
    for name, t in results["takes"].items():
        for mode, ms in t["methods"].items():
            for k, f in ms.items():
                lines.append(f"| {name} | {t['split']} | {mode} | {k} | {_f(100 * f['detection'], '{:.1f}%')} | "
                             f"{_f(f.get('aligned_mm'))} | {_f(f.get('absolute_mm'))} | {_f(f.get('direction_deg'), '{:.2f}')} | "
                             f"{_f(f.get('p999_mm'), '{:.0f}')} |")
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path

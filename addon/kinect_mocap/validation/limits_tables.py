"""The joint-limit and filter-robustness tables of ``make validate`` (issue 8).

* **Clean truth through the solver**, per clip, for the limits presets anatomical / thesis / off:
  the noise-free joints, no filter, the solver, forward kinematics. Bars: the default (anatomical)
  within 3 mm mean joint error, 0.5 degrees mean bone direction and 15 mm p99.9 on every clip, and
  within 0.3 degrees (mean bone direction) of the unlimited solve.
* **The noise sweep**: the documented noise model with its sensor noise (white and AR(1) terms)
  scaled 1x, 1.5x and 2x. The live default on filtered joints against the raw input (direction
  <= 0.8x, p99.9 <= 0.5x, lag <= 1 frame); the bake default after the solver (direction <= 0.6x,
  p99.9 <= 0.35x); and the anatomical limits against off on every metric, with no filter and with
  the bake default (never more than 2 % worse).
* **The cross-dataset split**: a small grid of each default filter's main parameter is scored on
  Bandai, CMU and the real Kinect recordings; each part is held out in turn, the parameter is
  chosen on the other two, and the held-out part reports the choice against the shipped default.

Everything is measured after one rigid alignment per take, as the rest of the report.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from . import metrics
from .noise import KinectNoise, apply_noise

PRESETS = ("anatomical", "thesis", "off")
NOISE_LEVELS = (1.0, 1.5, 2.0)
CLEAN_BARS = {"position_mm": 3.0, "direction_deg": 0.5, "p999_mm": 15.0, "vs_off_deg": 0.3}
LIVE_BARS = {"direction": 0.8, "p999": 0.5, "lag_frames": 1.0}
BAKE_BARS = {"direction": 0.6, "p999": 0.35}
WORSE_TOLERANCE = 0.02
SWEEP_METRICS = ("position_mm", "direction_deg", "p999_mm", "jitter")
# Lower is better for every metric but lag, which is compared by its size.
LIVE_GRID = ("mincutoff", (2.0, 3.0, 4.5))    # the middle value is the default
BAKE_GRID = ("cutoff_hz", (2.25, 3.0, 4.0))   # the middle value is the default


def scaled_noise(noise: KinectNoise, level: float) -> KinectNoise:
    """The noise model with its sensor noise (white + AR(1)) scaled; glitches and drops as they are."""
    return replace(noise, white_mm=noise.white_mm * level, ar_mm=noise.ar_mm * level)


def _fig(pred_mm, truth_mm) -> dict:
    a = metrics.align_to(pred_mm, truth_mm)
    return metrics.summary(a, truth_mm, align=False)


def part_of(clip_path) -> str:
    s = str(clip_path).lower()
    return "cmu" if "cmu" in s else "bandai" if "bandai" in s else "other"


def measure_clip(path, index: int, truth, noise: KinectNoise, seed: int, stages, results: dict,
                 live: str, bake: str, sweep: bool = True, split: bool = True, clean_table: bool = True) -> None:
    """Every figure of this module for one BVH clip, into ``results['limits']``."""
    out = results.setdefault("limits", {"clean": [], "sweep": [], "split": []})
    t_mm = truth.positions_mm
    clean = {"clip": path.name, "part": part_of(path)}
    solved = {}
    for preset in (PRESETS if clean_table else ()):
        try:
            solved[preset] = stages.solved_positions_mm(stages.process_track(truth, filter_name="none",
                                                                              limits=preset))
        except Exception as exc:   # reported, never fatal
            results["notes"].append(f"{path.name}: clean solve with limits {preset!r} failed: {exc!r}")
            continue
        f = _fig(solved[preset], t_mm)
        clean[preset] = {k: f[k] for k in ("position_mm", "direction_deg", "p999_mm")}
    for preset in ("anatomical", "thesis"):
        if preset in solved and "off" in solved:
            clean[preset]["vs_off_deg"] = metrics.bone_direction_error_deg(solved[preset], solved["off"],
                                                                           align=False)
    if clean_table:
        out["clean"].append(clean)

    if sweep:
        for level in NOISE_LEVELS:
            noisy = apply_noise(truth, scaled_noise(noise, level), seed=seed + index)
            row = {"clip": path.name, "part": part_of(path), "level": level,
                   "raw": _fig(noisy.positions_mm, t_mm)}
            try:
                row["live_filter"] = _fig(stages.filter_track(noisy, live).positions_mm, t_mm)
                baked = stages.filter_track(noisy, bake)
                for label, track in (("none", noisy), ("bake", baked)):
                    for preset in ("anatomical", "off"):
                        p = stages.solved_positions_mm(stages.process_track(track, filter_name="none",
                                                                            limits=preset))
                        row[f"solve:{label}:{preset}"] = _fig(p, t_mm)
            except Exception as exc:
                results["notes"].append(f"{path.name}: noise sweep at {level}x failed: {exc!r}")
            out["sweep"].append(row)

    if split:
        noisy = apply_noise(truth, noise, seed=seed + index)
        raw = _fig(noisy.positions_mm, t_mm)
        row = {"clip": path.name, "part": part_of(path), "raw": raw, "live": {}, "bake": {}}
        # The defaults at 1x are the sweep's first row (same noise, same seed): not measured twice.
        first = out["sweep"][-len(NOISE_LEVELS)] if sweep and out["sweep"] else {}
        reuse = first.get("clip") == path.name and first.get("level") == 1.0 and "live_filter" in first \
            and "solve:bake:anatomical" in first
        try:
            for v in LIVE_GRID[1]:
                if reuse and v == LIVE_GRID[1][1]:
                    row["live"][v] = first["live_filter"]
                    continue
                row["live"][v] = _fig(stages.filter_track(noisy, live, **{LIVE_GRID[0]: v}).positions_mm, t_mm)
            for v in BAKE_GRID[1]:
                if reuse and v == BAKE_GRID[1][1]:
                    row["bake"][v] = first["solve:bake:anatomical"]
                    continue
                baked = stages.filter_track(noisy, bake, **{BAKE_GRID[0]: v})
                p = stages.solved_positions_mm(stages.process_track(baked, filter_name="none"))
                row["bake"][v] = _fig(p, t_mm)
        except Exception as exc:
            results["notes"].append(f"{path.name}: cross-dataset grid failed: {exc!r}")
        out["split"].append(row)


def measure_recording(name: str, track, stages, results: dict, live: str, bake: str) -> None:
    """The grid on a real Kinect recording: no truth, so jitter and bone-length spread against raw."""
    out = results.setdefault("limits", {"clean": [], "sweep": [], "split": []})

    def stat(p):
        return {"jitter": metrics.jitter(p), "bone_std_mm": metrics.mean_bone_length_std_mm(p)}

    row = {"clip": name, "part": "kinect", "raw": stat(track.positions_mm), "live": {}, "bake": {}}
    try:
        for v in LIVE_GRID[1]:
            row["live"][v] = stat(stages.filter_track(track, live, **{LIVE_GRID[0]: v}).positions_mm)
        for v in BAKE_GRID[1]:
            row["bake"][v] = stat(stages.filter_track(track, bake, **{BAKE_GRID[0]: v}).positions_mm)
    except Exception as exc:
        results["notes"].append(f"{name}: cross-dataset grid failed: {exc!r}")
    out["split"].append(row)


# -- rendering ---------------------------------------------------------------------------------

def _ok(flag: bool) -> str:
    return "✓" if flag else "✗"


def _f(v, spec="{:.2f}") -> str:
    try:
        return spec.format(float(v)) if np.isfinite(float(v)) else "–"
    except (TypeError, ValueError):
        return "–"


def _table(header, rows) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out + [""]


def _clean_misses(figures: dict) -> list[str]:
    """The clean bars a clip's default-preset figures miss; a figure missing or not finite was not
    measured, so it cannot meet its bar."""
    return [k for k, bar in CLEAN_BARS.items()
            if not (k in figures and np.isfinite(figures[k]) and figures[k] <= bar)]


def clean_summary(clean: list[dict]) -> dict:
    """Means over clips per preset, and the clips that miss a bar with the default preset."""
    out = {}
    for preset in PRESETS:
        rows = [c[preset] for c in clean if preset in c]
        if rows:
            out[preset] = {k: float(np.mean([r[k] for r in rows if k in r])) for k in rows[0]}
            out[preset]["max"] = {k: float(np.max([r[k] for r in rows if k in r])) for k in rows[0]}
    misses = []
    for c in clean:
        a = c.get("anatomical")
        if a is None:
            continue
        bad = _clean_misses(a)
        if bad:
            misses.append((c["clip"], bad))
    out["misses"] = misses
    return out


def _ratio(row, stage, key) -> float:
    return row[stage][key] / row["raw"][key] if row.get(stage) and row["raw"].get(key) else float("nan")


def sweep_summary(sweep: list[dict]) -> dict:
    """Per level: the live and bake defaults' ratios to raw (mean over clips, and the worst clip) and
    the anatomical-vs-off change of every metric (mean over clips of the relative change)."""
    out = {}
    for level in NOISE_LEVELS:
        rows = [r for r in sweep if r["level"] == level and r.get("live_filter")]
        if not rows:
            continue
        raw = {k: float(np.mean([r["raw"][k] for r in rows])) for k in ("direction_deg", "p999_mm")}
        lv = {k: float(np.mean([r["live_filter"][k] for r in rows])) for k in ("direction_deg", "p999_mm", "lag_frames")}
        bk = {k: float(np.mean([r["solve:bake:anatomical"][k] for r in rows])) for k in ("direction_deg", "p999_mm")}
        entry = {"clips": len(rows),
                 "live": {"direction": lv["direction_deg"] / raw["direction_deg"], "p999": lv["p999_mm"] / raw["p999_mm"],
                          "lag_frames": lv["lag_frames"]},
                 "bake": {"direction": bk["direction_deg"] / raw["direction_deg"], "p999": bk["p999_mm"] / raw["p999_mm"]},
                 "limits": {}}
        entry["live_worst"] = {"direction": max(_ratio(r, "live_filter", "direction_deg") for r in rows),
                               "p999": max(_ratio(r, "live_filter", "p999_mm") for r in rows)}
        for label in ("none", "bake"):
            lim = {}
            for k in SWEEP_METRICS:
                a = np.array([r[f"solve:{label}:anatomical"][k] for r in rows])
                o = np.array([r[f"solve:{label}:off"][k] for r in rows])
                # A change that could not be measured (NaN) counts as the worst, never as neutral.
                with np.errstate(invalid="ignore", divide="ignore"):
                    per_clip = a / o - 1.0
                    change = a.mean() / o.mean() - 1.0
                per_clip = np.where(np.isfinite(per_clip), per_clip, np.inf)
                lim[k] = {"anatomical": float(a.mean()), "off": float(o.mean()),
                          "change": float(change) if np.isfinite(change) else float("inf"),
                          "worst_clip_change": float(np.max(per_clip)),
                          "worst_clip": rows[int(np.argmax(per_clip))]["clip"]}
            entry["limits"][label] = lim
        out[level] = entry
    return out


def _score(fig, raw, kind: str) -> float:
    """Lower is better. Truth parts: direction and p99.9 against raw (the live filter also pays for
    lag past a frame); the Kinect part, without truth: jitter and bone-length spread against raw."""
    if "direction_deg" in fig:
        s = fig["direction_deg"] / raw["direction_deg"] + fig["p999_mm"] / raw["p999_mm"]
        if kind == "live":
            s += max(fig.get("lag_frames", 0.0) - 1.0, 0.0)
        return float(s)
    return float(fig["jitter"] / max(raw["jitter"], 1e-9) + fig["bone_std_mm"] / max(raw["bone_std_mm"], 1e-9))


def split_summary(split: list[dict]) -> dict:
    """Per filter kind and held-out part: the value chosen on the other two parts (by the mean, over
    parts, of each part's mean score relative to the default's), and its score on the held-out part
    against the default's and the best value's there."""
    parts = sorted({r["part"] for r in split if r.get("live")})
    out = {}
    for kind, (param, grid) in (("live", LIVE_GRID), ("bake", BAKE_GRID)):
        default = grid[len(grid) // 2]
        scores = {}   # part -> value -> mean score
        for part in parts:
            rows = [r for r in split if r["part"] == part and r.get(kind)]
            if rows:
                scores[part] = {v: float(np.mean([_score(r[kind][v], r["raw"], kind) for r in rows
                                                  if v in r[kind]])) for v in grid}
        kind_out = {"param": param, "default": default, "parts": {}}
        for held in scores:
            tune = [p for p in scores if p != held]
            if not tune:
                continue
            rel = {v: float(np.mean([scores[p][v] / scores[p][default] for p in tune])) for v in grid}
            chosen = min(rel, key=rel.get)
            best = min(scores[held], key=scores[held].get)
            kind_out["parts"][held] = {"tuned_on": tune, "chosen": chosen, "best_here": best,
                                       "score_chosen": scores[held][chosen], "score_default": scores[held][default],
                                       "score_best": scores[held][best],
                                       "clips": sum(1 for r in split if r["part"] == held)}
        out[kind] = kind_out
    # The defaults against their bars on each truth part (1x noise).
    bars = {}
    for part in parts:
        rows = [r for r in split if r["part"] == part and r.get("live") and "direction_deg" in r["raw"]]
        if not rows:
            continue
        lv = [r["live"][LIVE_GRID[1][1]] for r in rows]
        bk = [r["bake"][BAKE_GRID[1][1]] for r in rows]
        raw_dir = np.mean([r["raw"]["direction_deg"] for r in rows])
        raw_p = np.mean([r["raw"]["p999_mm"] for r in rows])
        bars[part] = {"live_direction": np.mean([f["direction_deg"] for f in lv]) / raw_dir,
                      "live_p999": np.mean([f["p999_mm"] for f in lv]) / raw_p,
                      "live_lag": float(np.mean([f["lag_frames"] for f in lv])),
                      "bake_direction": np.mean([f["direction_deg"] for f in bk]) / raw_dir,
                      "bake_p999": np.mean([f["p999_mm"] for f in bk]) / raw_p}
    out["bars"] = bars
    return out


def render(results: dict) -> list[str]:
    data = results.get("limits")
    if not data:
        return []
    lines: list[str] = []
    clean = data.get("clean") or []
    if clean:
        s = clean_summary(clean)
        lines += ["## Joint limits: clean truth through the solver", "",
                  "The noise-free joints, no filter, the solver with each limits preset, forward kinematics. "
                  f"Bars for the default (anatomical), per clip: ≤ {CLEAN_BARS['position_mm']:g} mm mean joint "
                  f"error, ≤ {CLEAN_BARS['direction_deg']:g}° mean bone direction, p99.9 ≤ "
                  f"{CLEAN_BARS['p999_mm']:g} mm, and ≤ {CLEAN_BARS['vs_off_deg']:g}° (mean bone direction) "
                  "from the unlimited solve.", ""]
        head = ["limits", "pos. error (mm)", "bone dir. (°)", "p99.9 (mm)", "vs off (°)",
                "worst clip: mm / ° / p99.9 / vs off"]
        rows = []
        for preset in PRESETS:
            m = s.get(preset)
            if not m:
                continue
            mx = m["max"]
            rows.append([f"**{preset}**" if preset == "anatomical" else preset, _f(m["position_mm"]),
                         _f(m["direction_deg"]), _f(m["p999_mm"], "{:.1f}"), _f(m.get("vs_off_deg")),
                         f"{_f(mx['position_mm'])} / {_f(mx['direction_deg'])} / {_f(mx['p999_mm'], '{:.1f}')} / "
                         f"{_f(mx.get('vs_off_deg'))}"])
        lines += _table(head, rows)
        misses = s["misses"]
        lines.append(f"Bar met on every clip: {_ok(not misses)}" + (
            "; misses: " + "; ".join(f"{c} ({', '.join(k)})" for c, k in misses) if misses else "") + ".")
        lines.append("")
        per = []
        for c in clean:
            cells = [c["clip"]]
            for preset in PRESETS:
                p = c.get(preset, {})
                cells.append(f"{_f(p.get('position_mm'))} / {_f(p.get('direction_deg'))} / "
                             f"{_f(p.get('p999_mm'), '{:.1f}')}")
            a = c.get("anatomical", {})
            cells.append(_f(a.get("vs_off_deg")))
            cells.append(_ok(not _clean_misses(a)))
            per.append(cells)
        lines += _table(["clip"] + [f"{p}: mm / ° / p99.9" for p in PRESETS] + ["anatomical vs off (°)", "bar"], per)

    sweep = data.get("sweep") or []
    if sweep:
        s = sweep_summary(sweep)
        lines += ["## Noise sweep: the documented noise at 1×, 1.5× and 2×", "",
                  "The noise model's sensor noise (white and AR(1) terms) scaled; glitches and drops as "
                  "documented. Live default on filtered joints against the raw input (bars: direction ≤ "
                  f"{LIVE_BARS['direction']}×, p99.9 ≤ {LIVE_BARS['p999']}×, lag ≤ {LIVE_BARS['lag_frames']:g} "
                  f"frame); bake default after the solver (bars: direction ≤ {BAKE_BARS['direction']}×, "
                  f"p99.9 ≤ {BAKE_BARS['p999']}×). Means over clips; the worst clip in brackets.", ""]
        rows = []
        for level, e in s.items():
            lv, bk, w = e["live"], e["bake"], e["live_worst"]
            rows.append([f"{level:g}×", str(e["clips"]),
                         f"{_f(lv['direction'])} ({_f(w['direction'])}) {_ok(lv['direction'] <= LIVE_BARS['direction'])}",
                         f"{_f(lv['p999'])} ({_f(w['p999'])}) {_ok(lv['p999'] <= LIVE_BARS['p999'])}",
                         f"{_f(lv['lag_frames'])} {_ok(lv['lag_frames'] <= LIVE_BARS['lag_frames'])}",
                         f"{_f(bk['direction'])} {_ok(bk['direction'] <= BAKE_BARS['direction'])}",
                         f"{_f(bk['p999'])} {_ok(bk['p999'] <= BAKE_BARS['p999'])}"])
        lines += _table(["noise", "clips", "live dir./raw", "live p99.9/raw", "live lag (frames)",
                         "bake+solver dir./raw", "bake+solver p99.9/raw"], rows)
        lines += ["Anatomical limits against off, after the solver (relative change of the mean over clips; "
                  "negative = the limits help; the worst clip in brackets). Bar: never more than "
                  f"{100 * WORSE_TOLERANCE:g} % worse.", ""]
        rows = []
        worst_all = -np.inf
        worst_clip = (-np.inf, "", "")
        for level, e in s.items():
            for label in ("none", "bake"):
                lim = e["limits"][label]
                cells = [f"{level:g}×", "no filter" if label == "none" else "bake default"]
                for k in SWEEP_METRICS:
                    c = lim[k]
                    worst_all = max(worst_all, c["change"])
                    if c["worst_clip_change"] > worst_clip[0]:
                        worst_clip = (c["worst_clip_change"], c.get("worst_clip", "?"),
                                      f"{k}, {level:g}×, {'no filter' if label == 'none' else 'bake default'}")
                    cells.append(f"{100 * c['change']:+.1f} % ({100 * c['worst_clip_change']:+.1f} %)")
                rows.append(cells)
        lines += _table(["noise", "input"] + ["pos.", "dir.", "p99.9", "jitter"], rows)
        lines.append(f"Limits never more than {100 * WORSE_TOLERANCE:g} % worse than off (means over clips): "
                     f"{_ok(worst_all <= WORSE_TOLERANCE)} (largest change {100 * worst_all:+.1f} %).")
        lines.append(f"Per clip: {_ok(worst_clip[0] <= WORSE_TOLERANCE)} (worst single clip "
                     f"{100 * worst_clip[0]:+.1f} %: {worst_clip[1]}, {worst_clip[2]}).")
        lines.append("")

    split = data.get("split") or []
    if split:
        s = split_summary(split)
        lines += ["## Cross-dataset split: filters tuned on two parts, reported on the third", "",
                  "Each default filter's main parameter on a small grid, scored per part: on Bandai and CMU "
                  "(truth) direction/raw + p99.9/raw (+ lag past one frame for the live filter; the bake "
                  "filter after the solver), on the real Kinect recordings (no truth) jitter/raw + "
                  "bone-length spread/raw. Each part held out in turn: the value chosen on the other two, "
                  "its score on the held-out part against the shipped default's and the best value's there "
                  "(lower is better).", ""]
        rows = []
        for kind in ("live", "bake"):
            k = s.get(kind, {})
            for held, e in k.get("parts", {}).items():
                rows.append([kind, f"{k['param']} (default {k['default']:g})", held, str(e["clips"]),
                             " + ".join(e["tuned_on"]), f"{e['chosen']:g}", _f(e["score_chosen"], "{:.3f}"),
                             _f(e["score_default"], "{:.3f}"), f"{e['best_here']:g}: {_f(e['score_best'], '{:.3f}')}",
                             _ok(e["score_default"] <= e["score_chosen"] * (1 + WORSE_TOLERANCE))])
        lines += _table(["filter", "parameter", "held out", "clips", "tuned on", "chosen", "held-out score",
                         "default's score", "best there", "default holds"], rows)
        bars = s.get("bars", {})
        if bars:
            rows = [[part, f"{_f(b['live_direction'])} {_ok(b['live_direction'] <= LIVE_BARS['direction'])}",
                     f"{_f(b['live_p999'])} {_ok(b['live_p999'] <= LIVE_BARS['p999'])}",
                     f"{_f(b['live_lag'])} {_ok(b['live_lag'] <= LIVE_BARS['lag_frames'])}",
                     f"{_f(b['bake_direction'])} {_ok(b['bake_direction'] <= BAKE_BARS['direction'])}",
                     f"{_f(b['bake_p999'])} {_ok(b['bake_p999'] <= BAKE_BARS['p999'])}"] for part, b in bars.items()]
            lines += ["The shipped defaults on each truth part (1× noise):", ""]
            lines += _table(["part", "live dir./raw", "live p99.9/raw", "live lag", "bake+solver dir./raw",
                             "bake+solver p99.9/raw"], rows)
    return lines


# -- running only these tables ----------------------------------------------------------------

def _params(pairs: list[str]) -> dict:
    out = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep:
            raise SystemExit(f"limits_tables: expected NAME=VALUE, got {pair!r}")
        try:
            out[name] = int(value)
        except ValueError:
            out[name] = float(value)
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m kinect_mocap.validation.limits_tables``: only the issue-8 tables, on all or some
    DEV clips (``--clips``, ``--part``), to iterate on filters and limits without the whole report."""
    import argparse
    import json
    import sys
    import time
    from pathlib import Path

    from . import __main__ as v

    p = argparse.ArgumentParser(prog="python -m kinect_mocap.validation.limits_tables",
                                description="the joint-limit / noise-sweep / cross-dataset tables only")
    p.add_argument("--clips", nargs="*", help="BVH names / globs under ../shared/data/bvh (default: all)")
    p.add_argument("--part", choices=("bandai", "cmu"), nargs="*", help="only the clips of these parts")
    p.add_argument("--tables", nargs="*", choices=("clean", "sweep", "split"), default=["clean", "sweep", "split"])
    p.add_argument("--no-kinect", dest="kinect", action="store_false", help="skip the real Kinect recordings")
    p.add_argument("--live", help="live filter (default: the registry's)")
    p.add_argument("--bake", help="bake filter (default: the registry's)")
    p.add_argument("--live-param", action="append", default=[], metavar="NAME=VALUE",
                   help="a parameter of the live filter (repeatable), e.g. confirm_frames=2")
    p.add_argument("--bake-param", action="append", default=[], metavar="NAME=VALUE")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rate", type=float, default=30.0)
    p.add_argument("--data", type=Path, default=None)
    p.add_argument("--json", type=Path, help="also write the figures here")
    args = p.parse_args(argv)
    data = args.data or v.shared_data_dir()
    if not (data / "bvh").is_dir():
        print(f"limits_tables: no BVH clips: {data / 'bvh'} does not exist", file=sys.stderr)
        return 2
    results: dict = {"notes": []}
    stages = v.Stages(results["notes"])
    live, bake = args.live or stages.default_live, args.bake or stages.default_bake
    params = {"live": _params(args.live_param), "bake": _params(args.bake_param)}
    from ..core.filters import make_filter
    for which, name in (("live", live), ("bake", bake)):
        try:
            make_filter(name, **params[which])
        except (KeyError, ValueError, TypeError) as exc:   # once here, not once per clip
            print(f"limits_tables: --{which}-param: {exc}", file=sys.stderr)
            return 2
    if params["live"] or params["bake"]:
        plain = stages.filter_track

        def filter_track(track, name, **kw):
            extra = params["live"] if name == live else params["bake"] if name == bake else {}
            return plain(track, name, **{**extra, **kw})
        stages.filter_track = filter_track
    every = v.discover_clips(data, None, False)
    clips = v.discover_clips(data, args.clips, False) if args.clips else every
    if args.part:
        clips = [c for c in clips if part_of(c) in args.part]
    noise = KinectNoise()
    for path in clips:
        t0 = time.perf_counter()
        from .bvh import load_bvh
        truth = v.placed_truth(path, load_bvh(path), args.rate)
        # The clip's index in the full run, so every clip sees the noise `make validate` gives it.
        measure_clip(path, every.index(path) if path in every else 0, truth, noise, args.seed, stages, results,
                     live, bake, sweep="sweep" in args.tables, split="split" in args.tables,
                     clean_table="clean" in args.tables)
        print(f"limits_tables: {path.name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    if args.kinect and "split" in args.tables:
        for path in v.discover_recordings(data):
            try:
                track = stages.load_input(path)
            except Exception as exc:
                results["notes"].append(f"{path.name}: {exc}")
                continue
            measure_recording(f"{path.parent.name}/{path.name}", track, stages, results, live, bake)
    print("\n".join(render(results)))
    for note in results["notes"]:
        print("note:", note)
    if args.json:
        args.json.write_text(json.dumps(results.get("limits", {}), default=float, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

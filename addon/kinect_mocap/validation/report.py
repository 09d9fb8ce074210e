"""The validation report: Markdown tables and PNG plots from the results of a validation run.

Rendering only: ``__main__`` measures and hands a plain results dict (also written as JSON) here.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

HEADLINE = (("position_mm", "pos. error (mm)", "{:.1f}"), ("direction_deg", "bone dir. (°)", "{:.2f}"),
            ("lag_frames", "lag (frames)", "{:.2f}"), ("jitter", "jitter (mm/f²)", "{:.1f}"),
            ("p999_mm", "p99.9 (mm)", "{:.0f}"))


def fmt(value, spec: str = "{:.2f}") -> str:
    if value is None:
        return "–"
    try:
        v = float(value)
    except (TypeError, ValueError):
        return str(value)
    return "–" if not math.isfinite(v) else spec.format(v)


def table(header: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def mean_over_clips(results: dict, stage: str) -> dict[str, float]:
    """Each metric averaged over the clips that have ``stage`` (every clip weighs the same)."""
    acc: dict[str, list[float]] = {}
    for clip in results["clips"]:
        figures = clip["stages"].get(stage)
        if not figures:
            continue
        for k, v in figures.items():
            if isinstance(v, (int, float)) and math.isfinite(float(v)):
                acc.setdefault(k, []).append(float(v))
    out = {k: float(np.mean(v)) for k, v in acc.items()}
    out["clips"] = sum(1 for c in results["clips"] if c["stages"].get(stage))
    return out


def stage_names(results: dict, prefix: str) -> list[str]:
    seen: list[str] = []
    for clip in results["clips"]:
        for s in clip["stages"]:
            if s.startswith(prefix) and s not in seen:
                seen.append(s)
    return seen


def headline_rows(results: dict, prefix: str, raw_stage: str | None = "raw") -> list[list[str]]:
    rows = []
    stages = ([raw_stage] if raw_stage else []) + stage_names(results, prefix)
    raw = mean_over_clips(results, "raw")
    for stage in stages:
        m = mean_over_clips(results, stage)
        if not m.get("clips"):
            continue
        label = "raw (noisy input)" if stage == "raw" else stage.split(":", 1)[1]
        row = [label] + [fmt(m.get(k), spec) for k, _, spec in HEADLINE]
        row.append(fmt(m.get("direction_deg", float("nan")) / raw["direction_deg"], "{:.2f}")
                   if raw.get("direction_deg") else "–")
        row.append(fmt(m.get("p999_mm", float("nan")) / raw["p999_mm"], "{:.2f}") if raw.get("p999_mm") else "–")
        row.append(str(m["clips"]))
        rows.append(row)
    return rows


HEAD_COLS = ["filter"] + [h for _, h, _ in HEADLINE] + ["dir. / raw", "p99.9 / raw", "clips"]


def default_filter_check(results: dict) -> list[str]:
    """Issue 3's bar for the live default (on filtered joints, against the raw input): bone direction
    error <= 0.8x raw, lag <= 1 frame, p99.9 <= 0.5x raw; and the bake default beating it."""
    cfg = results.get("config", {})
    live, bake = cfg.get("default_live_filter"), cfg.get("default_bake_filter")
    raw = mean_over_clips(results, "raw")
    out = []
    if live and mean_over_clips(results, f"filter:{live}").get("clips"):
        m = mean_over_clips(results, f"filter:{live}")
        checks = [("bone direction ≤ 0.8× raw", m["direction_deg"] / raw["direction_deg"], 0.8),
                  ("lag ≤ 1 frame", m["lag_frames"], 1.0),
                  ("p99.9 ≤ 0.5× raw", m["p999_mm"] / raw["p999_mm"], 0.5)]
        out.append(f"Live default **{live}** against issue 3's bar (filtered joints vs raw): " + "; ".join(
            f"{label}: {fmt(v, '{:.2f}')} {'✓' if v <= bar else '✗'}" for label, v, bar in checks) + ".")
        out.append("")
        if bake and mean_over_clips(results, f"filter:{bake}").get("clips"):
            b = mean_over_clips(results, f"filter:{bake}")
            better = [k for k, _, _ in HEADLINE if k in b and k in m and b[k] <= m[k] + 1e-9 and k != "lag_frames"]
            out.append(f"Bake default **{bake}** (offline) against the live default: lower on "
                       f"{', '.join(better) or 'nothing'} "
                       f"({fmt(b['position_mm'], '{:.1f}')} mm / {fmt(b['direction_deg'], '{:.2f}')}° / "
                       f"p99.9 {fmt(b['p999_mm'], '{:.0f}')} mm vs {fmt(m['position_mm'], '{:.1f}')} mm / "
                       f"{fmt(m['direction_deg'], '{:.2f}')}° / {fmt(m['p999_mm'], '{:.0f}')} mm).")
            out.append("")
    return out


def write_report(results: dict, out_dir: Path) -> Path:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.json").write_text(json.dumps(results, indent=1, default=_json_default))
    plots = make_plots(results, out_dir)
    cfg = results["config"]
    lines = ["# kinect_mocap validation report", ""]
    lines.append(f"Generated by `{cfg.get('command', 'python -m kinect_mocap.validation')}` "
                 f"in {fmt(results.get('elapsed_s'), '{:.0f}')} s.")
    lines.append("")
    lines.append("Truth: real optical mocap (BVH) → forward kinematics → the 15 NiTE joints in sensor space "
                 f"(performer facing the camera, {cfg['placement']}), resampled to {fmt(cfg['rate_hz'], '{:g}')} Hz "
                 "→ the Kinect-like noise model below → each filter → the solver → (where available) the "
                 "Blender bake, exported BVH and re-import. Every error is measured after **one rigid "
                 "alignment per take** (Kabsch, no scale). Figures are means over clips, every clip "
                 "weighing the same.")
    lines.append("")
    lines.append(f"Noise (seed {cfg['seed']}): " + ", ".join(f"{k} = {v}" for k, v in cfg["noise"].items()))
    lines.append("")
    lines.append("Metrics: *pos. error* mean joint position error; *bone dir.* mean angle between the "
                 "measured and true direction of each bone with a measured tail; *lag* the time shift "
                 "best aligning the output's velocity with the truth's (positive = behind); *jitter* "
                 "RMS second difference (the truth's own is "
                 f"{fmt(mean_over_clips(results, 'raw').get('truth_jitter'), '{:.1f}')} mm/frame²); "
                 "*p99.9* the 99.9th percentile of the joint error (glitch rejection).")
    lines.append("")

    lines.append("## Filters on joint positions (sensor space, before the solver)")
    lines.append("")
    lines.append(table(HEAD_COLS, headline_rows(results, "filter:")))
    lines.append("")
    lines += default_filter_check(results)
    solve_rows = headline_rows(results, "solve:", raw_stage=None)
    lines.append("## After the solver (fitted skeleton, joint limits, forward kinematics)")
    lines.append("")
    lines.append(table(HEAD_COLS, solve_rows) if solve_rows else "_Not measured: see the notes below._")
    lines.append("")
    re_rows = headline_rows(results, "reimport:", raw_stage=None)
    from .limits_tables import render as render_limits
    lines += render_limits(results)
    lines.append("## Baked in Blender, exported BVH re-imported with Blender's importer")
    lines.append("")
    if re_rows:
        lines.append(table(HEAD_COLS, re_rows))
        lines.append("")
        gaps = [(c["clip"], s, c["stages"][s].get("vs_solver_mm")) for c in results["clips"]
                for s in c["stages"] if s.startswith("reimport:")]
        worst = max((g for g in gaps if g[2] is not None), key=lambda g: g[2], default=None)
        if worst:
            lines.append(f"The re-imported joints differ from the in-memory solver output by at most "
                         f"{fmt(worst[2], '{:.3f}')} mm (mean over a take; worst take {worst[0]}, {worst[1]}).")
            lines.append("")
    else:
        lines.append("_Not measured: see the notes below._")
        lines.append("")

    dof: dict[str, list[dict]] = {}
    for c in results["clips"]:
        for s, m in c["stages"].items():
            if "dof_violation_fraction" in m:
                dof.setdefault(s, []).append(m)
    if dof:
        lines.append("## DOF-limit violations of the solver output")
        lines.append("")
        lines.append("Each limited bone's rotation re-measured from the solved motion and decomposed into the "
                     "thesis's ASF angles (core.limits); a bone-frame violates when an angle is more than 0.5° "
                     "outside its range. *Applied*: the limits the solver clamped to (the default anatomical "
                     "preset, docs/joint_limits.md); *Table 1 from the T-pose*: the thesis's table as printed.")
        lines.append("")
        rows = []
        for s, ms in dof.items():
            worst = sorted({b for m in ms for b in m.get("dof_worst_bones", [])})
            rows.append([s.split(":", 1)[1], fmt(np.mean([m["dof_violation_fraction"] for m in ms]), "{:.4f}"),
                         fmt(np.nanmax([m.get("dof_violation_max_deg", np.nan) for m in ms]), "{:.2f}"),
                         fmt(np.mean([m.get("dof_table_violation_fraction", np.nan) for m in ms]), "{:.4f}"),
                         fmt(np.nanmax([m.get("dof_table_violation_max_deg", np.nan) for m in ms]), "{:.1f}"),
                         ", ".join(worst) or "–", str(len(ms))])
        lines.append(table(["stage", "applied: violating share", "applied: largest excess (°)",
                            "Table 1 from T-pose: share", "Table 1: largest excess (°)",
                            "bones outside the applied limits", "clips"], rows))
        lines.append("")

    for title, key in (("Plots", None),):
        lines.append(f"## {title}")
        lines.append("")
        for caption, name in plots:
            lines.append(f"![{caption}]({name})")
            lines.append("")

    lines.append("## Per clip")
    lines.append("")
    stages = ["raw"] + stage_names(results, "filter:") + stage_names(results, "solve:") + \
        stage_names(results, "reimport:")
    rows = []
    for clip in results["clips"]:
        for s in stages:
            m = clip["stages"].get(s)
            if m:
                rows.append([clip["clip"], s] + [fmt(m.get(k), spec) for k, _, spec in HEADLINE])
    lines.append(table(["clip", "stage"] + [h for _, h, _ in HEADLINE], rows))
    lines.append("")
    lines.append(table(["clip", "convention", "unit", "frames", "source fps", "notes"],
                       [[c["clip"], c["convention"], c["unit"], str(c["frames"]), fmt(c["source_fps"], "{:g}"),
                         "; ".join(c.get("notes", [])) or ""] for c in results["clips"]]))
    lines.append("")

    if results.get("kinect"):
        lines.append("## Real Kinect recordings (no truth): bone-length stability and jitter")
        lines.append("")
        lines.append("Bone-length std is the mean over bones of each bone's length standard deviation over "
                     "the take (a rigid skeleton has 0); jitter as above.")
        lines.append("")
        names = []
        for rec in results["kinect"]:
            for s in rec["stages"]:
                if s not in names:
                    names.append(s)
        rows = []
        for s in names:
            got = [rec["stages"][s] for rec in results["kinect"] if s in rec["stages"]]
            raw = [rec["stages"]["raw"] for rec in results["kinect"] if s in rec["stages"] and "raw" in rec["stages"]]
            std = np.nanmean([g["bone_std_mm"] for g in got])
            jit = np.nanmean([g["jitter"] for g in got])
            ratio = np.nanmean([g["jitter"] / r["jitter"] for g, r in zip(got, raw) if r["jitter"]])
            rows.append([_kinect_label(s), str(len(got)),
                         fmt(std, "{:.1f}"), fmt(jit, "{:.1f}"), fmt(ratio, "{:.2f}")])
        lines.append(table(["stage", "recordings", "bone-length std (mm)", "jitter (mm/f²)", "jitter / raw"], rows))
        lines.append("")
        lines.append("Per recording, bone-length std (mm) / jitter (mm/frame²):")
        lines.append("")
        rows = [[rec["recording"], str(rec["frames"])] +
                [f"{fmt(rec['stages'][s]['bone_std_mm'], '{:.1f}')} / {fmt(rec['stages'][s]['jitter'], '{:.1f}')}"
                 if s in rec["stages"] else "–" for s in names] for rec in results["kinect"]]
        lines.append(table(["recording", "frames"] + [_kinect_label(s) for s in names], rows))
        lines.append("")

    lines.append("## Notes")
    lines.append("")
    for n in grouped_notes(results.get("notes", [])) or ["none"]:
        lines.append(f"- {n}")
    lines.append("")
    path = out_dir / "report.md"
    path.write_text("\n".join(lines))
    return path


def _kinect_label(stage: str) -> str:
    if stage == "raw":
        return "raw (as recorded)"
    kind, _, name = stage.partition(":")
    return f"solved ({name})" if kind == "solve" else name


def grouped_notes(notes: list[str]) -> list[str]:
    """The same failure on many takes ("clip: message") as one line naming the takes."""
    groups: dict[str, list[str]] = {}
    order: list[str] = []
    for n in notes:
        head, sep, rest = n.partition(": ")
        key, who = (rest, head) if sep and (head.endswith((".bvh", ".csv", ".txt", ".json"))) else (n, None)
        if key not in groups:
            groups[key] = []
            order.append(key)
        if who:
            groups[key].append(who)
    out = []
    for key in order:
        who = groups[key]
        if not who:
            out.append(key)
        elif len(who) == 1:
            out.append(f"{who[0]}: {key}")
        else:
            out.append(f"{len(who)} takes ({', '.join(who[:3])}{', …' if len(who) > 3 else ''}): {key}")
    return out


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    return str(o)


def make_plots(results: dict, out_dir: Path) -> list[tuple[str, str]]:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        results.setdefault("notes", []).append("matplotlib missing: no plots")
        return []
    made = []
    trace = results.get("trace")
    if trace:
        fig, ax = plt.subplots(figsize=(10, 4.2))
        t = np.asarray(trace["time_s"])
        ax.plot(t, trace["truth"], color="black", lw=2.2, label="truth")
        ax.plot(t, trace["raw"], color="0.6", lw=0.8, label="raw (noisy)")
        for name, values in trace["filters"].items():
            ax.plot(t, values, lw=1.1, label=name)
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"{trace['joint']} {trace['axis']} (mm, sensor space)")
        ax.set_title(f"{trace['clip']}: {trace['joint']} {trace['axis']}")
        ax.legend(ncol=4, fontsize=8)
        fig.tight_layout()
        fig.savefig(out_dir / "trace.png", dpi=110)
        plt.close(fig)
        made.append((f"Trace of {trace['joint']} {trace['axis']}: truth, raw and each filter", "trace.png"))
    for prefix, fname, what in (("solve:", "bone_error_solved.png", "after the solver"),
                                ("filter:", "bone_error_filters.png", "filtered joints")):
        stages = (["raw"] if prefix == "filter:" else []) + stage_names(results, prefix)
        per = {}
        for s in stages:
            vals: dict[str, list[float]] = {}
            for clip in results["clips"]:
                pb = clip["stages"].get(s, {}).get("per_bone_deg")
                for k, v in (pb or {}).items():
                    if v is not None and math.isfinite(v):
                        vals.setdefault(k, []).append(v)
            if vals:
                per[s] = {k: float(np.mean(v)) for k, v in vals.items()}
        if not per:
            continue
        bones = list(next(iter(per.values())).keys())
        fig, ax = plt.subplots(figsize=(11, 4.2))
        width = 0.8 / len(per)
        x = np.arange(len(bones))
        for i, (s, vals) in enumerate(per.items()):
            ax.bar(x + i * width, [vals.get(b, np.nan) for b in bones], width, label=s.split(":")[-1])
        ax.set_xticks(x + 0.4 - width / 2)
        ax.set_xticklabels([b.replace("LEFT_", "L ").replace("RIGHT_", "R ") for b in bones], rotation=45,
                           ha="right", fontsize=8)
        ax.set_ylabel("bone direction error (°)")
        ax.set_title(f"Error per bone, {what} (mean over clips)")
        ax.legend(ncol=4, fontsize=8)
        fig.tight_layout()
        fig.savefig(out_dir / fname, dpi=110)
        plt.close(fig)
        made.append((f"Bone direction error per bone, {what}", fname))
    return made

"""`python -m bench --out out/bench [--only NAME ...]`: run every bench module, print and save the table."""
from __future__ import annotations

import argparse
import importlib
import json
import math
import pkgutil
import sys
import time
import traceback
from pathlib import Path

from . import Report

FIRST = ("bench_pipeline", "bench_filters")


def modules(only: list[str] | None) -> list[str]:
    here = Path(__file__).resolve().parent
    names = sorted(m.name for m in pkgutil.iter_modules([str(here)]) if m.name.startswith("bench_"))
    names.sort(key=lambda n: (FIRST.index(n) if n in FIRST else len(FIRST), n))
    if only:
        wanted = {o if o.startswith("bench_") else f"bench_{o}" for o in only}
        missing = wanted - set(names)
        if missing:
            raise SystemExit(f"bench: no such bench module: {', '.join(sorted(missing))} "
                             f"(have {', '.join(names)})")
        names = [n for n in names if n in wanted]
    return names


def fmt(v, unit="") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    a = abs(v)
    s = f"{v:.3g}" if a < 1000 else f"{v:,.0f}"
    return f"{s} {unit}".strip()


def render(report: Report) -> str:
    head = ["module", "figure", "value", "baseline", "baseline value", "ratio", "note"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in report.rows:
        ratio = r.ratio
        ratio_s = "–" if ratio is None else f"{ratio:.3g}× ({r.better} is better)"
        lines.append("| " + " | ".join([
            r.module.removeprefix("bench_"), r.name, fmt(r.value, r.unit), r.baseline_name or "–",
            fmt(r.baseline_value, r.unit) if r.baseline_value is not None else "–", ratio_s, r.note]) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    p.add_argument("--out", default="out/bench", help="folder for bench.md and bench.json")
    p.add_argument("--only", nargs="*", help="run only these modules (pipeline, filters, ...)")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report = Report()
    started = time.perf_counter()
    failures = 0
    for name in modules(args.only):
        report.module = name
        t0 = time.perf_counter()
        try:
            mod = importlib.import_module(f"{__package__}.{name}")
            mod.run(report)
        except Exception as exc:  # one broken module must not hide the others' figures
            failures += 1
            report.skip(f"{name} (whole module)", f"{type(exc).__name__}: {exc}")
            traceback.print_exc()
        print(f"bench: {name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    table = render(report)
    print(table)
    elapsed = time.perf_counter() - started
    (out / "bench.md").write_text(
        "# kinect_mocap benchmarks\n\n"
        f"`python -m bench` on this machine, {elapsed:.0f} s. Every ratio is value / baseline, both "
        "measured in the same process.\n\n" + table + "\n")
    (out / "bench.json").write_text(json.dumps(
        {"elapsed_s": elapsed, "rows": [r.as_dict() for r in report.rows]}, indent=1))
    print(f"bench: wrote {out / 'bench.md'} and {out / 'bench.json'}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())

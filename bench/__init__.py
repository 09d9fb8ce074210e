"""`make bench`: speed figures, each a ratio against a baseline measured in the same process.

Every ``bench/bench_*.py`` module exposes ``run(report)`` and adds rows with :meth:`Report.add`;
``python -m bench --out out/bench`` runs them all, prints the table and writes bench.md and
bench.json. Benchmarks never run in the tests (no timed assertions there).
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field


@dataclass
class Row:
    module: str
    name: str
    value: float
    unit: str
    baseline_name: str | None = None
    baseline_value: float | None = None
    better: str = "higher"          # which way is better for value (and so for the ratio)
    note: str = ""
    given_ratio: float | None = None  # a module that reports its own ratio (see Report.__call__)

    @property
    def ratio(self) -> float | None:
        if self.given_ratio is not None:
            return self.given_ratio
        if self.baseline_value is None or not self.baseline_value or not math.isfinite(self.value):
            return None
        return self.value / self.baseline_value

    def as_dict(self) -> dict:
        d = asdict(self)
        d["ratio"] = self.ratio
        return d


@dataclass
class Report:
    rows: list[Row] = field(default_factory=list)
    module: str = ""

    def add(self, name: str, value: float, unit: str, baseline_name: str | None = None,
            baseline_value: float | None = None, better: str = "higher", note: str = "") -> Row:
        """One figure; ``ratio`` = value / baseline_value. ``better`` is 'higher' for throughputs,
        'lower' for costs."""
        if better not in ("higher", "lower"):
            raise ValueError("better must be 'higher' or 'lower'")
        row = Row(self.module, name, float(value), unit, baseline_name,
                  None if baseline_value is None else float(baseline_value), better, note)
        self.rows.append(row)
        return row

    def __call__(self, row: dict) -> Row:
        """The dict form some modules use: ``report({'name', 'value', 'unit', 'baseline', 'ratio',
        'note', 'baseline_value', 'better'})``; ``baseline`` is the baseline's description and
        ``ratio`` (when given) is taken as the module computed it."""
        r = self.add(row["name"], row["value"], row.get("unit", ""), row.get("baseline"),
                     row.get("baseline_value"), row.get("better", "higher"), row.get("note", ""))
        if row.get("ratio") is not None:
            r.given_ratio = float(row["ratio"])
        return r

    def skip(self, name: str, why: str) -> None:
        """A figure that could not be measured (a module missing): kept in the table with the reason."""
        self.rows.append(Row(self.module, name, float("nan"), "", note=f"not measured: {why}"))


def best_time(fn, repeat: int = 3, min_time: float = 0.0) -> float:
    """Best wall time of ``repeat`` calls (seconds); at least one call, more while under ``min_time``."""
    best = math.inf
    spent = 0.0
    n = 0
    while n < repeat or spent < min_time:
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        best = min(best, dt)
        spent += dt
        n += 1
    return best

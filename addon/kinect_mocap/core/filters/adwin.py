"""ADWIN2: the adaptive sliding window of Bifet & Gavaldà (SDM 2007), the thesis's filter (§3.2.1).

The window is kept as an exponential histogram: row ``i`` holds at most ``max_buckets`` buckets of
``2**i`` elements each (a bucket is its element total and the sum of squared deviations from its own
mean), so memory and the cut scan are O(log W) for a window of W elements. Every ``clock`` updates
the scan tries the cut between every pair of adjacent buckets, oldest first; while some cut shows the
older part W0 and the newer part W1 to have different means, the oldest bucket is dropped.

Two cut tests, both from the paper:

``bound="hoeffding"``: the one the thesis writes, for values in [0, 1],
    eps = R * sqrt(1/(2m) * ln(4/delta')),  m = 1 / (1/n0 + 1/n1),  delta' = delta / n,
with ``R = value_range`` scaling it to the stream's actual range (a coordinate's range in mm).

``bound="variance"``: the variance-based (Bernstein) bound practical implementations use, exactly as
river 0.23 writes it (MOA's form with river's small-sample correction of m):
    eps = sqrt(2/m' * var_W * ln(2 ln(n)/delta)) + 2/(3m') * ln(2 ln(n)/delta),
    1/m' = 1/(n0 - L + 1) + 1/(n1 - L + 1),  L = min_window_length.

With ``bound="variance"`` and ``reset_on_drift=True`` this detects exactly where
``river.drift.ADWIN`` does (same clock, same options); with ``reset_on_drift=False`` (the paper,
the default) the newer part of the window survives a detection, which is river's internal
``AdaptiveWindowing`` behaviour. Deliberate differences from river: ``variance`` is the window's
variance (river's property returns the unnormalised sum of squared deviations), ``n_detections``
counts every detection since construction or ``reset()`` (river's restarts with each dropped window),
and a non-finite value is ignored (river lets a NaN poison the window for good).
"""
from __future__ import annotations

import math

_BOUNDS = ("variance", "hoeffding")


class Adwin:
    """ADWIN2 change detector and adaptive-window mean estimator; ``update(x) -> bool``."""

    def __init__(self, delta: float = 0.002, bound: str = "variance", value_range: float | None = None,
                 clock: int = 32, max_buckets: int = 5, min_window_length: int = 5,
                 grace_period: int = 10, reset_on_drift: bool = False) -> None:
        if not 0.0 < delta < 1.0:
            raise ValueError(f"Adwin: delta must be in (0, 1), got {delta!r}")
        if bound not in _BOUNDS:
            raise ValueError(f"Adwin: bound must be one of {_BOUNDS}, got {bound!r}")
        if value_range is not None and not (math.isfinite(value_range) and value_range > 0):
            raise ValueError(f"Adwin: value_range must be a positive number, got {value_range!r}")
        if int(clock) < 1 or int(max_buckets) < 2 or int(min_window_length) < 1 or int(grace_period) < 0:
            raise ValueError("Adwin: clock >= 1, max_buckets >= 2, min_window_length >= 1, grace_period >= 0")
        self.delta = float(delta)
        self.bound = bound
        # The Hoeffding bound assumes values in [0, 1]; without a stated range that is what it gets.
        self.value_range = 1.0 if value_range is None else float(value_range)
        self.clock = int(clock)
        self.max_buckets = int(max_buckets)
        self.min_window_length = int(min_window_length)
        self.grace_period = int(grace_period)
        self.reset_on_drift = bool(reset_on_drift)
        self._n_detections = 0
        self._clear()

    # -- state -------------------------------------------------------------------------------
    def _clear(self) -> None:
        # Row i: totals and squared-deviation sums of buckets of 2**i elements, oldest first.
        self._totals: list[list[float]] = [[]]
        self._m2s: list[list[float]] = [[]]
        self._width = 0.0      # a float, as river keeps it, so the arithmetic matches bit for bit
        self._total = 0.0
        self._m2 = 0.0
        self._tick = 0
        self._reset_pending = False

    def reset(self) -> None:
        """Forget the window and the detection count."""
        self._n_detections = 0
        self._clear()

    @property
    def width(self) -> int:
        """Number of elements in the window."""
        return int(self._width)

    @property
    def total(self) -> float:
        """Sum of the elements in the window."""
        return self._total

    @property
    def estimation(self) -> float:
        """Mean of the window (0.0 while it is empty)."""
        return self._total / self._width if self._width > 0 else 0.0

    @property
    def variance(self) -> float:
        """Variance of the window's elements (population form), 0.0 while it is empty."""
        return self._m2 / self._width if self._width > 0 else 0.0

    @property
    def n_detections(self) -> int:
        """Number of updates that detected a change since construction or ``reset()``."""
        return self._n_detections

    @property
    def n_buckets(self) -> int:
        """Buckets held: O(max_buckets * log2(width))."""
        return sum(len(row) for row in self._totals)

    # -- the algorithm -----------------------------------------------------------------------
    def update(self, x: float) -> bool:
        """Add one value; True when this update detected a change (and shrank the window)."""
        x = float(x)
        if not math.isfinite(x):
            return False
        if self._reset_pending:
            self._clear()
        self._insert(x)
        changed = self._detect_change()
        if changed:
            self._n_detections += 1
            self._reset_pending = self.reset_on_drift
        return changed

    def _insert(self, x: float) -> None:
        self._totals[0].append(x)
        self._m2s[0].append(0.0)
        w = self._width + 1.0
        self._width = w
        if w > 1.0:
            d = x - self._total / (w - 1.0)
            self._m2 += (w - 1.0) * d * d / w
        self._total += x
        self._compress()

    def _compress(self) -> None:
        m = self.max_buckets
        totals, m2s = self._totals, self._m2s
        row = 0
        while len(totals[row]) == m + 1:
            if row + 1 == len(totals):
                totals.append([])
                m2s.append([])
            n = 2.0 ** row
            t_row, v_row = totals[row], m2s[row]
            t0, t1 = t_row[0], t_row[1]
            d = t0 / n - t1 / n
            totals[row + 1].append(t0 + t1)
            m2s[row + 1].append(v_row[0] + v_row[1] + n * n * d * d / (n + n))
            del t_row[:2], v_row[:2]
            row += 1

    def _drop_oldest_bucket(self) -> float:
        totals, m2s = self._totals, self._m2s
        top = len(totals) - 1
        n = 2.0 ** top
        u = totals[top][0]
        v = m2s[top][0]
        self._width -= n
        self._total -= u
        d = u / n - self._total / self._width
        # Subtracting a bucket's share can round a constant window's m2 just below zero.
        self._m2 = max(0.0, self._m2 - (v + n * self._width * d * d / (n + self._width)))
        del totals[top][0], m2s[top][0]
        while len(totals) > 1 and not totals[-1]:
            totals.pop()
            m2s.pop()
        return n

    def _detect_change(self) -> bool:
        self._tick += 1
        if self._tick % self.clock != 0 or not self._width > self.grace_period:
            return False
        changed = False
        while self._first_cut_found():
            changed = True
            self._drop_oldest_bucket()
        return changed

    def _first_cut_found(self) -> bool:
        """True when some cut between adjacent buckets separates significantly different means."""
        width, total = self._width, self._total
        low = self.min_window_length
        hoeffding = self.bound == "hoeffding"
        if hoeffding:
            log_term = math.log(4.0 * width / self.delta)   # ln(4/delta'), delta' = delta / n
            scale = self.value_range
        else:
            log_term = math.log(2 * math.log(width) / self.delta)
            var_w = self._m2 / width
        totals = self._totals
        last_row = len(totals) - 1
        n0 = u0 = 0.0
        n1, u1 = width, total
        for row in range(last_row, -1, -1):
            size = 2.0 ** row
            row_totals = totals[row]
            last_k = len(row_totals) - 1
            for k, t in enumerate(row_totals):
                n0 += size
                n1 -= size
                u0 += t
                u1 -= t
                if row == 0 and k == last_k:
                    return False        # W1 would be empty: every cut tried
                if n1 < low or n0 < low:
                    continue
                diff = abs(u0 / n0 - u1 / n1)
                if hoeffding:
                    eps = scale * math.sqrt(0.5 * (1.0 / n0 + 1.0 / n1) * log_term)
                else:
                    m_recip = 1.0 / (n0 - low + 1) + 1.0 / (n1 - low + 1)
                    eps = math.sqrt(2 * m_recip * var_w * log_term) + 2 / 3 * log_term * m_recip
                if diff > eps:
                    return True
        return False

"""Cycle-time logging: every cycle's wake-up lateness and execution time, without allocating.

Each cycle writes two integers into preallocated rings and bumps one bin of two log-spaced histograms
(four bins per octave, so a percentile read from them is within 19 % of the exact value). The periodic
summary (p50, p99, p99.9, max, overruns, consecutive misses) is computed from the histogram counts
since the last summary — a fixed, small amount of work — and the exact figures come from the rings
when a run is saved (:meth:`CycleLog.save`) and read back by ``cell cycles show FILE``.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

_SUB = 4  # histogram bins per octave
_BINS = 40 * _SUB  # up to 2**40 ns (18 minutes)


def _bin(v: int) -> int:
    """Histogram bin of a non-negative integer: 4 per octave, exact below 4."""
    if v < 4:
        return v
    n = v.bit_length()
    return (n - 2) * _SUB + ((v >> (n - 3)) & 3)


def _bin_floor(b: int) -> int:
    """The smallest value that falls into bin ``b``."""
    if b < 4:
        return b
    octave, sub = divmod(b, _SUB)
    n = octave + 2
    return (4 + sub) << (n - 3)


def _percentile_from_hist(counts: NDArray[np.int64], q: float) -> float:
    total = int(counts.sum())
    if total == 0:
        return 0.0
    rank = q * (total - 1)
    cum = np.cumsum(counts)
    b = int(np.searchsorted(cum, rank, side="right"))
    lo = _bin_floor(b)
    hi = _bin_floor(b + 1)
    return 0.5 * (lo + hi) if b >= 4 else float(lo)


@dataclass(frozen=True)
class CycleSummary:
    """Figures over a stretch of cycles (times in µs)."""

    cycles: int
    late_p50_us: float
    late_p99_us: float
    late_p999_us: float
    late_max_us: float
    exec_p50_us: float
    exec_p99_us: float
    exec_p999_us: float
    exec_max_us: float
    overruns: int
    max_consecutive_misses: int
    exact: bool

    def line(self) -> str:
        """One log line."""
        return (f"{self.cycles} cycles: lateness p50 {self.late_p50_us:.1f} p99 {self.late_p99_us:.1f} "
                f"p99.9 {self.late_p999_us:.1f} max {self.late_max_us:.1f} µs; execution p50 "
                f"{self.exec_p50_us:.1f} p99 {self.exec_p99_us:.1f} max {self.exec_max_us:.1f} µs; "
                f"{self.overruns} missed period(s), longest run {self.max_consecutive_misses}")


class CycleLog:
    """Rings and histograms of lateness and execution time, fed once per cycle by the executive."""

    def __init__(self, capacity: int = 1 << 18, period_ns: int = 1_000_000) -> None:
        self.capacity = capacity
        self.period_ns = period_ns
        self.late = np.zeros(capacity, dtype=np.int64)
        self.exec = np.zeros(capacity, dtype=np.int64)
        self.missed = np.zeros(capacity, dtype=np.int32)
        self.late_hist = np.zeros(_BINS, dtype=np.int64)
        self.exec_hist = np.zeros(_BINS, dtype=np.int64)
        self._late_mark = np.zeros(_BINS, dtype=np.int64)
        self._exec_mark = np.zeros(_BINS, dtype=np.int64)
        self.count = 0
        self.overruns = 0
        self.consecutive_misses = 0
        self.max_consecutive_misses = 0
        self._mark_count = 0
        self._mark_overruns = 0
        self._late_max = 0
        self._exec_max = 0
        self._mark_max_run = 0

    def record(self, lateness_ns: int, execution_ns: int, missed_periods: int) -> None:
        """Store one cycle (allocation-free: integer arithmetic and array item stores)."""
        i = self.count % self.capacity
        late = lateness_ns if lateness_ns > 0 else 0
        ex = execution_ns if execution_ns > 0 else 0
        self.late[i] = late
        self.exec[i] = ex
        self.missed[i] = missed_periods
        lb = _bin(late)
        eb = _bin(ex)
        self.late_hist[lb if lb < _BINS else _BINS - 1] += 1
        self.exec_hist[eb if eb < _BINS else _BINS - 1] += 1
        if late > self._late_max:
            self._late_max = late
        if ex > self._exec_max:
            self._exec_max = ex
        if missed_periods:
            self.overruns += missed_periods
            self.consecutive_misses += 1
            if self.consecutive_misses > self.max_consecutive_misses:
                self.max_consecutive_misses = self.consecutive_misses
            if self.consecutive_misses > self._mark_max_run:
                self._mark_max_run = self.consecutive_misses
        else:
            self.consecutive_misses = 0
        self.count += 1

    def interval_summary(self) -> CycleSummary:
        """Figures since the previous call, from the histograms (bounded work, approximate percentiles)."""
        late = self.late_hist - self._late_mark
        ex = self.exec_hist - self._exec_mark
        self._late_mark[:] = self.late_hist
        self._exec_mark[:] = self.exec_hist
        cycles = self.count - self._mark_count
        overruns = self.overruns - self._mark_overruns
        self._mark_count, self._mark_overruns = self.count, self.overruns
        late_max, exec_max, run = self._late_max, self._exec_max, self._mark_max_run
        self._late_max = self._exec_max = self._mark_max_run = 0
        us = 1e-3
        return CycleSummary(cycles, _percentile_from_hist(late, 0.5) * us, _percentile_from_hist(late, 0.99) * us,
                            _percentile_from_hist(late, 0.999) * us, late_max * us,
                            _percentile_from_hist(ex, 0.5) * us, _percentile_from_hist(ex, 0.99) * us,
                            _percentile_from_hist(ex, 0.999) * us, exec_max * us, overruns, run, False)

    def arrays(self) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int32]]:
        """Lateness, execution time and missed periods of the cycles still in the rings, oldest first."""
        n = min(self.count, self.capacity)
        start = self.count % self.capacity if self.count > self.capacity else 0
        idx = (np.arange(n) + start) % self.capacity
        return self.late[idx], self.exec[idx], self.missed[idx]

    def tail(self, cycles: int) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int32]]:
        """Lateness, execution time and missed periods of the last ``cycles`` cycles, oldest first: copies only
        those (the cost does not grow with the log, so a status snapshot can ask for it every 100 cycles)."""
        n = min(self.count, self.capacity, max(0, int(cycles)))
        idx = (np.arange(self.count - n, self.count)) % self.capacity
        return self.late[idx], self.exec[idx], self.missed[idx]

    def summary(self) -> CycleSummary:
        """Exact figures over the cycles in the rings (outside the loop)."""
        return summarize(*self.arrays())

    def save(self, path: str | Path) -> None:
        """Write the rings and the summary (``.npz``); ``cell cycles show`` reads it."""
        late, ex, missed = self.arrays()
        summary = self.summary()
        np.savez_compressed(Path(path), late_ns=late, exec_ns=ex, missed=missed,
                            period_ns=np.int64(self.period_ns), summary=json.dumps(asdict(summary)))


def summarize(late_ns: NDArray[np.int64], exec_ns: NDArray[np.int64], missed: NDArray[np.int32]) -> CycleSummary:
    """Exact percentiles, overruns and the longest run of missed cycles."""
    if len(late_ns) == 0:
        return CycleSummary(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, True)
    us = 1e-3
    run = best = 0
    for m in (missed > 0):
        run = run + 1 if m else 0
        best = max(best, run)
    lp = np.percentile(late_ns, [50, 99, 99.9]) * us
    ep = np.percentile(exec_ns, [50, 99, 99.9]) * us
    return CycleSummary(len(late_ns), float(lp[0]), float(lp[1]), float(lp[2]), float(late_ns.max()) * us,
                        float(ep[0]), float(ep[1]), float(ep[2]), float(exec_ns.max()) * us, int(missed.sum()),
                        best, True)


@dataclass(frozen=True)
class LoadedLog:
    """A saved cycle log."""

    late_ns: NDArray[np.int64]
    exec_ns: NDArray[np.int64]
    missed: NDArray[np.int32]
    period_ns: int
    summary: CycleSummary


def load(path: str | Path) -> LoadedLog:
    """Read a file written by :meth:`CycleLog.save`; a damaged file raises ValueError saying so."""
    try:
        with np.load(Path(path)) as z:
            late, ex, missed = z["late_ns"], z["exec_ns"], z["missed"]
            period = int(z["period_ns"])
    except (OSError, KeyError, ValueError) as exc:
        raise ValueError(f"{path} is not a cycle log: {exc}") from exc
    return LoadedLog(late, ex, missed, period, summarize(late, ex, missed))


def text_histogram(values_ns: NDArray[np.int64], width: int = 50) -> str:
    """A log-binned histogram of values as text lines (µs)."""
    if len(values_ns) == 0:
        return "(no cycles)"
    edges_us = [0, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000, float("inf")]
    v = values_ns * 1e-3
    counts = [int(np.sum((v >= lo) & (v < hi))) for lo, hi in itertools.pairwise(edges_us)]
    top = max(counts) or 1
    lines = []
    for (lo, hi), c in zip(itertools.pairwise(edges_us), counts, strict=True):
        label = f"{lo:>6g}–{hi:<6g} µs" if hi != float("inf") else f"{lo:>6g}+       µs"
        bar = "#" * max(1 if c else 0, round(width * c / top))
        lines.append(f"{label} {c:>9}  {bar}")
    return "\n".join(lines)


def recent_stats(log: CycleLog, cycles: int = 2000) -> dict[str, float | int]:
    """Lateness and execution figures of the last ``cycles`` cycles, for a status snapshot (µs)."""
    if not log.count:
        return {}
    late, ex, _missed = log.tail(cycles)  # never the whole log: this runs inside the cycle, 10 times a second
    late_p50, late_p99 = np.percentile(late, [50, 99])
    return {"late_p50_us": round(float(late_p50) * 1e-3, 1),
            "late_p99_us": round(float(late_p99) * 1e-3, 1),
            "late_max_us": round(float(late.max()) * 1e-3, 1),
            "exec_p99_us": round(float(np.percentile(ex, 99)) * 1e-3, 1),
            "overruns": int(log.overruns)}


class SummaryFile:
    """Appends each periodic summary as one JSON line to a file (the executive's ``on_summary``)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._fh = self.path.open("a", encoding="utf-8")

    def __call__(self, summary: CycleSummary) -> None:
        self._fh.write(json.dumps(asdict(summary)) + "\n")
        self._fh.flush()

    def close(self) -> None:
        """Close the file."""
        self._fh.close()

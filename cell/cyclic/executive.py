"""The fixed-period executive: read → update → write at absolute deadlines, with overrun accounting.

The loop wakes at ``start + k·period`` (absolute deadlines, so errors do not accumulate), calls the
task's ``read``, ``update`` and ``write`` with the wake-up time, and records lateness and execution time
in the :class:`~cell.cyclic.cyclelog.CycleLog`. A wake-up a whole period or more late skips the missed
periods (they are counted, never run late one after another) and is logged at most once a second. When
``update`` (read to write) takes longer than the budget ``watchdog_overruns`` times in a row, the task's
``safe_state`` is called once. On a :class:`~cell.cyclic.clock.SimClock` the same loop runs in lockstep
without sleeping. Nothing raised by the task is let out of the loop: it becomes a safe stop.
"""

from __future__ import annotations

import gc
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from cell.cyclic.clock import Clock
from cell.cyclic.cyclelog import CycleLog, CycleSummary
from cell.cyclic.realtime import promote_other_threads, setup_realtime

log = logging.getLogger("cell.cyclic")


class CycleTask(Protocol):
    """What the executive runs; ``now_ns`` is the cycle's wake-up time."""

    def read(self, now_ns: int) -> None:
        """Take this cycle's inputs (bus exchange, decode)."""
        ...

    def update(self, now_ns: int) -> None:
        """Advance the logic one cycle."""
        ...

    def write(self, now_ns: int) -> None:
        """Put this cycle's outputs in place."""
        ...

    def safe_state(self, reason: str) -> None:
        """Hold everything safe (quick stop, valve as it is); called once when the watchdog trips."""
        ...


@dataclass(frozen=True)
class ExecutiveSettings:
    """Timing of the loop."""

    period_ns: int = 1_000_000
    watchdog_overruns: int = 5  # consecutive over-budget cycles that trip the watchdog
    budget_ns: int | None = None  # execution budget per cycle (default: the period)
    summary_every_cycles: int = 10_000  # periodic summary to the log (10 s at 1 kHz)
    overrun_log_interval_ns: int = 1_000_000_000
    realtime_priority: int | None = None  # SCHED_FIFO priority for the loop's thread (None: leave as is)
    cpus: frozenset[int] | None = None  # CPU affinity for the loop's thread
    lock_memory: bool = False  # mlockall before the loop
    helper_priority: int | None = None  # the process's other threads to SCHED_FIFO at this priority, on ``cpus``
    cpu_wake_latency_us: int | None = None  # hold every CPU's wake-up latency to this (PM QoS) while running


@dataclass
class ExecutiveStats:
    """What the loop has seen so far."""

    cycles: int = 0
    skipped_periods: int = 0
    watchdog_trips: int = 0
    task_errors: int = 0
    summaries: int = 0


class Executive:
    """Runs a :class:`CycleTask` at a fixed period on a clock (see the module docstring)."""

    def __init__(self, task: CycleTask, clock: Clock, settings: ExecutiveSettings | None = None,
                 cycle_log: CycleLog | None = None,
                 on_summary: Callable[[CycleSummary], None] | None = None) -> None:
        self.task = task
        self.clock = clock
        self.settings = settings or ExecutiveSettings()
        self.log = cycle_log or CycleLog(period_ns=self.settings.period_ns)
        self.stats = ExecutiveStats()
        self.on_summary = on_summary
        self._stop = False
        self._slow_in_row = 0
        self._tripped = False
        self._last_overrun_log = -(1 << 62)
        self._suppressed = 0

    def stop(self) -> None:
        """Ask the loop to end after the current cycle."""
        self._stop = True

    def run(self, cycles: int | None = None, *, freeze_gc: bool = True) -> ExecutiveStats:
        """Run ``cycles`` cycles (forever until :meth:`stop` if None); returns the statistics."""
        s = self.settings
        period = s.period_ns
        budget = s.budget_ns if s.budget_ns is not None else period
        task, clock, clog, stats = self.task, self.clock, self.log, self.stats
        gc_was_enabled = gc.isenabled()
        if s.realtime_priority or s.cpus or s.lock_memory or s.cpu_wake_latency_us is not None:
            for warning in setup_realtime(s.realtime_priority, set(s.cpus) if s.cpus else None, s.lock_memory,
                                          s.cpu_wake_latency_us):
                log.warning("real-time set-up: %s; carrying on without it", warning)
        if s.helper_priority:
            for warning in promote_other_threads(s.helper_priority, set(s.cpus) if s.cpus else None):
                log.warning("real-time set-up: %s; carrying on without it", warning)
        if freeze_gc:
            gc.collect()
            gc.freeze()  # everything alive now is left alone by the collector
            gc.disable()
        self._stop = False
        deadline = clock.now_ns() + period
        done = 0
        try:
            while not self._stop and (cycles is None or done < cycles):
                clock.sleep_until(deadline)
                wake = clock.now_ns()
                lateness = wake - deadline
                missed = 0
                if lateness >= period:
                    missed = lateness // period
                    deadline += missed * period
                    stats.skipped_periods += missed
                    self._overrun_logged(wake, missed)
                try:
                    task.read(wake)
                    task.update(wake)
                    task.write(wake)
                except Exception as exc:
                    stats.task_errors += 1
                    self._trip(f"cycle task raised {type(exc).__name__}: {exc}")
                execution = clock.now_ns() - wake
                clog.record(lateness, execution, missed)
                if execution > budget:
                    self._slow_in_row += 1
                    if self._slow_in_row >= s.watchdog_overruns:
                        self._trip(f"update took longer than {budget / 1e3:.0f} µs "
                                   f"{self._slow_in_row} cycles in a row")
                else:
                    self._slow_in_row = 0
                done += 1
                stats.cycles += 1
                if s.summary_every_cycles and stats.cycles % s.summary_every_cycles == 0:
                    self._summarize()
                deadline += period
        finally:
            if freeze_gc:
                gc.unfreeze()
                if gc_was_enabled:
                    gc.enable()
        return stats

    def _summarize(self) -> None:
        summary = self.log.interval_summary()
        self.stats.summaries += 1
        log.info("cycle summary: %s", summary.line())
        if self.on_summary is not None:
            self.on_summary(summary)

    def _overrun_logged(self, now: int, missed: int) -> None:
        if now - self._last_overrun_log >= self.settings.overrun_log_interval_ns:
            extra = f" ({self._suppressed} more since the last message)" if self._suppressed else ""
            log.warning("cycle woke %d period(s) late; missed periods skipped%s", missed, extra)
            self._last_overrun_log = now
            self._suppressed = 0
        else:
            self._suppressed += 1

    def _trip(self, reason: str) -> None:
        if self._tripped:
            return
        self._tripped = True
        self.stats.watchdog_trips += 1
        log.error("watchdog: %s; safe state", reason)
        try:
            self.task.safe_state(reason)
        except Exception:
            log.exception("safe_state() raised")

    @property
    def tripped(self) -> bool:
        """True once the watchdog (or a task error) has put the cell into its safe state."""
        return self._tripped

    def rearm(self) -> None:
        """After the cause is cleared (operator reset): the watchdog may trip again."""
        self._tripped = False
        self._slow_in_row = 0

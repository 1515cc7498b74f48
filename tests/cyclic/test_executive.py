"""The executive in lockstep: deadlines, skipped periods, watchdog, errors, and the cycle log."""

from __future__ import annotations

import logging
import os

import numpy as np
import pytest

from cell.cyclic.clock import RealClock, SimClock
from cell.cyclic.cyclelog import CycleLog, _bin, _bin_floor, load, summarize, text_histogram
from cell.cyclic.executive import Executive, ExecutiveSettings
from cell.cyclic.realtime import current_policy, reset_realtime, setup_realtime

PERIOD = 1_000_000


class Task:
    """Records its calls; ``cost_ns`` per cycle (by cycle index) is spent on the simulated clock."""

    def __init__(self, clock: SimClock, cost_ns: dict[int, int] | None = None, raise_at: int = -1) -> None:
        self.clock = clock
        self.cost_ns = cost_ns or {}
        self.raise_at = raise_at
        self.calls: list[tuple[str, int]] = []
        self.safe: list[str] = []
        self.n = 0

    def read(self, now_ns: int) -> None:
        self.calls.append(("read", now_ns))
        self.n += 1

    def update(self, now_ns: int) -> None:
        self.calls.append(("update", now_ns))
        k = self.n - 1  # this cycle's index
        if k == self.raise_at:
            raise RuntimeError("boom")
        self.clock.advance(self.cost_ns.get(k, 10_000))

    def write(self, now_ns: int) -> None:
        self.calls.append(("write", now_ns))

    def safe_state(self, reason: str) -> None:
        self.safe.append(reason)


def test_each_cycle_reads_updates_writes_at_absolute_deadlines() -> None:
    clock = SimClock(5_000)
    task = Task(clock)
    stats = Executive(task, clock, ExecutiveSettings(period_ns=PERIOD)).run(10)
    assert stats.cycles == 10 and stats.skipped_periods == 0
    assert [c[0] for c in task.calls[:6]] == ["read", "update", "write", "read", "update", "write"]
    wakes = [t for name, t in task.calls if name == "read"]
    assert wakes == [5_000 + (k + 1) * PERIOD for k in range(10)]  # no drift from the 10 µs of work


def test_a_late_cycle_skips_the_missed_periods_and_counts_them(caplog: pytest.LogCaptureFixture) -> None:
    clock = SimClock(0)
    task = Task(clock, cost_ns={3: 3_500_000})  # cycle 3 takes 3.5 periods
    ex = Executive(task, clock, ExecutiveSettings(period_ns=PERIOD))
    with caplog.at_level(logging.WARNING, logger="cell.cyclic"):
        stats = ex.run(10)
    wakes = [t for name, t in task.calls if name == "read"]
    assert wakes[3] == 4_000_000
    assert wakes[4] == 7_500_000  # due at 5 ms, woke 2.5 periods late ...
    assert wakes[5] == 8_000_000  # ... then back on the grid, the missed periods skipped
    assert stats.skipped_periods == 2
    assert ex.log.overruns == 2 and ex.log.max_consecutive_misses == 1
    assert "late" in caplog.text


def test_overrun_messages_are_rate_limited(caplog: pytest.LogCaptureFixture) -> None:
    clock = SimClock(0)
    task = Task(clock, cost_ns=dict.fromkeys(range(0, 200, 2), 2500000))
    ex = Executive(task, clock, ExecutiveSettings(period_ns=PERIOD, watchdog_overruns=1000))
    with caplog.at_level(logging.WARNING, logger="cell.cyclic"):
        ex.run(200)
    assert ex.stats.skipped_periods >= 100
    assert 1 <= caplog.text.count("period(s) late") <= 2  # about 0.5 s of simulated time


def test_watchdog_puts_the_task_in_its_safe_state_after_n_slow_cycles() -> None:
    clock = SimClock(0)
    task = Task(clock, cost_ns=dict.fromkeys(range(20, 40), 1200000))
    ex = Executive(task, clock, ExecutiveSettings(period_ns=PERIOD, watchdog_overruns=5))
    ex.run(25)
    assert len(task.safe) == 1 and "5 cycles in a row" in task.safe[0]
    assert ex.tripped
    ex.run(20)
    assert len(task.safe) == 1  # once, until rearmed
    ex.rearm()
    assert not ex.tripped


def test_four_slow_cycles_in_a_row_do_not_trip_a_limit_of_five() -> None:
    clock = SimClock(0)
    cost = dict.fromkeys(list(range(10, 14)) + list(range(20, 24)), 1200000)
    task = Task(clock, cost_ns=cost)
    ex = Executive(task, clock, ExecutiveSettings(period_ns=PERIOD, watchdog_overruns=5))
    ex.run(40)
    assert task.safe == []


def test_an_exception_in_the_task_becomes_a_safe_stop_not_a_crash() -> None:
    clock = SimClock(0)
    task = Task(clock, raise_at=3)
    ex = Executive(task, clock, ExecutiveSettings(period_ns=PERIOD))
    stats = ex.run(10)
    assert stats.cycles == 10 and stats.task_errors == 1
    assert task.safe == ["cycle task raised RuntimeError: boom"]


def test_periodic_summaries_reach_the_callback() -> None:
    clock = SimClock(0)
    seen = []
    ex = Executive(Task(clock), clock, ExecutiveSettings(period_ns=PERIOD, summary_every_cycles=100),
                   on_summary=seen.append)
    ex.run(350)
    assert [s.cycles for s in seen] == [100, 100, 100]
    assert seen[0].exec_p50_us == pytest.approx(10.0, rel=0.2)


def test_histogram_bins_are_monotone_and_within_a_fifth_of_the_value() -> None:
    values = np.unique(np.logspace(0, 9, 2000).astype(np.int64))
    bins = [_bin(int(v)) for v in values]
    assert bins == sorted(bins)
    for v, b in zip(values, bins, strict=True):
        assert _bin_floor(b) <= v < _bin_floor(b + 1)
        assert _bin_floor(b + 1) - _bin_floor(b) <= max(1, 0.25 * v)


def test_interval_summary_approximates_the_exact_percentiles() -> None:
    rng = np.random.default_rng(2)
    log = CycleLog(capacity=50_000)
    late = rng.lognormal(np.log(30_000), 0.6, 40_000).astype(np.int64)
    for v in late:
        log.record(int(v), int(v) // 3, 0)
    approx = log.interval_summary()
    exact = log.summary()
    assert exact.exact and not approx.exact
    for a, e in ((approx.late_p50_us, exact.late_p50_us), (approx.late_p99_us, exact.late_p99_us),
                 (approx.late_p999_us, exact.late_p999_us)):
        assert a == pytest.approx(e, rel=0.2)
    assert approx.late_max_us == exact.late_max_us
    assert log.interval_summary().cycles == 0  # the next interval starts empty


def test_the_ring_keeps_the_newest_cycles_and_saves_them(tmp_path) -> None:  # type: ignore[no-untyped-def]
    log = CycleLog(capacity=100, period_ns=PERIOD)
    for k in range(250):
        log.record(k, 2 * k, 1 if k in (240, 241) else 0)
    late, _ex, _missed = log.arrays()
    assert late.tolist() == list(range(150, 250))
    path = tmp_path / "cycles.npz"
    log.save(path)
    loaded = load(path)
    assert loaded.period_ns == PERIOD and loaded.summary.cycles == 100
    assert loaded.summary.max_consecutive_misses == 2 and loaded.summary.overruns == 2
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a log")
    with pytest.raises(ValueError, match="not a cycle log"):
        load(bad)
    assert "#" in text_histogram(late * 1000)


def test_summary_of_nothing_is_zero() -> None:
    s = summarize(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int32))
    assert s.cycles == 0


def test_real_clock_wakes_at_or_after_the_deadline() -> None:
    clock = RealClock(spin_ns=100_000)
    for _ in range(20):
        deadline = clock.now_ns() + 300_000
        clock.sleep_until(deadline)
        assert clock.now_ns() >= deadline


def test_realtime_setup_reports_what_it_could_not_get() -> None:
    warnings = setup_realtime(priority=10, cpus=None, lock_memory=False)
    try:
        policy, prio = current_policy()
        if warnings:
            assert all("refused" in w for w in warnings) and policy == "SCHED_OTHER"
        else:
            assert (policy, prio) == ("SCHED_FIFO", 10)
    finally:
        reset_realtime()
    assert current_policy()[0] == "SCHED_OTHER"


def test_cycles_show_prints_the_summary_and_writes_a_png(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    from cell.cli import main

    clock = SimClock(0)
    ex = Executive(Task(clock, cost_ns={50: 2_200_000}), clock, ExecutiveSettings(period_ns=PERIOD))
    ex.run(300)
    path = tmp_path / "run.npz"
    ex.log.save(path)
    assert main(["cycles", "show", str(path)]) == 0
    out = capsys.readouterr().out
    assert "300 cycles" in out and "1 missed period(s)" in out and "execution time" in out
    png = tmp_path / "run.png"
    assert png.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["cycles", "show", str(tmp_path / "missing.npz")]) == 2


def test_periodic_summaries_are_written_to_a_file(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import json

    from cell.cyclic.cyclelog import SummaryFile

    clock = SimClock(0)
    out = SummaryFile(tmp_path / "summary.jsonl")
    Executive(Task(clock, cost_ns={150: 2_500_000}), clock,
              ExecutiveSettings(period_ns=PERIOD, summary_every_cycles=100), on_summary=out).run(300)
    out.close()
    rows = [json.loads(line) for line in (tmp_path / "summary.jsonl").read_text().splitlines()]
    assert [r["cycles"] for r in rows] == [100, 100, 100]
    assert [r["overruns"] for r in rows] == [0, 1, 0]


def test_the_executive_asks_for_real_time_and_carries_on_when_refused(caplog: pytest.LogCaptureFixture) -> None:
    clock = SimClock(0)
    settings = ExecutiveSettings(period_ns=PERIOD, realtime_priority=5, cpus=frozenset({0}))
    try:
        with caplog.at_level(logging.WARNING, logger="cell.cyclic"):
            stats = Executive(Task(clock), clock, settings).run(5)
        assert stats.cycles == 5
        policy, prio = current_policy()
        assert (policy, prio) == ("SCHED_FIFO", 5) or "carrying on without it" in caplog.text
    finally:
        reset_realtime()
        import os

        os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))


def test_a_lockstep_clock_runs_its_hooks_before_each_jump() -> None:
    from cell.cyclic.clock import LockstepClock

    clock = LockstepClock(0)
    seen: list[tuple[int, int]] = []
    clock.add_hook(lambda deadline: seen.append((clock.now_ns(), deadline)))
    clock.sleep_until(1_000)
    clock.sleep_until(2_000)
    assert seen == [(0, 1_000), (1_000, 2_000)]
    assert clock.now_ns() == 2_000


def test_the_snapshot_figures_look_at_the_last_cycles_only() -> None:
    from cell.cyclic.cyclelog import recent_stats

    log = CycleLog(capacity=1 << 17, period_ns=1_000_000)
    for k in range(100_000):  # a slow start, then fast cycles: the snapshot must show the recent ones
        log.record(900_000 if k < 98_000 else 1_000, 500_000 if k < 98_000 else 2_000, 0)
    late, ex, _ = log.tail(2000)
    assert len(late) == 2000 and late.max() == 1_000 and ex.max() == 2_000
    stats = recent_stats(log, cycles=2000)
    assert stats["late_max_us"] == 1.0 and stats["exec_p99_us"] == 2.0
    small = CycleLog(capacity=8, period_ns=1_000_000)
    for k in range(11):  # wrapped once: the last five, oldest first
        small.record(k, k, 0)
    assert list(small.tail(5)[0]) == [6, 7, 8, 9, 10] and list(small.tail(50)[0]) == [3, 4, 5, 6, 7, 8, 9, 10]


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root (CAP_SYS_NICE)")
def test_the_controllers_helper_threads_are_raised_to_a_real_time_priority_on_the_cycles_cpu() -> None:
    import threading

    from cell.cyclic.realtime import promote_other_threads

    stop = threading.Event()
    helper = threading.Thread(target=stop.wait, name="helper")
    helper.start()
    try:
        cpu = max(os.sched_getaffinity(0))
        assert promote_other_threads(10, {cpu}) == []
        tid = helper.native_id
        assert tid is not None
        assert os.sched_getscheduler(tid) == os.SCHED_FIFO and os.sched_getparam(tid).sched_priority == 10
        assert os.sched_getaffinity(tid) == {cpu}
        assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the calling thread is left as it was
    finally:
        stop.set()
        helper.join()

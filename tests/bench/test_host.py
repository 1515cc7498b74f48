"""`cell bench host`: the host's wake-ups and a cycle's work, judged by the cell's own two watchdogs."""

from __future__ import annotations

import os

import numpy as np

from cell.bench.host import format_table, lateness_figures, run_host_bench
from cell.config.schema import CellConfig

PERIOD = 1_000_000
STALL = 100_000_000


def test_a_host_fit_for_the_cell_has_no_run_of_overruns_that_would_trip_the_executive() -> None:
    late = np.full(10_000, 5_000, dtype=np.int64)
    took = np.full(10_000, 300_000, dtype=np.int64)
    took[100:104] = 1_500_000  # four cycles in a row whose work took longer than a period: one short of five
    late[5_000] = 30_000_000  # one stall of 30 ms: the drives' watchdog is 100 ms
    f = lateness_figures(late, took, PERIOD, 5, STALL)
    assert f["fit"] and f["overruns"] == 4 and f["overruns_in_a_row"] == 4
    assert f["late_share"] == 1 / 10_000 and f["late_max_us"] == 30_000.0 and f["late_p50_us"] == 5.0
    assert f["stall_max_ms"] == 30.0 and f["work_p50_us"] == 300.0

    took[104] = 1_200_000  # the fifth in a row: the executive would have made a safe stop
    f = lateness_figures(late, took, PERIOD, 5, STALL)
    assert not f["fit"] and f["overruns_in_a_row"] == 5


def test_a_stall_as_long_as_the_drives_watchdog_makes_the_host_unfit_and_late_by_a_fifth_is_counted() -> None:
    late = np.zeros(1_000, dtype=np.int64)
    took = np.full(1_000, 300_000, dtype=np.int64)
    late[::10] = 250_000  # later than a fifth of a period, every tenth wake-up: counted, not judged
    assert lateness_figures(late, took, PERIOD, 5, STALL)["late_share"] == 0.1
    assert lateness_figures(late, took, PERIOD, 5, STALL)["fit"]
    took[500] = STALL  # the work held up for as long as the drives' watchdog
    assert not lateness_figures(late, took, PERIOD, 5, STALL)["fit"]


def test_the_bench_runs_a_loop_on_every_cpu_does_the_work_and_prints_one_row_each() -> None:
    f = run_host_bench(CellConfig(), seconds=0.2, work_us=200.0)
    cpus = sorted(os.sched_getaffinity(0))
    assert [c["cpu"] for c in f["cpus"]] == cpus
    assert all(c["cycles"] == 200 and c["late_p50_us"] >= 0.0 for c in f["cpus"])
    assert all(c["work_p50_us"] >= 100.0 for c in f["cpus"])  # the fixed work is there (200 µs when alone)
    text = format_table(f)
    assert len([t for t in text.splitlines() if t.split() and t.split()[0].isdigit()]) == len(cpus)
    assert "watchdog_overruns" in text and "200 µs of fixed work" in text

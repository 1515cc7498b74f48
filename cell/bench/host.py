"""`cell bench host`: how punctually this host runs a real-time loop, before any of the cell runs on it.

cyclictest's measurement (rt-tests), with a cycle's work in it: on every CPU at once, a loop at SCHED_FIFO
with the controller's own clock (:class:`~cell.cyclic.clock.RealClock`: sleep, then spin the last ``[cycle]
wake_spin_ns``) wakes at each deadline of the cycle period and does a fixed amount of work, about what the
controller's update takes. The bench records how late each wake-up came and how long the same work took.
Nothing of the cell runs, so what it shows is the host's: the kernel, the hypervisor taking the CPU away,
whatever else the machine does.

Every wall-clock figure of the cell rests on this, so the bench judges the host by the cell's own two
watchdogs: the executive makes a safe stop after ``[cycle] watchdog_overruns`` updates in a row that took
longer than a period, and the slaves' process-data watchdog (``[ethercat] watchdog_ms``) faults the drives
on a stall that long. Fit: neither would trip on the host alone. The cell adds its own load, and its update
waits on the bus exchange with the other CPU, so fit is needed, not enough. The share of wake-ups later
than a fifth of a period is given as a figure, not judged. The loops hold the CPUs' wake-up latency as the
controller does (``[cycle] cpu_wake_latency_us``; ``--config`` with -1 measures the host without it).
"""

from __future__ import annotations

import multiprocessing as mp
import os
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cell.bench import BenchOptions
from cell.config.schema import CellConfig

LATE_FRACTION_OF_PERIOD = 0.2  # the share of wake-ups later than this part of a period is reported
PRIORITY = 50  # the controller's cycle priority
WORK_US = 300.0  # each cycle's fixed work: about what the controller's update takes here (decision 0039)


def lateness_figures(late_ns: NDArray[np.int64], took_ns: NDArray[np.int64], period_ns: int,
                     watchdog_overruns: int, stall_limit_ns: int) -> dict[str, Any]:
    """The figures of one CPU's cycles, in order: ``late_ns`` (how late each wake-up came) and ``took_ns``
    (how long the fixed work after it took). Percentiles in µs; the share of wake-ups later than
    :data:`LATE_FRACTION_OF_PERIOD` of ``period_ns``; the cycles whose work took longer than a period, as the
    executive counts an update's overrun, and the longest run of them in a row; the longest stall (a
    wake-up's lateness or a cycle's work); ``fit``: that run shorter than ``watchdog_overruns`` and no stall
    as long as ``stall_limit_ns``. Pure."""
    late = np.asarray(late_ns, dtype=np.int64)
    took = np.asarray(took_ns, dtype=np.int64)
    if late.size == 0 or late.shape != took.shape:
        raise ValueError("no cycles to judge, or lateness and work of different lengths")
    us = 1e-3
    over = took > period_ns
    longest = 0
    run = 0
    for flag in over.tolist():
        run = run + 1 if flag else 0
        longest = max(longest, run)
    stall = int(max(late.max(), took.max()))
    return {
        "cycles": int(late.size),
        "late_p50_us": float(np.percentile(late, 50)) * us,
        "late_p99_us": float(np.percentile(late, 99)) * us,
        "late_p999_us": float(np.percentile(late, 99.9)) * us,
        "late_max_us": float(late.max()) * us,
        "late_share": float(np.mean(late > LATE_FRACTION_OF_PERIOD * period_ns)),
        "work_p50_us": float(np.percentile(took, 50)) * us,
        "work_p99_us": float(np.percentile(took, 99)) * us,
        "work_max_us": float(took.max()) * us,
        "overruns": int(over.sum()),
        "overruns_in_a_row": longest,
        "stall_max_ms": stall * 1e-6,
        "fit": bool(longest < watchdog_overruns and stall < stall_limit_ns),
    }


def _work(n: int) -> int:
    """A fixed amount of interpreter work (``n`` turns of a small loop): the stand-in for one cycle's update."""
    acc = 0
    for i in range(n):
        acc ^= i
    return acc


def _turns_for(work_ns: int) -> int:
    """The turns of :func:`_work` that take ``work_ns`` on this CPU, from the fastest of several tries."""
    import time

    probe = 20_000
    best = min(_timed(probe, time.perf_counter_ns) for _ in range(7))
    return max(1, int(probe * work_ns / max(best, 1)))


def _timed(n: int, now: Any) -> int:
    t = now()
    _work(n)
    return int(now() - t)


def _loop(cpu: int, seconds: float, period_ns: int, spin_ns: int, work_ns: int, out: Any,
          wake_latency_us: int | None = None) -> None:
    """One CPU's loop (in a process of its own): each wake-up's lateness and how long the same fixed work
    took after it, or the reasons the real-time set-up was refused, on ``out``."""
    from cell.cyclic.clock import RealClock
    from cell.cyclic.realtime import setup_realtime

    refused = setup_realtime(PRIORITY, {cpu}, cpu_wake_latency_us=wake_latency_us)
    turns = _turns_for(work_ns) if work_ns > 0 else 0
    clock = RealClock(spin_ns)
    n = max(1, int(seconds * 1e9 / period_ns))
    late = np.zeros(n, dtype=np.int64)  # allocated before the loop
    took = np.zeros(n, dtype=np.int64)
    deadline = clock.now_ns() + period_ns
    for k in range(n):
        clock.sleep_until(deadline)
        wake = clock.now_ns()
        _work(turns)
        end = clock.now_ns()
        late[k] = wake - deadline
        took[k] = end - wake
        deadline += period_ns
        if end >= deadline:  # a whole period gone: the next deadline is the next one still ahead
            deadline += ((end - deadline) // period_ns + 1) * period_ns
    out.put((cpu, late, took, refused))


def run_host_bench(cfg: CellConfig, seconds: float = 20.0, work_us: float = WORK_US) -> dict[str, Any]:
    """A loop on every CPU of this process's affinity for ``seconds``, all at once, each cycle doing
    ``work_us`` of fixed work; the figures of each CPU (:func:`lateness_figures`) and whether the host is fit
    on all of them."""
    period_ns = cfg.cycle.period_ns
    cpus = sorted(os.sched_getaffinity(0))
    ctx = mp.get_context("fork")
    out = ctx.Queue()
    work_ns = int(work_us * 1e3)
    latency = cfg.cycle.wake_latency_request_us  # what the controller holds while it runs
    procs = [ctx.Process(target=_loop, args=(c, seconds, period_ns, cfg.cycle.wake_spin_ns, work_ns, out,
                                             latency), daemon=True) for c in cpus]
    for p in procs:
        p.start()
    results = [out.get(timeout=seconds + 60.0) for _ in procs]
    for p in procs:
        p.join(10.0)
    stall_ns = int(cfg.ethercat.watchdog_ms * 1e6)
    per_cpu = []
    refused: list[str] = []
    for cpu, late, took, why in sorted(results, key=lambda r: r[0]):
        per_cpu.append({"cpu": cpu, **lateness_figures(late, took, period_ns, cfg.cycle.watchdog_overruns,
                                                       stall_ns)})
        refused += [f"CPU {cpu}: {w}" for w in why]
    return {"period_us": period_ns * 1e-3, "seconds": seconds, "work_us": work_us,
            "cpu_wake_latency_us": latency, "watchdog_overruns": cfg.cycle.watchdog_overruns,
            "stall_limit_ms": cfg.ethercat.watchdog_ms,
            "cpus": per_cpu, "fit": all(c["fit"] for c in per_cpu),
            "realtime_refused": "; ".join(refused)}


def figures(cfg: CellConfig, options: BenchOptions) -> dict[str, Any]:
    """`cell bench host`: :func:`run_host_bench` for ``options.seconds``."""
    return run_host_bench(cfg, seconds=options.seconds)


def _latency_words(latency_us: int | None) -> str:
    if latency_us is None:
        return "the CPUs' idle states left alone ([cycle] cpu_wake_latency_us -1)"
    return f"CPU wake-up latency held to {latency_us} µs, as the controller holds it ([cycle] cpu_wake_latency_us)"


def format_table(f: dict[str, Any]) -> str:
    """The figures as a table, one row per CPU, with the verdict."""
    head = (f"host benchmark: a SCHED_FIFO loop on every CPU at once, {f['period_us']:.0f} µs period, "
            f"{f['work_us']:.0f} µs of fixed work a cycle, {f['seconds']:.0f} s (nothing of the cell running); "
            f"{_latency_words(f.get('cpu_wake_latency_us'))}\n\n")
    cols = ("CPU", "cycles", "late p50 / p99 / p99.9 / max (µs)", f"late > {LATE_FRACTION_OF_PERIOD:.0%}",
            "work p50 / p99 / max (µs)", "work > period", "in a row")
    rows = [cols] + [(str(c["cpu"]), str(c["cycles"]),
                      f"{c['late_p50_us']:.1f} / {c['late_p99_us']:.1f} / {c['late_p999_us']:.1f} / "
                      f"{c['late_max_us']:.0f}", f"{c['late_share']:.2%}",
                      f"{c['work_p50_us']:.0f} / {c['work_p99_us']:.0f} / {c['work_max_us']:.0f}",
                      str(c["overruns"]), str(c["overruns_in_a_row"])) for c in f["cpus"]]
    widths = [max(len(r[i]) for r in rows) for i in range(len(cols))]
    table = "\n".join("  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip() for r in rows)
    verdict = ("neither would have tripped on this host alone (the cell adds its load, and its bus exchange waits "
               "on the other CPU)" if f["fit"] else
               "NOT MET: on this host the cell's watchdogs trip of themselves, and its wall-clock figures are the "
               "host's as much as the cell's")
    target = (f"\n\ntargets: fewer than {f['watchdog_overruns']} cycles in a row whose work took longer than a "
              f"period ([cycle] watchdog_overruns), no stall of {f['stall_limit_ms']:.0f} ms ([ethercat] "
              f"watchdog_ms): {verdict}")
    refused = f"\nreal-time set-up refused: {f['realtime_refused']}" if f["realtime_refused"] else ""
    return head + table + target + refused

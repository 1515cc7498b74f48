"""`cell bench bus`: the real SOEM master against the slave emulator at the cycle rate, for a while.

Part of the CLI layer: it joins the master, the emulator (``cell/sim``) and the executive's real-time
set-up (``cell/cyclic``).

It brings the configured chain up over a veth pair into a network namespace, enables the drives, and
runs an absolute-deadline loop at the configured period that moves every arm on a slow sine, measuring
the round trip of each exchange, the working-counter errors and how late each cycle woke. Figures come
from this one run on this machine; the loop here is the benchmark's own, not the cell's executive.
"""

from __future__ import annotations

import gc
import math
import os
import time
from typing import Any

import numpy as np

from cell.bench import BenchOptions, BenchUnavailableError
from cell.config.schema import CellConfig
from cell.cyclic.realtime import reset_realtime, setup_realtime
from cell.io.cell_io import attach_cell_io
from cell.io.ethercat.bus import ExchangeResult
from cell.io.ethercat.cia402 import Goal
from cell.io.ethercat.soem import soem_bus_for
from cell.sim.ethercat.netns import MASTER_IF, EmulatedNetwork, can_make_networks


def run_bus_bench(cfg: CellConfig, seconds: float = 60.0, config_path: str | None = None,
                  cpu: int | None = None) -> dict[str, Any]:
    """Run the bus at the configured period for ``seconds``; the figures as one flat mapping."""
    period_ns = cfg.cycle.period_ns
    n = max(1, int(seconds * 1e9 / period_ns))
    cpu = cpu if cpu is not None else (os.cpu_count() or 1) - 1
    affinity = os.sched_getaffinity(0)
    with EmulatedNetwork(config_path=config_path, cpu=cpu) as _net:
        bus = soem_bus_for(cfg, MASTER_IF)
        try:
            t_up = time.perf_counter()
            bus.configure()
            bus.activate()
            bring_up_s = time.perf_counter() - t_up
            io = attach_cell_io(cfg, bus)
            for d in io.drives:
                d.command(Goal.ENABLED)
            # The master beside the emulator on one core (no cross-core wake-up), real-time, memory locked,
            # the collector frozen: what the cell's executive does too.
            rt_warnings = setup_realtime(priority=45, cpus={cpu}, lock_memory=True,
                                         cpu_wake_latency_us=cfg.cycle.wake_latency_request_us)
            gc.collect()
            gc.freeze()
            gc.disable()
            rtt = np.zeros(n, dtype=np.int64)
            late = np.zeros(n, dtype=np.int64)
            bad = 0
            faults = 0
            base: list[float] | None = None
            deadline = time.monotonic_ns() + period_ns
            skipped = 0
            for k in range(n):
                now = time.monotonic_ns()
                if deadline > now:
                    # Sleep, do not spin: the emulator shares this core and must run meanwhile.
                    time.sleep((deadline - now) * 1e-9)
                    now = time.monotonic_ns()
                late[k] = now - deadline
                if now - deadline >= period_ns:  # missed whole periods: skip them, as the cell's loop does
                    missed = (now - deadline) // period_ns
                    skipped += int(missed)
                    deadline += missed * period_ns
                deadline += period_ns
                if base is None and all(d.enabled for d in io.drives):
                    base = [d.actual_rad for d in io.drives]
                if base is not None:
                    s = 0.2 * math.sin(2.0 * math.pi * 0.5 * k * period_ns * 1e-9)
                    for j, d in enumerate(io.drives):
                        d.command(Goal.ENABLED, base[j] + s)
                io.write()
                a = time.perf_counter_ns()
                result, _wkc = bus.exchange()
                rtt[k] = time.perf_counter_ns() - a
                io.read()
                if result is not ExchangeResult.OK:
                    bad += 1
                    if result is ExchangeResult.BUS_FAULT:
                        faults += 1
                        bus.recover()
            enabled = all(d.enabled for d in io.drives)
            end_states = ", ".join(f"{d.state.name}/0x{d.error_code:04X}" for d in io.drives)
        finally:
            gc.unfreeze()
            gc.enable()
            reset_realtime()
            os.sched_setaffinity(0, affinity)
            bus.close()
    us = 1e-3
    return {
        "cycles": n,
        "period_us": period_ns * us,
        "bring_up_ms": bring_up_s * 1e3,
        "rtt_p50_us": float(np.percentile(rtt, 50)) * us,
        "rtt_p99_us": float(np.percentile(rtt, 99)) * us,
        "rtt_max_us": float(rtt.max()) * us,
        "wkc_errors": bad,
        "wkc_errors_per_1e4": bad * 1e4 / n,
        "bus_faults": faults,
        "late_p50_us": float(np.percentile(late, 50)) * us,
        "late_p99_us": float(np.percentile(late, 99)) * us,
        "late_max_us": float(late.max()) * us,
        "overruns": int(np.sum(late > period_ns)),
        "skipped_periods": skipped,
        "drives_enabled_at_end": enabled,
        "realtime_refused": "; ".join(rt_warnings),
        "drive_states_at_end": end_states,
    }


def figures(cfg: CellConfig, options: BenchOptions) -> dict[str, Any]:
    """`cell bench bus`: :func:`run_bus_bench` for ``options.seconds`` (:class:`BenchUnavailableError` where no
    network namespace can be made)."""
    ok, why = can_make_networks()
    if not ok:
        raise BenchUnavailableError(why)
    return run_bus_bench(cfg, seconds=options.seconds, config_path=options.config_path)


def format_table(f: dict[str, Any]) -> str:
    """The figures as a table."""
    rows = [
        ("cycles", f"{f['cycles']} at {f['period_us']:.0f} µs"),
        ("bring-up to OP", f"{f['bring_up_ms']:.1f} ms"),
        ("round trip p50 / p99 / max", f"{f['rtt_p50_us']:.1f} / {f['rtt_p99_us']:.1f} / {f['rtt_max_us']:.0f} µs"),
        ("working-counter errors", f"{f['wkc_errors']} ({f['wkc_errors_per_1e4']:.2f} per 10^4 cycles; "
                                   f"target < 1: {'met' if f['wkc_errors_per_1e4'] < 1 else 'NOT MET'})"),
        ("bus faults", str(f["bus_faults"])),
        ("wake-up lateness p50 / p99 / max", f"{f['late_p50_us']:.1f} / {f['late_p99_us']:.1f} / "
                                             f"{f['late_max_us']:.0f} µs"),
        ("cycles later than one period", str(f["overruns"])),
        ("drives enabled at the end", "yes" if f["drives_enabled_at_end"] else f"NO ({f['drive_states_at_end']})"),
        ("real-time set-up refused", f["realtime_refused"] or "nothing"),
    ]
    width = max(len(r[0]) for r in rows)
    return "bus benchmark (SOEM master ↔ slave emulator over veth)\n\n" + "\n".join(
        f"{name:<{width}}  {value}" for name, value in rows)

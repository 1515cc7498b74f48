"""`cell bench cycle`: what one cycle of the controller costs, and how punctual the loop is in real time.

1. Update cost: the lockstep cell under a steady stream of devices at the belt speed; the state
   machine's tick (``update``) is timed every cycle on this machine's clock.
2. Real time: the controller on the real SOEM master against the slave emulator (needs root for the
   network namespace), at the cycle period for ``seconds``, with jobs arriving as a steady stream and the
   vision worker's load simulated by a busy process on the other core; wake-up lateness and missed
   periods come from the executive's own cycle log. Part of the CLI layer: it wires every package.
"""

from __future__ import annotations

import contextlib
import gc
import multiprocessing as mp
import os
import sys
import time
from typing import Any

import numpy as np

from cell.bench import BenchOptions
from cell.config.schema import CellConfig
from cell.io.links.jobs import Job


def update_cost(cfg: CellConfig, seconds: float = 30.0) -> dict[str, float]:
    """p50/p99/max of ``update`` over a lockstep run with a device every 600 mm at the belt speed.

    The bench runs the lockstep cell's cycle in its own loop (the clock's wait, then read, update and write,
    as the executive calls them) and times ``update`` around its direct call.
    """
    from cell.run.lockstep import LockstepCell
    from cell.sim.lockstep import Device

    n = int(seconds * cfg.belt.speed_mm_s / 600.0) + 2
    rng = np.random.default_rng(3)
    devices = [Device(i + 1, x_mm=-200.0 - 600.0 * i, y_mm=float(rng.uniform(150.0, 650.0)),
                      angle_rad=float(rng.uniform(-3.1, 3.1)), has_battery=bool(rng.random() < 0.7))
               for i in range(n)]
    cell = LockstepCell(devices, cfg)
    cycles = round(seconds / cfg.cycle.period_s)
    times = np.zeros(cycles, dtype=np.int64)
    task, clock, period = cell.controller, cell.clock, cfg.cycle.period_ns
    deadline = clock.now_ns() + period
    clock_ns = time.perf_counter_ns
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        for i in range(cycles):
            clock.sleep_until(deadline)
            now = clock.now_ns()
            task.read(now)
            t0 = clock_ns()
            task.update(now)
            times[i] = clock_ns() - t0
            task.write(now)
            deadline += period
    finally:
        gc.unfreeze()
        gc.enable()
    t = times * 1e-3
    return {"update_p50_us": float(np.percentile(t, 50)), "update_p99_us": float(np.percentile(t, 99)),
            "update_p999_us": float(np.percentile(t, 99.9)), "update_max_us": float(t.max()),
            "lockstep_picked": float(cell.machine.counters.picked)}


class EncoderJobFeed:
    """A job source (the job queue's ``pop``/``overflows``) that announces a device every ``pitch_mm`` of
    belt travel, read from the encoder handle it is given, as the vision worker would at the scan line.

    ``encoder`` is set once the controller's handles exist; until then, and before the first pitch of
    travel, there is no job.
    """

    def __init__(self, counts_per_mm: float, pitch_mm: float = 600.0) -> None:
        self.pitch_counts = round(pitch_mm * counts_per_mm)
        self.encoder: Any = None
        self.announced = 0
        self._next: int | None = None

    def pop(self) -> Job | None:
        """A device crossing the scan line now, once per pitch of travel; else None."""
        if self.encoder is None:
            return None
        count = int(self.encoder.count())
        if self._next is None:
            self._next = count + self.pitch_counts
            return None
        if count < self._next:
            return None
        self._next += self.pitch_counts
        self.announced += 1
        return Job(self.announced, self.announced, (0.0, 400.0), (140.0, 70.0), 0.0, count, 0, 0)

    @property
    def overflows(self) -> int:
        """Never any: jobs are made as they are taken."""
        return 0


def _burn(stop_at: float, cpu: int) -> None:
    """The vision worker's stand-in: dense numeric work on its own core until ``stop_at``."""
    with contextlib.suppress(OSError):
        os.sched_setaffinity(0, {cpu})
    a = np.random.default_rng(0).random((256, 256))
    while time.time() < stop_at:
        a = np.tanh(a @ a.T * 1e-3)


def realtime(cfg: CellConfig, seconds: float = 60.0, config_path: str | None = None) -> dict[str, Any]:
    """The controller at the cycle period over the emulated bus, with the vision load on the other core."""
    from cell.cyclic.clock import RealClock
    from cell.cyclic.cyclelog import CycleLog
    from cell.cyclic.executive import ExecutiveSettings
    from cell.cyclic.realtime import reset_realtime, setup_realtime
    from cell.io.ethercat.soem import soem_bus_for
    from cell.io.ethercat.supervisor import BusSupervisor
    from cell.run.assemble import build_controller
    from cell.sim.ethercat.netns import MASTER_IF, EmulatedNetwork
    from cell.states.planner import ProcessPlanner

    ncpu = os.cpu_count() or 1
    control_cpu = ncpu - 1
    load_cpu = 0 if ncpu > 1 else control_cpu
    with EmulatedNetwork(config_path=config_path, cpu=control_cpu, extra_args=("--belt-moving",)):
        bus = soem_bus_for(cfg, MASTER_IF)
        affinity = os.sched_getaffinity(0)
        load = None
        planner = ProcessPlanner.started(cfg)
        supervisor = BusSupervisor(bus)
        try:
            bus.configure()
            bus.activate()
            feed = EncoderJobFeed(cfg.belt.encoder_counts_per_mm, 600.0)
            parts = build_controller(cfg, bus, feed, clock=RealClock(cfg.cycle.wake_spin_ns), planner=planner,
                                     supervisor=supervisor.start(),
                                     cycle_log=CycleLog(capacity=1 << 18, period_ns=cfg.cycle.period_ns),
                                     settings=ExecutiveSettings(period_ns=cfg.cycle.period_ns,
                                                                summary_every_cycles=0))
            feed.encoder = parts.io.encoder
            machine, executive = parts.machine, parts.executive
            load = mp.get_context("spawn").Process(target=_burn, args=(time.time() + seconds + 5.0, load_cpu),
                                                   daemon=True)
            load.start()
            warnings = setup_realtime(priority=50, cpus={control_cpu}, lock_memory=True,
                                      cpu_wake_latency_us=cfg.cycle.wake_latency_request_us)
            executive.run(round(seconds / cfg.cycle.period_s))
            s = executive.log.summary()
            return {"late_p50_us": s.late_p50_us, "late_p99_us": s.late_p99_us, "late_p999_us": s.late_p999_us,
                    "late_max_us": s.late_max_us, "overruns": s.overruns, "rt_cycles": s.cycles,
                    "rt_exec_p99_us": s.exec_p99_us, "rt_jobs": feed.announced,
                    "rt_missed": float(sum(machine.counters.missed.values())),
                    "rt_final_state": machine.state, "rt_fault": machine.fault_reason,
                    "realtime_refused": "; ".join(warnings)}
        finally:
            def stop_load() -> None:
                if load is not None and load.is_alive():
                    load.terminate()
                    load.join(5)

            for step, fn in (("bus supervisor", supervisor.stop), ("real-time settings", reset_realtime),
                             ("affinity", lambda: os.sched_setaffinity(0, affinity)), ("load", stop_load),
                             ("planner", planner.close), ("bus", bus.close)):
                t0 = time.monotonic()
                fn()
                if time.monotonic() - t0 > 1.0:  # a slow clean-up names its step (a stop once took > 20 s)
                    print(f"bench cycle: stopping the {step} took {time.monotonic() - t0:.1f} s", file=sys.stderr,
                          flush=True)


def figures(cfg: CellConfig, options: BenchOptions) -> dict[str, Any]:
    """`cell bench cycle`: :func:`update_cost` for ``options.seconds`` (at most 30 s), then :func:`realtime`
    for ``options.seconds`` where a network namespace can be made (else its figures are None and
    ``rt_skipped`` says why)."""
    from cell.sim.ethercat.netns import can_make_networks

    f: dict[str, Any] = dict(update_cost(cfg, seconds=min(options.seconds, 30.0)))
    ok, why = can_make_networks()
    if ok:
        f.update(realtime(cfg, seconds=options.seconds, config_path=options.config_path))
    else:
        f.update({"late_p50_us": None, "late_p99_us": None, "late_p999_us": None, "overruns": None,
                  "rt_skipped": why})
    return f


def format_table(f: dict[str, Any]) -> str:
    """The figures with the issue's targets beside them."""
    def mark(ok: bool) -> str:
        return "met" if ok else "NOT MET"

    lines = ["cycle benchmark", "",
             f"update cost p50 / p99 / p99.9 / max   {f['update_p50_us']:.1f} / {f['update_p99_us']:.1f} / "
             f"{f['update_p999_us']:.1f} / {f['update_max_us']:.0f} µs   (target p99 ≤ 150 µs: "
             f"{mark(f['update_p99_us'] <= 150.0)})"]
    if f.get("late_p99_us") is None:
        lines.append(f"real-time run: skipped ({f.get('rt_skipped', '')})")
    else:
        lines += [f"real-time lateness p50 / p99 / p99.9  {f['late_p50_us']:.1f} / {f['late_p99_us']:.1f} / "
                  f"{f['late_p999_us']:.1f} µs (targets p99 ≤ 100 µs: {mark(f['late_p99_us'] <= 100)}, "
                  f"p99.9 ≤ 1 ms: {mark(f['late_p999_us'] <= 1000)})",
                  f"real-time lateness max               {f['late_max_us']:.0f} µs",
                  f"missed periods                       {f['overruns']} in {f['rt_cycles']} cycles",
                  f"jobs announced / missed              {f['rt_jobs']} / {f['rt_missed']:.0f} "
                  "(no plant on the emulated bus: every grip times out)",
                  f"state at the end                     {f['rt_final_state']} {f['rt_fault']}".rstrip(),
                  f"real-time set-up refused             {f['realtime_refused'] or 'nothing'}"]
    return "\n".join(lines)

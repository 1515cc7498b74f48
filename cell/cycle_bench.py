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
import multiprocessing as mp
import os
import time
from typing import Any

import numpy as np

from cell.config.schema import CellConfig


def update_cost(cfg: CellConfig, seconds: float = 30.0) -> dict[str, float]:
    """p50/p99/max of ``update`` over a lockstep run with a device every 600 mm at the belt speed."""
    from cell.sim.lockstep import Device
    from cell.wiring import LockstepCell

    n = int(seconds * cfg.belt.speed_mm_s / 600.0) + 2
    rng = np.random.default_rng(3)
    devices = [Device(i + 1, x_mm=-200.0 - 600.0 * i, y_mm=float(rng.uniform(150.0, 650.0)),
                      angle_rad=float(rng.uniform(-3.1, 3.1)), has_battery=bool(rng.random() < 0.7))
               for i in range(n)]
    cell = LockstepCell(devices, cfg)
    cycles = round(seconds / cfg.cycle.period_s)
    times = np.zeros(cycles, dtype=np.int64)
    inner = cell.controller.update
    k = [0]

    def timed(now_ns: int) -> None:
        t0 = time.perf_counter_ns()
        inner(now_ns)
        i = k[0]
        if i < cycles:
            times[i] = time.perf_counter_ns() - t0
        k[0] = i + 1

    cell.controller.update = timed  # type: ignore[method-assign]
    cell.executive.run(cycles, freeze_gc=True)
    t = times[: min(k[0], cycles)] * 1e-3
    return {"update_p50_us": float(np.percentile(t, 50)), "update_p99_us": float(np.percentile(t, 99)),
            "update_p999_us": float(np.percentile(t, 99.9)), "update_max_us": float(t.max()),
            "lockstep_picked": float(cell.machine.counters.picked)}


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
    from cell.cyclic.executive import Executive, ExecutiveSettings
    from cell.cyclic.realtime import reset_realtime, setup_realtime
    from cell.io.jobs import FakeJobQueue, Job
    from cell.io.network import attach_cell_io
    from cell.io.soem import soem_bus_for
    from cell.io.supervisor import BusSupervisor
    from cell.sim.ethercat.netns import MASTER_IF, EmulatedNetwork
    from cell.states.controller import Controller
    from cell.states.machine import PickCycle
    from cell.states.planner import ProcessPlanner
    from cell.states.tracking import BeltTracker

    ncpu = os.cpu_count() or 1
    control_cpu = ncpu - 1
    load_cpu = 0 if ncpu > 1 else control_cpu
    with EmulatedNetwork(config_path=config_path, cpu=control_cpu, extra_args=("--belt-moving",)):
        bus = soem_bus_for(cfg, MASTER_IF)
        affinity = os.sched_getaffinity(0)
        load = None
        planner = ProcessPlanner(cfg)
        supervisor = BusSupervisor(bus)
        try:
            bus.configure()
            bus.activate()
            io = attach_cell_io(cfg, bus)
            queue = FakeJobQueue(64)
            tracker = BeltTracker(cfg.belt.encoder_counts_per_mm,
                                  max(2, round(cfg.pick.belt_velocity_window_ms * 1e-3 / cfg.cycle.period_s)))
            machine = PickCycle(cfg, queue, tracker, planner)
            controller = Controller(cfg, io, machine, tracker, supervisor=supervisor.start())
            interval_ns = int(600.0 / cfg.belt.speed_mm_s * 1e9)
            state = {"next": 0, "id": 1}
            inner_read = controller.read

            def read_with_jobs(now_ns: int) -> None:
                inner_read(now_ns)
                if state["next"] == 0:
                    state["next"] = now_ns + interval_ns
                elif now_ns >= state["next"]:
                    # A device crossing the scan line now, as the vision worker would announce it.
                    queue.push(Job(state["id"], state["id"], (0.0, 400.0), (140.0, 70.0), 0.0,
                                   io.encoder.count(), now_ns, 0))
                    state["id"] += 1
                    state["next"] += interval_ns

            controller.read = read_with_jobs  # type: ignore[method-assign]
            load = mp.get_context("spawn").Process(target=_burn, args=(time.time() + seconds + 5.0, load_cpu),
                                                   daemon=True)
            load.start()
            warnings = setup_realtime(priority=50, cpus={control_cpu}, lock_memory=True)
            executive = Executive(controller, RealClock(), ExecutiveSettings(period_ns=cfg.cycle.period_ns,
                                                                           summary_every_cycles=0))
            executive.run(round(seconds / cfg.cycle.period_s))
            s = executive.log.summary()
            return {"late_p50_us": s.late_p50_us, "late_p99_us": s.late_p99_us, "late_p999_us": s.late_p999_us,
                    "late_max_us": s.late_max_us, "overruns": s.overruns, "rt_cycles": s.cycles,
                    "rt_exec_p99_us": s.exec_p99_us, "rt_jobs": state["id"] - 1,
                    "rt_missed": float(sum(machine.counters.missed.values())),
                    "rt_final_state": machine.state, "rt_fault": machine.fault_reason,
                    "realtime_refused": "; ".join(warnings)}
        finally:
            supervisor.stop()
            reset_realtime()
            os.sched_setaffinity(0, affinity)
            if load is not None and load.is_alive():
                load.terminate()
                load.join(5)
            planner.close()
            bus.close()


def format_cycle_table(f: dict[str, Any]) -> str:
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

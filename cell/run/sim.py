"""`cell run --sim` and `cell plant sim`: the whole cell against the digital twin (a composition root; DESIGN.md §2).

In real time the simulated cell is the processes a plant would have, each running the function the command
the README gives a plant engineer runs, started as a function with typed options (:func:`_run_processes`,
:mod:`cell.run.launch`; decisions 0014, 0017):

- **plant twin** (`cell plant twin --create`): the MuJoCo robot, the belt, the X-ray twin writing lines into the
  shared-memory line ring, the suction (:class:`cell.sim.plant.SimPlant`), behind a plant link;
- **EtherCAT slaves** (`cell plant ethercat --link`, inside the network namespace): the slave emulator;
- **controller** (`cell run --iface cell-m0 --jobs NAME`, :mod:`cell.run.controller`): the SOEM master, the
  pick cycle, the status endpoint for `cell hmi`; it writes ``controller.json`` when it is stopped;
- **vision worker** (`cell vision --lines shm:… --jobs …`): lines → jobs into the job ring.

This process only starts them, watches the belt's progress, restarts a vision worker that died, stops them and
writes the report. ``--lockstep`` runs one simulated clock in this process: the controller is built by the same
:func:`cell.run.assemble.build_controller` on a :class:`~cell.cyclic.clock.LockstepClock` whose hook, before
every period, waits while the vision worker is more than :data:`VISION_LAG_LINES` lines behind the scanner and
tells the plant (inside the emulator, `cell plant sim --lockstep`) to advance one period, so a slow machine
makes the run slower, never different. Without the rights to make a network namespace the same drive models
run behind the in-process fake bus and the plant runs in this process (said in one line).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from cell.config import CellConfig
from cell.io.links.jobs import RecordingJobs
from cell.run.assemble import home_counts, vision_liveness
from cell.run.twin import (
    SimOptions,
    build_plant,
    end_travel_mm,
    make_scene,
    progress_of,
    scene_refusal,
    write_plant_report,
)

__all__ = ["home_counts", "vision_liveness"]  # their home is cell.run.assemble

VISION_LAG_LINES = 600  # lockstep: the controller waits while the worker is further behind than this
REALTIME_MIN_CPUS = 2  # `cell run --sim` on the wall clock from this many CPUs (two hold it: decision 0015)


# --- the twin's scene and plant ---------------------------------------------------------------------------


# --- the run ----------------------------------------------------------------------------------------------
@dataclass
class RunState:
    """What the monitor knows during a run."""

    stop: bool = False
    interrupted: bool = False
    vision: Any = None  # the worker's process; restarted by the monitor if it dies
    restart_vision: Any = None
    vision_restarts: int = 0
    started_wall: float = field(default_factory=time.monotonic)
    run_id: str = ""  # the run's id in the ledger: every process of the run writes under it
    ledger: str = ""  # where the ledger is (a file, or a PostgreSQL URL)
    last_print: float = 0.0
    progress: dict[str, Any] = field(default_factory=dict)


def run_sim(cfg: CellConfig, opts: SimOptions, *, log: Any = sys.stderr) -> dict[str, Any]:
    """Run the simulated cell end to end and write the report (see the module docstring); returns it."""
    from cell.io.links.jobqueue import JobConsumer
    from cell.io.links.linering import LineRingWriter
    from cell.ledger.rows import new_run_id
    from cell.ledger.store import ledger_location
    from cell.run.vision import twin_calibration
    from cell.sim.ethercat.netns import can_make_networks

    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    uid = uuid.uuid4().hex[:8]
    line_name, job_name = f"cell-lines-{uid}", f"cell-jobs-{uid}"
    pixels = cfg.detector.binned_pixels
    scene = make_scene(opts)
    state = RunState(run_id=new_run_id(cfg.ledger.cell_name), ledger=ledger_location(cfg.ledger.url, out))
    print(f"cell run --sim: ledger {state.ledger}, run {state.run_id}", file=log, flush=True)
    cal_path = out / "calibration.npz"
    ok_net, why = can_make_networks() if opts.network else (False, "asked for the fake bus")
    if ok_net and not opts.lockstep:
        result = _run_processes(cfg, opts, scene, state, log)
        result["transport"] = "soem+emulator"
        return _report(cfg, opts, scene, result, out, state)
    twin_calibration(cfg, opts.seed).save(cal_path)
    with LineRingWriter.create(line_name, pixels, cfg.vision.line_slots) as ring, \
            JobConsumer.create(job_name, cfg.vision.job_slots) as job_ring:
        state.vision = _start_vision(cfg, line_name, job_name, cal_path, out, opts, state)
        state.restart_vision = lambda: _start_vision(cfg, line_name, job_name, cal_path, out, opts, state)
        try:
            _wait_vision(state.vision, out / "vision.json", log)
            if ok_net:
                result = _run_network(cfg, opts, scene, ring, line_name, job_ring, state, log)
            else:
                print(f"cell run --sim: no network namespace ({why}): the drive models run behind the "
                      "in-process fake bus", file=log)
                result = _run_fake_bus(cfg, opts, scene, ring, job_ring, state, log)
        finally:
            _stop_process(state.vision, 20.0)
    result["transport"] = "soem+emulator" if ok_net else "fake bus"
    return _report(cfg, opts, scene, result, out, state)


def sim_command(cfg: CellConfig, opts: SimOptions, *, realtime: bool = False, log: Any = sys.stderr) -> int:
    """`cell run --sim`: :func:`run_sim`, then the report's table and where it lies. Without ``realtime`` it
    runs in lockstep where the wall clock cannot hold (fewer than :data:`REALTIME_MIN_CPUS` CPUs, or no
    emulated network: said in one line on ``log``); 2 when another run holds the network, the seed is
    reserved for the blind evaluation (decision 0019) or the touching and overlap shares are not
    shares summing to at most 1."""
    from dataclasses import replace

    from cell.run.report import format_report
    from cell.sim.ethercat.netns import NetworkInUseError, can_make_networks

    why = scene_refusal(opts, "cell run --sim")
    if why:
        print(why, file=sys.stderr)
        return 2
    if not opts.lockstep and not realtime and (os.cpu_count() or 1) < REALTIME_MIN_CPUS:
        print(f"cell run --sim: {os.cpu_count()} CPU cannot hold the controller's 1 ms cycle beside the emulator, "
              "the plant twin and the vision worker in real time: running --lockstep (--realtime insists)",
              file=log)
        opts = replace(opts, lockstep=True)
    if not opts.lockstep and not realtime:
        ok, why = can_make_networks() if opts.network else (False, "asked for the fake bus")
        if not ok:
            # the in-process fake bus puts the plant's physics into the controller's cycle: measured in
            # lockstep only (decision 0015), so that is its default
            print(f"cell run --sim: no emulated network ({why}): running --lockstep (--realtime insists)", file=log)
            opts = replace(opts, lockstep=True)
    try:
        report = run_sim(cfg, opts)
    except NetworkInUseError as exc:
        print(f"cell run --sim: {exc}", file=log)
        return 2
    print(format_report(report))
    print(f"report: {Path(opts.out) / 'report.json'}; plots: {', '.join(report.get('plots', {}).values())}")
    return 0


def _run_processes(cfg: CellConfig, opts: SimOptions, scene: Any, state: RunState, log: Any) -> dict[str, Any]:
    """Real time over the emulated network: the plant's processes and the controller, each started as the
    README tells a plant engineer (decision 0014).

    The plant twin first (``cell plant twin --create``: it makes the plant link and the line ring and writes
    the detector calibration), then the namespace and the emulator (``cell plant ethercat --link``), the
    controller (``cell run --iface cell-m0 --jobs NAME``: it makes the job ring), the vision worker
    (``cell vision --lines shm:… --jobs …``) and the belt. This process only watches: it ends the run when
    the belt has carried the last device past the robot (SIGTERM to the controller, which writes
    ``controller.json``), restarts a vision worker that died, and reads the plant's truth for the report.
    """
    from contextlib import ExitStack

    from cell.cyclic.realtime import CpuMeter, child_pids, process_cmdline
    from cell.io.links.joblink import job_from_dict
    from cell.run import launch
    from cell.run.controller import ControllerOptions, controller_process
    from cell.run.plant import EmulatorOptions, TwinOptions, emulator_process, twin_process
    from cell.sim.ethercat.netns import MASTER_IF, EmulatedNetwork

    out = Path(opts.out)
    uid = uuid.uuid4().hex[:8]
    link, line_name, job_name = f"cell-plnk-{uid}", f"cell-lines-{uid}", f"cell-jobs-{uid}"
    cal_path, sock, ctl_out = out / "calibration.npz", str(out.resolve() / "plant.sock"), out / "controller"
    ncpu = os.cpu_count() or 1
    end = end_travel_mm(cfg, scene)
    speed = opts.belt_speed_m_s * 1000.0
    max_belt_s = opts.max_belt_s or (end / speed + 30.0)

    def on_signal(*_: object) -> None:
        state.stop = state.interrupted = True

    old = signal.signal(signal.SIGINT, on_signal)
    old_term = signal.signal(signal.SIGTERM, on_signal)
    t0 = time.monotonic()
    try:
        with ExitStack() as stack:
            twin = launch.start(twin_process, cfg, TwinOptions(link=link, lines=line_name, control=sock, create=True,
                                                               calibration=str(cal_path), scene=opts),
                                log=stack.enter_context((out / "plant.log").open("wb")))
            stack.callback(_stop_process, twin)
            ctl = _wait_control(sock, twin, out / "plant.log")
            stack.callback(ctl.close)
            plant_ctl = _Commands(ctl)
            emulator_cpu = 0 if ncpu > 1 else None

            def start_emulator(prefix: Sequence[str], iface: str, control: str, log: IO[bytes]) -> Any:
                return launch.start(emulator_process, cfg, EmulatorOptions(iface=iface, control=control, link=link,
                                                                           cpu=emulator_cpu), log=log, prefix=prefix)

            net = stack.enter_context(EmulatedNetwork(start=start_emulator, ready_timeout_s=60.0))
            # the vision worker loads its models before the controller starts (it waits for the job ring the
            # controller makes): seconds of CPU on both cores must not meet the controller's first cycles
            state.vision = _start_vision(cfg, line_name, job_name, cal_path, out, opts, state)
            state.restart_vision = lambda: _start_vision(cfg, line_name, job_name, cal_path, out, opts, state)
            stack.callback(lambda: _stop_process(state.vision))
            _wait_log(state.vision, out / "vision.log", "waiting for the job ring", log)
            controller = launch.start(controller_process, cfg, ControllerOptions(
                iface=MASTER_IF, jobs=job_name, out=str(ctl_out), hmi=opts.hmi, cpu=ncpu - 1,
                auto_reset_s=1.0 if opts.auto_reset else None, ledger=state.ledger, run_id=state.run_id),
                log=stack.enter_context((out / "controller.log").open("wb")))
            stack.callback(Path("/dev/shm", job_name).unlink, missing_ok=True)  # its ring, if it was killed
            stack.callback(_stop_process, controller)
            deadline = time.monotonic() + 60.0
            while not Path("/dev/shm", job_name).exists():
                if controller.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"the controller did not start: {(out / 'controller.log').read_text()[-2000:]}")
                time.sleep(0.1)
            _wait_vision(state.vision, out / "vision.json", log)
            plant_ctl.send(cmd="belt_speed", speed_mm_s=speed)
            cpu = CpuMeter()  # where the CPU goes while the belt runs, per process
            pids = {"controller": controller.pid, "emulator": net.process.pid if net.process else None,
                    "plant twin": twin.pid, "vision worker": state.vision.pid, "orchestrator": os.getpid()}
            planners = [pid for pid in child_pids(controller.pid) if "resource_tracker" not in process_cmdline(pid)]
            pids.update({f"planner{'' if k == 0 else k}": pid for k, pid in enumerate(planners)})
            cpu.start(time.monotonic(), {k: v for k, v in pids.items() if v is not None})
            while not state.stop:
                time.sleep(0.25)
                if controller.poll() is not None:
                    print(f"\nthe controller exited with {controller.returncode}; ending the run", file=log)
                    break
                if state.vision.poll() is not None:
                    state.vision_restarts += 1
                    print(f"\nthe vision worker exited with {state.vision.returncode}; restarting it "
                          f"(restart {state.vision_restarts})", file=log, flush=True)
                    state.vision = state.restart_vision()
                    cpu.add(f"vision worker {state.vision_restarts + 1}", state.vision.pid)
                try:
                    p = plant_ctl.send(cmd="progress")
                except (OSError, RuntimeError) as exc:
                    print(f"\nprogress query failed: {exc}", file=log)
                    continue
                state.progress = p
                if float(p["travel_mm"]) >= end or p["time_s"] >= max_belt_s:
                    break
                if opts.progress and time.monotonic() - state.last_print >= 10.0:
                    state.last_print = time.monotonic()
                    print(f"belt {p['time_s']:6.1f} s  {float(p['travel_mm']) / 1000.0:6.2f} m  "
                          f"outcomes {p['outcomes']}", file=log, flush=True)
            cpu.stop(time.monotonic())
            _stop_process(controller)
            report_path = out / "plant.json"
            plant_ctl.send(cmd="report", path=str(report_path.resolve()))
            plant = json.loads(report_path.read_text())
    finally:
        signal.signal(signal.SIGINT, old)
        signal.signal(signal.SIGTERM, old_term)
    try:
        r = json.loads((ctl_out / "controller.json").read_text())
    except (OSError, ValueError):
        # the controller died without its summary (killed): the ledger holds every job end it committed
        print(f"\nthe controller left no {ctl_out / 'controller.json'}: the report comes from the ledger alone",
              file=log, flush=True)
        r = _controller_lost(controller.returncode)
    return {"cycles": r["cycles"], "wall_s": time.monotonic() - t0, "vision_waits": 0,
            "interrupted": state.interrupted, "vision_restarts": state.vision_restarts, "resets": r["resets"],
            "operator_gave_up": r.get("operator_gave_up", ""), "watchdog_trips": r["watchdog_trips"],
            "ledger": r["ledger"], "counters": r["counters"],
            "final_state": r["final_state"], "fault": r["fault"], "cycle": r["cycle"], "plant": plant,
            "time": r.get("time", []),
            "jobs": [job_from_dict(j) for j in r["jobs"]], "overflows": r["overflows"], "cpu": cpu.shares()}


def _controller_lost(returncode: int | None) -> dict[str, Any]:
    """What stands in for ``controller.json`` when the controller process died without writing it."""
    why = f"the controller process died (exit status {returncode})"
    return {"cycles": 0, "resets": [], "watchdog_trips": 0, "ledger": [], "counters": {}, "final_state": "lost",
            "fault": why, "jobs": [], "overflows": 0,
            "cycle": {"late_p50_us": None, "late_p99_us": None, "late_p999_us": None, "late_max_us": None,
                      "exec_p99_us": None, "overruns": 0, "cycles": 0, "clock": "wall"}}


def _start_vision(cfg: CellConfig, line_name: str, job_name: str, cal: Path, out: Path,
                  opts: SimOptions, state: RunState) -> subprocess.Popen[bytes]:
    """`cell vision --lines shm:… --jobs …` in a process of its own (:mod:`cell.run.launch`)."""
    from cell.run import launch
    from cell.run.vision import VisionOptions, vision_process

    vision = VisionOptions(lines=f"shm:{line_name}", jobs=job_name, calibration=str(cal),
                           stats=str(out / "vision.json"), samples=str(out / "windows"), backend=opts.backend,
                           ledger=state.ledger, run_id=state.run_id)
    with (out / "vision.log").open("ab") as logf:  # the child keeps its own descriptor; a restart appends
        return launch.start(vision_process, cfg, vision, log=logf)


def _wait_log(proc: subprocess.Popen[bytes], path: Path, text: str, log: Any, timeout_s: float = 180.0) -> None:
    """Until ``proc`` has written ``text`` to its log ``path`` (RuntimeError if it exits or takes too long)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if text in path.read_text(errors="replace"):
                return
        except OSError:
            pass
        if proc.poll() is not None:
            raise RuntimeError(f"the process logging to {path} exited with {proc.returncode}")
        if time.monotonic() > deadline:
            raise RuntimeError(f"no {text!r} in {path} within {timeout_s:.0f} s")
        time.sleep(0.1)


def _wait_vision(proc: subprocess.Popen[bytes], stats: Path, log: Any, timeout_s: float = 180.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not stats.exists():
        if proc.poll() is not None:
            raise RuntimeError(f"the vision worker exited with {proc.returncode}; see {stats.parent / 'vision.log'}")
        if time.monotonic() > deadline:
            raise RuntimeError("the vision worker did not start")
        time.sleep(0.1)


def _run_network(cfg: CellConfig, opts: SimOptions, scene: Any, ring: Any, line_name: str, job_ring: Any,
                 state: RunState, log: Any) -> dict[str, Any]:
    """Lockstep over the emulated cable: SOEM in this process, the plant inside the emulator (`cell plant sim
    --lockstep`), ticked one period by the lockstep clock's hook before each cycle (real time:
    :func:`_run_processes`)."""
    from contextlib import ExitStack

    from cell.io.ethercat.soem import soem_bus_for
    from cell.run import launch
    from cell.run.plant import PlantSimOptions, plant_sim_process
    from cell.sim.ethercat.netns import MASTER_IF, EmulatedNetwork

    ncpu = os.cpu_count() or 1
    out = Path(opts.out)
    plant_cpu = 0 if ncpu > 1 else None

    def start_plant(prefix: Sequence[str], iface: str, control: str, log: IO[bytes]) -> Any:
        return launch.start(plant_sim_process, cfg, PlantSimOptions(iface=iface, control=control, lines=line_name,
                                                                    cpu=plant_cpu, scene=opts), log=log, prefix=prefix)

    with ExitStack() as stack:
        net = stack.enter_context(EmulatedNetwork(start=start_plant, ready_timeout_s=120.0))
        bus = soem_bus_for(cfg, MASTER_IF)
        bus.configure()
        bus.activate()
        stack.callback(bus.close)
        bus.receive_timeout_us = 500_000  # the simulated clock stands still while the plant computes
        speed = opts.belt_speed_m_s * 1000.0

        def set_speed(v: float) -> None:
            net.send(cmd="belt_speed", speed_mm_s=v)

        jobs = RecordingJobs(job_ring)
        alive = vision_liveness(cfg, job_ring, lambda: state.vision_restarts)
        net.send(cmd="lockstep", on=True)
        set_speed(speed)

        def advance() -> None:
            net.send(cmd="tick", n=1)

        def progress() -> dict[str, Any]:
            reply: dict[str, Any] = net.send(cmd="progress")
            return reply

        stats = _drive(cfg, opts, scene, bus, jobs, ring, state, advance, progress, set_speed, alive, log)
        report_path = out / "plant.json"
        net.send(cmd="report", path=str(report_path.resolve()))
        plant = json.loads(report_path.read_text())
    return {**stats, "plant": plant, "jobs": jobs.jobs, "overflows": jobs.overflows}


class _Commands:
    """A control-socket client with one lock (the run monitor and the cycle's callbacks share it)."""

    def __init__(self, ctl: Any) -> None:
        self._ctl = ctl
        self._lock = threading.Lock()

    def send(self, **msg: Any) -> dict[str, Any]:
        with self._lock:
            reply: dict[str, Any] = self._ctl.send(**msg)
            return reply


def _wait_control(path: str, proc: subprocess.Popen[bytes], logfile: Path, timeout_s: float = 120.0) -> Any:
    from cell.sim.ethercat.netns import EmulatorControl

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the plant twin exited with {proc.returncode}: {logfile.read_text()[-2000:]}")
        if os.path.exists(path):
            ctl = EmulatorControl(path, timeout_s=10.0)
            try:
                ctl.send(cmd="progress")
                return ctl
            except (OSError, RuntimeError):
                ctl.close()
        time.sleep(0.1)
    raise RuntimeError("the plant twin did not come up")


def _stop_process(proc: subprocess.Popen[bytes], timeout_s: float = 10.0) -> None:
    """SIGTERM, then SIGKILL after ``timeout_s``; ``proc`` is gone on return, also when a stop signal
    (:mod:`cell.run.shutdown`) interrupts the wait."""
    if proc.poll() is not None:
        return
    try:
        proc.terminate()
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)
    except BaseException:
        proc.kill()
        proc.wait(5)
        raise


def _run_fake_bus(cfg: CellConfig, opts: SimOptions, scene: Any, ring: Any, job_ring: Any, state: RunState,
                  log: Any) -> dict[str, Any]:
    from cell.io.ethercat.fake.chain import build_fake_bus

    bus = build_fake_bus(cfg, home_counts(cfg))
    bus.configure()
    bus.activate()
    plant = build_plant(cfg, bus.models, opts, ring.write)
    bus.after_step.append(lambda dt: plant.step(dt, round(plant.time_s * 1e9 + dt * 1e9)))
    jobs = RecordingJobs(job_ring)
    alive = vision_liveness(cfg, job_ring, lambda: state.vision_restarts)
    try:
        plant.set_belt_speed(opts.belt_speed_m_s * 1000.0)
        stats = _drive(cfg, opts, scene, bus, jobs, ring, state, None, lambda: progress_of(plant),
                       plant.set_belt_speed, alive, log)
        report_path = Path(opts.out) / "plant.json"
        write_plant_report(plant, report_path)
    finally:
        bus.close()
    return {**stats, "plant": json.loads(report_path.read_text()), "jobs": jobs.jobs, "overflows": jobs.overflows}


def _drive(cfg: CellConfig, opts: SimOptions, scene: Any, bus: Any, jobs: RecordingJobs, ring: Any, state: RunState,
           advance: Any, progress: Any, belt_speed: Any, vision: Any, log: Any) -> dict[str, Any]:
    """Build the controller on ``bus`` and run it until the belt has carried the last device past the robot
    (or Ctrl-C).

    Lockstep: a :class:`~cell.cyclic.clock.LockstepClock` whose hook, before each period, waits while the
    vision worker lags more than :data:`VISION_LAG_LINES` lines, ``advance``s the plant one period (where
    the plant is ticked from here) and every 1000 cycles checks the run's progress. Real time: the wall
    clock, and a monitor thread makes the same checks every 0.25 s; a simulated operator (a command source
    beside the HMI's) resets a fault after 1 s.
    """
    from cell.cyclic.clock import LockstepClock, RealClock
    from cell.cyclic.cyclelog import CycleLog
    from cell.cyclic.executive import ExecutiveSettings
    from cell.io.commands import SimulatedOperator
    from cell.io.ethercat.supervisor import BusSupervisor
    from cell.run.assemble import build_controller, controller_ledger, start_endpoint
    from cell.states.planner import InlinePlanner, ProcessPlanner

    end = end_travel_mm(cfg, scene)
    speed = opts.belt_speed_m_s * 1000.0
    max_belt_s = opts.max_belt_s or (end / speed + 30.0)
    clock = LockstepClock(0) if opts.lockstep else RealClock(cfg.cycle.wake_spin_ns)
    ncpu = os.cpu_count() or 1
    rt = {} if opts.lockstep else {"realtime_priority": 50, "cpus": frozenset({ncpu - 1}), "lock_memory": True,
                                   "cpu_wake_latency_us": cfg.cycle.wake_latency_request_us}
    settings = ExecutiveSettings(period_ns=cfg.cycle.period_ns, summary_every_cycles=0, **rt)  # type: ignore[arg-type]
    operator = SimulatedOperator() if not opts.lockstep and opts.auto_reset else None
    endpoint = start_endpoint(cfg, sys.stderr) if opts.hmi else None
    planner = InlinePlanner(cfg) if opts.lockstep else ProcessPlanner.started(cfg)
    # lockstep: recovery after a reset runs at once, in the cycle, while the simulated clock stands still;
    # real time: the supervisor's own thread, off the beat
    supervisor = BusSupervisor(bus) if opts.lockstep else BusSupervisor(bus).start()
    ledger = None
    try:
        parts = build_controller(cfg, bus, jobs, clock=clock, commands=[operator] if operator else (),
                                 endpoint=endpoint, cycle_log=CycleLog(capacity=1 << 19, period_ns=cfg.cycle.period_ns),
                                 planner=planner, settings=settings, belt_speed=belt_speed, vision=vision,
                                 supervisor=supervisor)
        ledger = controller_ledger(cfg, parts, state.ledger, state.run_id, clock_origin_ns=clock.now_ns(),
                                   clock="simulated (lockstep)" if opts.lockstep else "wall")
        return _drive_parts(cfg, opts, parts, clock, operator, ring, state, advance, progress, end, max_belt_s, log)
    finally:
        if ledger is not None:
            ledger.close()
        supervisor.stop()
        planner.close()
        if endpoint is not None:
            endpoint.stop()


def _drive_parts(cfg: CellConfig, opts: SimOptions, parts: Any, clock: Any, operator: Any, ring: Any,
                 state: RunState, advance: Any, progress: Any, end: float, max_belt_s: float,
                 log: Any) -> dict[str, Any]:
    from cell.run.assemble import line_outcome

    machines, executive, cycle_log = parts.machines, parts.executive, parts.cycle_log
    controller = parts.controller
    tick = {"travel": 0.0, "waits": 0}
    check_every = 1000

    def on_sigint(*_: object) -> None:
        if state.interrupted:
            print("\nstill finishing the report…", file=log, flush=True)
            return
        state.stop = True
        state.interrupted = True
        executive.stop()

    old = signal.signal(signal.SIGINT, on_sigint)
    old_term = signal.signal(signal.SIGTERM, on_sigint)

    def vision_alive() -> None:
        if state.vision is not None and state.vision.poll() is not None and not state.stop:
            # the worker died: start another; it resumes where the dead one stopped (decision 0010)
            state.vision_restarts += 1
            print(f"\nthe vision worker exited with {state.vision.returncode}; restarting it "
                  f"(restart {state.vision_restarts})", file=log, flush=True)
            state.vision = state.restart_vision()

    def wait_for_vision() -> None:
        n = 0
        while ring.head - ring.read_count > VISION_LAG_LINES and not state.stop:
            tick["waits"] += 1
            n += 1
            if n % 2000 == 0:
                vision_alive()
            time.sleep(0.0005)

    def check() -> None:
        vision_alive()
        p = progress()
        state.progress = p
        tick["travel"] = float(p["travel_mm"])
        if tick["travel"] >= end or p["time_s"] >= max_belt_s:
            state.stop = True
            executive.stop()
        tty = bool(getattr(log, "isatty", lambda: False)())
        if opts.progress and time.monotonic() - state.last_print >= (1.0 if tty else 10.0):
            state.last_print = time.monotonic()
            o = p["outcomes"]
            picked = sum(m.counters.picked for m in machines)
            missed = sum(sum(m.counters.missed.values()) for m in machines)
            fault = "; ".join(m.fault_reason for m in machines if m.fault_reason)
            print(f"{chr(13) if tty else ''}belt {p['time_s']:6.1f} s  {tick['travel'] / 1000.0:6.2f} m  seen "
                  f"{o.get('on belt', 0) + o.get('in bin', 0) + o.get('passed', 0) + o.get('held', 0):3d}  jobs "
                  f"{machines[0].counters.jobs_seen:3d}  picked {picked:3d}  missed {missed:2d}  "
                  f"state {controller.state:<8s}{' ' + fault if fault else ''}",
                  end="" if tty else "\n", file=log, flush=True)

    def lockstep_hook(_deadline_ns: int) -> None:
        # before each period of the simulated clock: the vision worker keeps up, the plant moves one period
        try:
            wait_for_vision()
            if advance is not None:
                advance()
            if executive.stats.cycles % check_every == check_every - 1:
                check()
        except (OSError, RuntimeError) as exc:  # the plant is gone: end the run, keep what is known
            print(f"\nthe plant does not answer ({exc}); ending the run", file=log)
            state.stop = True
            executive.stop()

    monitor = None
    if opts.lockstep:
        clock.add_hook(lockstep_hook)
    else:
        def watch() -> None:
            while not state.stop:
                time.sleep(0.25)
                try:
                    check()
                except Exception as exc:
                    print(f"\nprogress query failed: {exc}", file=log)
        monitor = threading.Thread(target=watch, name="run-monitor", daemon=True)
        monitor.start()
    t0 = time.monotonic()
    try:
        stats = executive.run(None, freeze_gc=not opts.lockstep)
    finally:
        state.stop = True
        if not opts.lockstep:
            from cell.cyclic.realtime import reset_realtime

            reset_realtime()
        if monitor is not None:
            monitor.join(2.0)
    if opts.progress:
        print(file=log)
    outcome = line_outcome(machines)
    if outcome["fault"]:
        print(f"the controller ended in {outcome['final_state']}: {outcome['fault']}", file=log)
    wall = time.monotonic() - t0
    s = cycle_log.summary() if cycle_log.count else None
    signal.signal(signal.SIGINT, old)
    signal.signal(signal.SIGTERM, old_term)
    cycles = int(stats.cycles)
    return {"cycles": cycles, "wall_s": wall, "vision_waits": tick["waits"], "interrupted": state.interrupted,
            "vision_restarts": state.vision_restarts, "resets": list(operator.resets) if operator else [],
            "operator_gave_up": operator.gave_up if operator else "", "watchdog_trips": int(stats.watchdog_trips),
            **outcome,
            "cycle": {"late_p50_us": s.late_p50_us if s else None, "late_p99_us": s.late_p99_us if s else None,
                      "late_p999_us": s.late_p999_us if s else None, "late_max_us": s.late_max_us if s else None,
                      "exec_p99_us": s.exec_p99_us if s else None, "overruns": int(stats.skipped_periods),
                      "cycles": cycles, "clock": "simulated (lockstep)" if opts.lockstep else "wall"}}


def _report(cfg: CellConfig, opts: SimOptions, scene: Any, result: dict[str, Any], out: Path,
            state: RunState) -> dict[str, Any]:
    from cell.run.report import build_report, write_plots

    report = build_report(cfg, opts, result, out, ledger=state.ledger, run_id=state.run_id)
    (out / "report.json").write_text(json.dumps(report, indent=1, default=float))
    try:
        report["plots"] = write_plots(cfg, result, out)
        (out / "report.json").write_text(json.dumps(report, indent=1, default=float))
    except Exception as exc:
        report["plots_error"] = f"{type(exc).__name__}: {exc}"
        (out / "report.json").write_text(json.dumps(report, indent=1, default=float))
    return report

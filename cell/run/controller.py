"""`cell run --iface IF`: the controller process of a plant, on the wall clock.

It checks the interface and the rights to open it, makes its job source — the shared-memory job ring
(``--jobs NAME``: this process creates the ring and removes it at the end; the vision worker on the same
host attaches to it, so start the controller first) or the WebSocket job link to a vision PC
(``--link ws://HOST:PORT``, token from the environment variable ``[vision].link_token_env`` names) —
brings up the EtherCAT network (refused, naming each mismatch, unless it matches ``[ethercat].chain``),
builds the controller with :func:`cell.run.assemble.build_controller` and runs it: homing, then the pick
cycle, with real-time set-up (SCHED_FIFO, one CPU, locked memory; a warning for each refusal), the
status endpoint for `cell hmi` and the executive's cycle summaries in the log. A fault waits for the
operator's reset at the HMI; for unattended runs (tests, the simulated cell) ``--auto-reset S`` adds a
:class:`~cell.io.commands.SimulatedOperator` command source that resets a fault after S seconds.
SIGINT or SIGTERM ends the loop; the drives are then quick-stopped over a few more exchanges, the bus
closed, and ``--out`` receives ``controller.json`` (ledger, counters, jobs, cycle statistics) and
``cycles.npz`` (`cell cycles show`).

Nothing here imports :mod:`cell.sim` (``tests/test_layering.py`` proves it): a plant runs this module as
it is, and so does the simulated cell in real time, against the emulated network and the plant twin.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cell.config.schema import CellConfig
from cell.cyclic.clock import RealClock
from cell.cyclic.cyclelog import CycleLog
from cell.cyclic.executive import ExecutiveSettings
from cell.cyclic.realtime import reset_realtime
from cell.io.commands import SimulatedOperator
from cell.io.ethercat.bus import BusError, LayoutError
from cell.io.ethercat.soem import soem_bus_for
from cell.io.ethercat.supervisor import BusSupervisor
from cell.io.links.joblink import JobLinkClient, job_to_dict
from cell.io.links.jobqueue import JobConsumer
from cell.io.links.jobs import RecordingJobs
from cell.ledger.rows import new_run_id
from cell.ledger.store import LedgerError, ledger_location
from cell.run.assemble import (
    ControllerParts,
    build_controller,
    controller_ledger,
    flat_age_h,
    line_outcome,
    start_endpoint,
    vision_liveness,
)
from cell.states.planner import PlannerStartError, ProcessPlanner

log = logging.getLogger("cell.run")

CAP_NET_RAW = 13
STOP_EXCHANGES = 200  # at most this many periods of quick stop before the bus is closed


class StartError(Exception):
    """The controller cannot start; the message is one line for the operator (`cell run` exits 2)."""


@dataclass(frozen=True)
class ControllerOptions:
    """What `cell run --iface` runs."""

    iface: str
    jobs: str | None = None  # the shared-memory job ring to create
    link: str | None = None  # ws://HOST:PORT of a vision PC's job link
    out: str = "runs/cell"
    hmi: bool = True
    max_s: float | None = None  # stop after this long on the wall clock (None: until SIGINT/SIGTERM)
    realtime_priority: int = 50
    cpu: int | None = None  # the loop's CPU (None: the last one)
    summary_every_cycles: int = 10_000
    auto_reset_s: float | None = None  # unattended runs: a simulated operator resets a fault after this long
    ledger: str | None = None  # the ledger's path or URL (None: [ledger] url, else ledger.sqlite in ``out``)
    run_id: str | None = None  # this run's id in the ledger (None: a new one)


def raw_socket_problem() -> str | None:
    """Why this process may not open a raw socket (no CAP_NET_RAW in its effective set: not root, or a root
    whose capabilities were dropped, as in a container), or None if it may. Where /proc cannot tell, root may."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("CapEff:"):
                if int(line.split()[1], 16) >> CAP_NET_RAW & 1:
                    return None
                return "no rights to raw sockets: run as root or give the interpreter CAP_NET_RAW"
    except (OSError, ValueError, IndexError):
        pass
    if os.geteuid() == 0:
        return None
    return "no rights to raw sockets: run as root or give the interpreter CAP_NET_RAW"


def preflight(opts: ControllerOptions) -> list[str]:
    """Every reason the controller cannot start on ``opts`` before it touches the network."""
    problems = []
    if (opts.jobs is None) == (opts.link is None):
        problems.append("give the job source: --jobs NAME (shared memory) or --link ws://HOST:PORT")
    if opts.link is not None and not opts.link.startswith(("ws://", "wss://")):
        problems.append(f"--link {opts.link}: not a ws:// or wss:// address")
    if not Path("/sys/class/net", opts.iface).exists():
        problems.append(f"no network interface {opts.iface!r}")
    raw = raw_socket_problem()
    if raw:
        problems.append(raw)
    return problems


def _job_source(cfg: CellConfig, opts: ControllerOptions) -> tuple[Any, Any, Any]:
    """(job source, its closer, the vision liveness function)."""
    if opts.jobs is not None:
        try:
            ring = JobConsumer.create(opts.jobs, cfg.vision.job_slots)
        except FileExistsError:
            raise StartError(f"job ring {opts.jobs!r} exists already (another controller, or a leftover: "
                             f"remove /dev/shm/{opts.jobs})") from None
        return ring, ring.close, vision_liveness(cfg, ring)
    assert opts.link is not None
    token = os.environ.get(cfg.vision.link_token_env)
    if not token:
        raise StartError(f"the job link needs its token in ${cfg.vision.link_token_env}")
    client = JobLinkClient(opts.link, token)
    client.start()
    return client, client.stop, lambda: {"alive": client.connected, "silent_s": None, "restarts": 0,
                                         "flat_age_h": flat_age_h(client.flat_taken_s, time.time()),
                                         "lines_lost": client.lines_lost}


def _bring_up(cfg: CellConfig, iface: str) -> Any:
    bus = soem_bus_for(cfg, iface)
    try:
        bus.configure()
        bus.activate()
    except LayoutError as exc:
        bus.close()
        raise StartError(f"the EtherCAT network on {iface} does not match [ethercat].chain: "
                         + "; ".join(str(m) for m in exc.mismatches)) from None
    except BusError as exc:
        bus.close()
        raise StartError(f"EtherCAT bring-up on {iface} failed: {' '.join(str(exc).split())}") from None
    return bus


def _stop_drives(parts: ControllerParts, period_s: float) -> None:
    """Quick-stop every drive and keep exchanging until none is enabled (at most :data:`STOP_EXCHANGES`)."""
    io = parts.io
    io.quick_stop_all()
    for _ in range(STOP_EXCHANGES):
        io.write()
        io.bus.exchange()
        io.read()
        if not any(d.enabled for d in io.drives):
            break
        time.sleep(period_s)


def run_controller(cfg: CellConfig, opts: ControllerOptions, *, out_log: Any = sys.stderr) -> dict[str, Any]:
    """Run the controller (see the module docstring) until SIGINT, SIGTERM or ``opts.max_s``; returns what
    it wrote to ``controller.json``. Raises :class:`StartError` (one line) when it cannot start."""
    problems = preflight(opts)
    if problems:
        raise StartError("; ".join(problems))
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs_inner, close_jobs, vision = _job_source(cfg, opts)
    stack: list[Any] = [close_jobs]
    try:
        bus = _bring_up(cfg, opts.iface)
        stack.append(bus.close)
        print(f"cell run: {len(bus.slaves)} slaves on {opts.iface} in OP; jobs from "
              f"{'shared memory ' + str(opts.jobs) if opts.jobs else opts.link}", file=out_log, flush=True)
        return _run(cfg, opts, bus, jobs_inner, vision, out, out_log, stack)
    finally:
        for close in reversed(stack):
            try:
                close()
            except Exception as exc:  # closing must go on: each part is released even if one fails
                print(f"cell run: closing {close} failed: {exc}", file=out_log)


def controller_process(cfg: CellConfig, opts: ControllerOptions) -> int:
    """`cell run --iface`: :func:`run_controller` with the process's logging set up (INFO, one line per
    record); 0 when it stopped, 2 when it could not start (the reason said on stderr)."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    logging.getLogger("transitions").setLevel(logging.WARNING)  # one line per callback otherwise
    try:
        run_controller(cfg, opts)
    except StartError as exc:
        print(f"cell run: {exc}", file=sys.stderr)
        return 2
    return 0


def _run(cfg: CellConfig, opts: ControllerOptions, bus: Any, jobs_inner: Any, vision: Any, out: Path,
         out_log: Any, stack: list[Any]) -> dict[str, Any]:
    ncpu = os.cpu_count() or 1
    cpu = opts.cpu if opts.cpu is not None else ncpu - 1
    settings = ExecutiveSettings(period_ns=cfg.cycle.period_ns, summary_every_cycles=opts.summary_every_cycles,
                                 realtime_priority=opts.realtime_priority, cpus=frozenset({cpu}), lock_memory=True,
                                 helper_priority=max(1, opts.realtime_priority - 5),
                                 cpu_wake_latency_us=cfg.cycle.wake_latency_request_us)
    # the status endpoint's thread must hand the interpreter back to the cycle within 0.2 ms, not 5 ms
    sys.setswitchinterval(0.0002)
    endpoint = start_endpoint(cfg, out_log) if opts.hmi else None
    if endpoint is not None:
        stack.append(endpoint.stop)
    try:
        planner = ProcessPlanner.started(cfg)
    except PlannerStartError as exc:
        raise StartError(str(exc)) from None
    stack.append(planner.close)
    for warning in planner.warnings:
        print(f"cell run: planner: {warning}; plans may come late on a loaded host", file=out_log, flush=True)
    supervisor = BusSupervisor(bus).start()  # owns the bus's recovery, off the beat
    stack.append(supervisor.stop)  # before the bus closes (the stack unwinds in reverse)
    jobs = RecordingJobs(jobs_inner)
    cycle_log = CycleLog(capacity=1 << 20, period_ns=cfg.cycle.period_ns)
    operator = None if opts.auto_reset_s is None else SimulatedOperator(round(opts.auto_reset_s * 1e9))
    parts = build_controller(cfg, bus, jobs, clock=RealClock(cfg.cycle.wake_spin_ns), endpoint=endpoint,
                             cycle_log=cycle_log,
                             planner=planner, settings=settings, vision=vision,
                             commands=[operator] if operator is not None else (), supervisor=supervisor)
    executive = parts.executive
    run_id = opts.run_id or new_run_id(cfg.ledger.cell_name)
    where = ledger_location(opts.ledger or cfg.ledger.url, out)
    try:
        ledger = controller_ledger(cfg, parts, where, run_id, clock="wall", clock_origin_ns=time.monotonic_ns(),
                                   settings={"iface": opts.iface, "jobs": opts.jobs or opts.link})
    except LedgerError as exc:
        raise StartError(str(exc)) from None
    stack.append(ledger.close)  # after the drives stop (the stack unwinds in reverse): every job end is in
    print(f"cell run: ledger {ledger.where}, run {run_id}", file=out_log, flush=True)
    interrupted = {"signal": ""}

    def on_signal(signum: int, _frame: object) -> None:
        interrupted["signal"] = signal.Signals(signum).name
        executive.stop()

    old_int = signal.signal(signal.SIGINT, on_signal)
    old_term = signal.signal(signal.SIGTERM, on_signal)
    cycles = None if opts.max_s is None else round(opts.max_s / cfg.cycle.period_s)
    t0 = time.monotonic()
    try:
        stats = executive.run(cycles)
    finally:
        reset_realtime()
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)
        _stop_drives(parts, cfg.cycle.period_s)
    wall = time.monotonic() - t0
    line = line_outcome(parts.machines)
    counters = line["counters"]
    s = cycle_log.summary() if cycle_log.count else None
    result = {
        "iface": opts.iface, "jobs_from": opts.jobs or opts.link, "wall_s": wall, "run_id": run_id,
        "ledger_at": ledger.where,
        "stopped_by": interrupted["signal"] or ("max_s" if cycles is not None else ""),
        "cycles": int(stats.cycles), "watchdog_trips": int(stats.watchdog_trips),
        **line,
        "jobs": [job_to_dict(j) for j in jobs.jobs], "overflows": jobs.overflows,
        "resets": list(operator.resets) if operator is not None else [],
        "operator_gave_up": operator.gave_up if operator is not None else "",
        "cycle": {"late_p50_us": s.late_p50_us if s else None, "late_p99_us": s.late_p99_us if s else None,
                  "late_p999_us": s.late_p999_us if s else None, "late_max_us": s.late_max_us if s else None,
                  "exec_p99_us": s.exec_p99_us if s else None, "overruns": int(stats.skipped_periods),
                  "cycles": int(stats.cycles), "clock": "wall"},
    }
    cycle_log.save(out / "cycles.npz")
    (out / "controller.json").write_text(json.dumps(result, indent=1, default=float))
    print(f"cell run: {counters['picked']} picked, {sum(counters['missed'].values())} missed of "
          f"{counters['jobs_seen']} jobs in {wall:.1f} s; ended {line['final_state']}"
          f"{' (' + line['fault'] + ')' if line['fault'] else ''}; {out / 'controller.json'}", file=out_log,
          flush=True)
    return result

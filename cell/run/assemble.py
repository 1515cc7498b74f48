"""The one function that builds the controller, and what every process that runs one needs beside it.

:func:`build_controller` turns the configuration and the backends — a configured bus, a job source, a
clock, operator command sources, a cycle log and a status endpoint — into the cycle task and the
executive that runs it. `cell run` (a plant), `cell run --sim` (lockstep), the lockstep rig of the tests
(:class:`cell.run.lockstep.LockstepCell`) and the benchmarks all call it; what differs between them is only the
backends they hand in, never code that replaces a part's methods.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cell.config.line import line_problems
from cell.config.schema import CellConfig
from cell.cyclic.clock import Clock
from cell.cyclic.cyclelog import CycleLog, recent_stats
from cell.cyclic.executive import Executive, ExecutiveSettings
from cell.io.cell_io import CellIo, attach_cell_io
from cell.io.commands import CommandSource
from cell.io.ethercat.bus import Bus
from cell.io.ethercat.cia402 import PositionScaling
from cell.io.ethercat.supervisor import BusSupervisor
from cell.io.links.endpoint import StatusEndpoint
from cell.io.links.jobs import JobSource
from cell.ledger.rows import alarm_row, command_row, job_end_row, process_row
from cell.ledger.writer import Follower, LedgerWriter
from cell.motion import BeltTracker
from cell.motion.kinematics import DeltaGeometry, inverse_kinematics_checked
from cell.states.controller import Controller
from cell.states.line import Handoff, line_state
from cell.states.machine import PickCycle
from cell.states.planner import InlinePlanner, Planner

HOME_LIFT_MM = 10.0  # the robot starts this far above its home point


@dataclass(frozen=True)
class ControllerParts:
    """What :func:`build_controller` made; the caller runs ``executive`` and closes ``planner`` at the end."""

    io: CellIo
    tracker: BeltTracker
    planner: Planner
    machine: PickCycle  # the first robot's (a one-robot cell's); every robot's: ``machines``
    controller: Controller
    cycle_log: CycleLog
    executive: Executive
    machines: tuple[PickCycle, ...] = ()

    def __post_init__(self) -> None:
        if not self.machines:
            object.__setattr__(self, "machines", (self.machine,))


def home_counts(cfg: CellConfig) -> list[int]:
    """Drive positions (counts, with each drive's zero offset) that put every robot's platform 10 mm above its
    home: where the robots start, in the emulator, the fake bus and the plant twin alike. Three per robot, in
    chain order (each robot's home is the same point of its own frame)."""
    geom = DeltaGeometry.from_config(cfg.robot.geometry)
    theta = inverse_kinematics_checked(geom, np.asarray(cfg.layout.home_robot_mm) + np.array([0.0, 0.0, HOME_LIFT_MM]))
    one = [sc.to_counts(t) for sc, t in zip(PositionScaling.for_arms(cfg.robot.drive), theta, strict=True)]
    return one * cfg.robot_count


def build_controller(cfg: CellConfig, bus: Bus, jobs: JobSource, *, clock: Clock,
                     commands: Sequence[CommandSource] = (), endpoint: StatusEndpoint | None = None,
                     cycle_log: CycleLog | None = None, planner: Planner | None = None,
                     settings: ExecutiveSettings | None = None, belt_speed: Callable[[float], None] | None = None,
                     vision: Callable[[], dict[str, Any]] | None = None,
                     supervisor: BusSupervisor | None = None) -> ControllerParts:
    """The controller of the cell on ``bus`` (configured already: SAFE-OP or OP), taking jobs from ``jobs``.

    The drive handles read their scaling from the bus; the planner defaults to the inline one (lockstep;
    pass a :class:`~cell.states.planner.ProcessPlanner` in real time); the executive runs on ``clock`` with
    ``settings`` (default: the configured period, no periodic summary) and records into ``cycle_log``
    (default: 2¹⁶ cycles). The endpoint, when given, gets the status snapshot and is polled for commands
    before the other ``commands``. Every reset of a fault re-arms the executive's watchdog. ``belt_speed``
    is the belt's speed command where one exists (simulation), ``vision`` the vision worker's liveness.
    ``supervisor`` owns the bus's recovery (start it for a real-time run; without one, recovery after a reset
    runs inline in the cycle that asks for it, deterministic for lockstep runs and tests).
    """
    problems = line_problems(cfg, chain=False)  # the chain: attach_cell_io checks the bus's slaves themselves
    if problems:
        raise ValueError("the line's layout cannot run: " + "; ".join(f"{k}: {m}" for k, m in problems))
    io = attach_cell_io(cfg, bus)
    tracker = BeltTracker.from_config(cfg)
    planner = planner if planner is not None else InlinePlanner(cfg)
    machines = line_machines(cfg, jobs, tracker, planner)
    log = cycle_log if cycle_log is not None else CycleLog(capacity=1 << 16, period_ns=cfg.cycle.period_ns)
    controller = Controller(cfg, io, machines, tracker, endpoint=endpoint, cycle_stats=lambda: recent_stats(log),
                            belt_speed=belt_speed, vision=vision, commands=commands, supervisor=supervisor)
    settings = settings or ExecutiveSettings(period_ns=cfg.cycle.period_ns, summary_every_cycles=0)
    if settings.period_ns != cfg.cycle.period_ns:
        raise ValueError(f"the executive's period {settings.period_ns} ns is not the configured "
                         f"{cfg.cycle.period_ns} ns")
    executive = Executive(controller, clock, settings, cycle_log=log)
    controller.on_reset = executive.rearm
    return ControllerParts(io, tracker, planner, machines[0], controller, log, executive, tuple(machines))


def line_machines(cfg: CellConfig, jobs: JobSource, tracker: BeltTracker, planner: Planner) -> list[PickCycle]:
    """One pick cycle per robot, upstream first, each on its view of the configuration: the first takes the
    jobs from ``jobs``, each passes what it cannot take to the next through a
    :class:`~cell.states.line.Handoff` (:mod:`cell.states.line`); the last one's misses are the line's. The
    planner is shared (its tickets are unique; every robot's requests are in its own frame)."""
    n = cfg.robot_count
    handoffs = [Handoff() for _ in range(n - 1)]
    sources: list[JobSource] = [jobs, *handoffs]
    return [PickCycle(cfg.for_robot(k), sources[k], tracker, planner, robot=k,
                      pass_on=handoffs[k].push if k < n - 1 else None) for k in range(n)]


def vision_liveness(cfg: CellConfig, job_ring: Any, restarts: Callable[[], int] = lambda: 0
                    ) -> Callable[[], dict[str, Any]]:
    """A function saying whether the vision worker beat on ``job_ring`` within ``vision.silence_alarm_ms``.

    It returns ``alive``, ``silent_s`` (since the last heartbeat; None before the first), ``restarts``
    (of the worker, by this run), ``flat_age_h`` (:func:`flat_age_h` of what the worker wrote in the
    ring) and ``lines_lost`` (scanner lines the workers never got, as they counted them in the ring); the
    worker beats on the host's monotonic clock, read here (the snapshot is made outside the hot path, every
    ``snapshot_every_cycles``).
    """
    timeout_ns = round(cfg.vision.silence_alarm_ms * 1e6)

    def status() -> dict[str, Any]:
        now = time.monotonic_ns()
        beat = int(job_ring.producer_heartbeat_ns)
        return {"alive": bool(job_ring.producer_alive(now, timeout_ns)),
                "silent_s": round((now - beat) * 1e-9, 2) if beat > 0 else None, "restarts": int(restarts()),
                "flat_age_h": flat_age_h(int(job_ring.flat_taken_s), time.time()),
                "lines_lost": int(job_ring.lines_lost)}

    return status


def flat_age_h(taken_s: int, now_s: float) -> float | None:
    """Hours since the vision worker's flat field was taken (``taken_s``: seconds since 1970, UTC, as the
    job ring or the link says it) at ``now_s`` (the host's wall clock); None where the worker does not say."""
    return round((now_s - taken_s) / 3600.0, 2) if taken_s > 0 else None


def line_outcome(machines: Sequence[PickCycle]) -> dict[str, Any]:
    """What a run's result says of its robots (upstream first): ``ledger``, every job end as plain rows (job
    id, device id, outcome, miss reason, time (ns), grip error, robot from 0) in time order; ``counters``
    (jobs the line took, picked, missed by reason: passes on a line are not misses); ``final_state`` and
    ``fault`` (the line's: :func:`~cell.states.line.line_state`); and, on a line of several, ``robots`` (each
    robot's state, picked, passed on and missed by reason); ``time``, each robot's seconds in each state and
    those spent waiting for the planner (a chosen job's admission in idle, the place move at the lift's top)."""
    rows = sorted(((e.job_id, e.device_id, e.outcome.value, e.reason.value if e.reason else None, e.t_ns,
                    e.grip_error_mm, e.robot) for m in machines for e in m.ledger), key=lambda r: (r[4], r[6]))
    missed: dict[str, int] = {}
    for m in machines:
        for key, n in m.counters.missed.items():
            missed[key] = missed.get(key, 0) + n
    line = len(machines) > 1
    out: dict[str, Any] = {
        "ledger": rows,
        "counters": {"jobs_seen": machines[0].counters.jobs_seen, "picked": sum(m.counters.picked for m in machines),
                     "missed": missed},
        "final_state": line_state([m.state for m in machines]),
        "fault": "; ".join((f"robot {m.robot + 1}: " if line else "") + m.fault_reason
                           for m in machines if m.fault_reason),
    }
    out["time"] = [{"robot": m.robot + 1,
                    "seconds_in": {str(k): round(n * m.period_s, 3) for k, n in m.cycles_in.items() if n},
                    "admission_wait_s": round(m.admission_wait_cycles * m.period_s, 3),
                    "place_wait_s": round(m.place_wait_cycles * m.period_s, 3)} for m in machines]
    if line:
        out["robots"] = [{"robot": m.robot + 1, "state": str(m.state), "jobs_seen": m.counters.jobs_seen,
                          "picked": m.counters.picked, "passed": dict(m.counters.passed),
                          "missed": dict(m.counters.missed)} for m in machines]
    return out


def controller_ledger(cfg: CellConfig, parts: ControllerParts, location: str, run_id: str, *, clock: str,
                      clock_origin_ns: int, settings: dict[str, Any] | None = None) -> LedgerWriter:
    """The controller's ledger writer, started: it follows the pick cycle's job ends, the controller's
    command audit and its alarm events from its own thread (the cycle does nothing for it) and records this
    process's clock. Raises :class:`~cell.ledger.store.LedgerError` when the ledger cannot be opened."""
    writer = LedgerWriter(location, commit_every_s=cfg.ledger.commit_every_ms / 1000.0)
    writer.add("processes", process_row(run_id, "controller", cfg.ledger.cell_name, clock, clock_origin_ns,
                                        settings))
    for m in parts.machines:
        writer.follow(Follower(m.ledger, "job_ends", job_end_row(run_id, m.robot)))
    writer.follow(Follower(parts.controller.audit, "commands", command_row(run_id)))
    writer.follow(Follower(parts.controller.alarms.events, "alarm_events", alarm_row(run_id)))
    return writer.start()


def start_endpoint(cfg: CellConfig, log: Any) -> StatusEndpoint | None:
    """The status endpoint for `cell hmi`, started on the configured address (token from the environment
    variable the configuration names, else a fresh one printed to ``log``); None, said on ``log``, if the
    address is taken."""
    import os
    import secrets

    given = os.environ.get(cfg.endpoint.token_env)
    token = given or secrets.token_urlsafe(12)
    endpoint = StatusEndpoint(token, cfg.endpoint.host, cfg.endpoint.port)
    try:
        endpoint.start()
    except (OSError, RuntimeError) as exc:  # start() says RuntimeError when its thread could not bind
        print(f"status endpoint not started ({exc})", file=log, flush=True)
        return None
    hint = f"token from ${cfg.endpoint.token_env}" if given else f"`cell hmi --token {token}`"
    print(f"status endpoint {endpoint.url}: {hint}", file=log, flush=True)
    return endpoint

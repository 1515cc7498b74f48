"""The controller's cycle task: bus in, pick-cycle state machine, bus out.

``read`` exchanges process data and decodes drives, vacuum and encoder; ``update`` ticks the state
machine; ``write`` turns its Cartesian setpoint into joint targets through the inverse kinematics and
its goals into CiA 402 controlwords. A setpoint the kinematics cannot reach, a bus fault or a drive
fault becomes a fault of the machine (never an exception out of the cycle). The bus is brought back by a
:class:`~cell.io.ethercat.supervisor.BusSupervisor` (its thread, off the beat): after an operator reset the cycle
asks for a recovery and, until the supervisor reports, exchanges nothing (``BUS_BUSY``) and homing waits.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from cell.config.schema import CellConfig
from cell.io.cell_io import CellIo, RobotIo
from cell.io.commands import CommandSource
from cell.io.ethercat.bus import BusState, ExchangeResult
from cell.io.ethercat.cia402 import Goal
from cell.io.ethercat.supervisor import BusSupervisor, RecoveryState
from cell.io.links.endpoint import StatusEndpoint
from cell.io.links.status import (
    AlarmRow,
    Counters,
    CycleStats,
    DriveStatus,
    EndRow,
    Event,
    JobRow,
    RobotRow,
    StatusSnapshot,
    VisionStatus,
)
from cell.motion import BeltTracker
from cell.motion.kinematics import DeltaGeometry, PointKinematics
from cell.states.alarms import Alarms, Conditions
from cell.states.ledger import MissReason, Outcome
from cell.states.line import line_state
from cell.states.machine import Inputs, PickCycle


@dataclass(frozen=True)
class CommandRecord:
    """One operator command as the cycle met it: when (cycle time), from whom (the command's client — an
    HMI token's fingerprint — or the source's name), the state it found, accepted or refused and why."""

    t_ns: int
    source: str
    command: str
    state: str
    accepted: bool
    reason: str


@dataclass
class Unit:
    """One robot under the controller: its handles, its pick cycle, its kinematics and what the cycle decoded
    for it this cycle."""

    index: int
    io: RobotIo
    machine: PickCycle
    kin: PointKinematics
    inputs: Inputs = field(default_factory=Inputs)
    setpoint_fault: str = ""
    setpoint_faults: int = 0
    vacuum_streak: int = 0
    ends_seen: int = 0

    @property
    def name(self) -> str:
        """``robot 1`` (upstream) … ``robot N``."""
        return f"robot {self.index + 1}"


class Controller:
    """The :class:`cell.cyclic.executive.CycleTask` of the cell: one pick cycle per robot (``machines``,
    upstream first; the line shares the jobs, :mod:`cell.states.line`) over one bus and one belt encoder.

    Operator commands come from ``endpoint`` (the HMI's) and ``commands`` (each polled once a cycle, at most
    one command taken from each, the endpoint first); a command goes to every robot, or to the one its
    ``robot`` argument (1…N) names. The status snapshot goes to ``endpoint``. ``on_reset`` is called once each
    time a robot leaves fault or e-stop (an operator's reset): the composition root re-arms the executive's
    watchdog there. Every command taken is appended to ``audit`` (the ledger's writer follows it from its own
    thread). Every ``snapshot_every_cycles`` the alarms are brought up to date from the bus, the drives, the
    job ends, the vision worker and the watchdog (:class:`Alarms`; its events are followed the same way);
    ``acknowledge`` (args: ``alarm``, its code, or none for all) acknowledges. ``machine`` is the first robot's
    pick cycle (a one-robot cell's).
    """

    def __init__(self, cfg: CellConfig, io: CellIo, machines: PickCycle | Sequence[PickCycle], tracker: BeltTracker,
                 endpoint: StatusEndpoint | None = None, cycle_stats: Callable[[], dict[str, Any]] | None = None,
                 belt_speed: Callable[[float], None] | None = None, snapshot_every_cycles: int = 100,
                 vision: Callable[[], dict[str, Any]] | None = None, commands: Sequence[CommandSource] = (),
                 on_reset: Callable[[], None] | None = None, supervisor: BusSupervisor | None = None) -> None:
        self.cfg = cfg
        # Owns the bus's recovery; without one given, an unstarted supervisor recovers inline (lockstep, tests).
        self.supervisor = supervisor if supervisor is not None else BusSupervisor(io.bus)
        self.vision = vision  # the vision worker's liveness (``alive``, ``silent_s``, ...), for the snapshot
        self.endpoint = endpoint
        self.commands = tuple(commands)
        self.on_reset = on_reset
        self.cycle_stats = cycle_stats  # the executive's recent timing, for the snapshot
        self.belt_speed = belt_speed
        self.snapshot_every = max(1, snapshot_every_cycles)
        self._ticks = 0
        self.io = io
        ms = [machines] if isinstance(machines, PickCycle) else list(machines)
        if len(ms) != len(io.robots):
            raise ValueError(f"{len(ms)} pick cycle(s) for {len(io.robots)} robot(s) on the bus")
        geometry = DeltaGeometry.from_config(cfg.robot.geometry)
        self.units = [Unit(k, r, m, PointKinematics(geometry)) for k, (r, m) in enumerate(zip(io.robots, ms,
                                                                                            strict=True))]
        self.machine = ms[0]
        self._states: list[str] = [str(m.state) for m in ms]  # filled in place when the line's state is asked
        self.tracker = tracker
        self.inputs = self.units[0].inputs
        self.last_result = ExchangeResult.OK
        self.audit: list[CommandRecord] = []
        self.alarms = Alarms(cfg.pick.vacuum_alarm_after, cfg.vision.flat_max_age_h)
        self._watchdog_trips = 0
        self._watchdog_reason = ""

    @property
    def machines(self) -> list[PickCycle]:
        """Every robot's pick cycle, upstream first."""
        return [u.machine for u in self.units]

    @property
    def setpoint_faults(self) -> int:
        """Setpoints the kinematics could not reach, over every robot."""
        return sum(u.setpoint_faults for u in self.units)

    @property
    def state(self) -> str:
        """The line's state (:func:`~cell.states.line.line_state`; a one-robot cell's: its machine's)."""
        units, states = self.units, self._states
        if len(units) == 1:
            return units[0].machine.state
        for k in range(len(units)):
            states[k] = units[k].machine.state
        return line_state(states)

    def read(self, now_ns: int) -> None:
        """Exchange and decode."""
        sup = self.supervisor
        result, _wkc = sup.exchange()  # BUS_BUSY, nothing sent, while the supervisor holds the bus
        self.last_result = result
        recovery = sup.state
        io = self.io
        io.read()
        self.tracker.update(io.encoder.count(), now_ns)
        recovering = recovery is RecoveryState.RECOVERING
        for u in self.units:
            inp = u.inputs
            inp.now_ns = now_ns
            drives = u.io.drives
            inp.drives_enabled = drives[0].enabled and drives[1].enabled and drives[2].enabled
            inp.drives_faulted = drives[0].faulted or drives[1].faulted or drives[2].faulted
            p = u.kin.forward(drives[0].actual_rad, drives[1].actual_rad, drives[2].actual_rad)
            if p is not None:
                inp.position_mm = p
            inp.vacuum = u.io.vacuum.get()
            inp.bus_recovering = recovering
            if u.setpoint_fault:
                inp.fault_reason, u.setpoint_fault = u.setpoint_fault, ""
            elif recovering:
                inp.fault_reason = ""  # the inputs are stale until the bus is back; homing waits for it
            elif result is ExchangeResult.BUS_FAULT:
                inp.fault_reason = sup.reason if recovery is RecoveryState.FAILED else "EtherCAT bus fault"
            elif inp.drives_faulted:
                codes = ", ".join(f"{d.name} 0x{d.error_code:04X}" for d in drives if d.faulted)
                inp.fault_reason = f"drive fault: {codes}"
            else:
                inp.fault_reason = ""

    def update(self, now_ns: int) -> None:
        """One tick of every robot's state machine (and at most one operator command per source, and now and
        then a snapshot)."""
        ep = self.endpoint
        if ep is not None:
            self._command_from(ep, now_ns)
        for source in self.commands:
            self._command_from(source, now_ns)
        self._ticks += 1
        if self._ticks % self.snapshot_every == 0:
            self._check_alarms(now_ns)
            if ep is not None:
                ep.publish(self.snapshot())
        recover = reset = False
        for u in self.units:
            m = u.machine
            before = m.state
            m.tick(u.inputs)
            if before in ("fault", "estop") and m.state == "homing":
                reset = True
                recover = recover or self.io.bus.state is BusState.FAULT
        if recover:
            self.supervisor.request_recovery()  # an operator reset: the supervisor brings the bus back, off the beat
        if reset and self.on_reset is not None:
            self.on_reset()

    def _command_from(self, source: CommandSource, now_ns: int) -> None:
        state = self.state
        fault = ""
        for u in self.units:  # the first robot's fault (no allocation: polled every cycle)
            if u.machine.fault_reason:
                fault = u.machine.fault_reason
                break
        cmd = source.take_command(now_ns, state, fault)
        if cmd is not None:
            who = cmd.client or getattr(source, "name", type(source).__name__)
            if cmd.command == "acknowledge":
                alarm = cmd.args.get("alarm")
                ok, reason = self.alarms.acknowledge(None if alarm is None else str(alarm), who, now_ns)
            else:
                ok, reason = self._operator(cmd.command, cmd.args)
            source.reply(cmd, ok, reason)
            self.audit.append(CommandRecord(now_ns, who, cmd.command, str(state), ok, reason))

    def write(self, now_ns: int) -> None:
        """Commands to every robot's drives and valve."""
        for u in self.units:
            self._write_unit(u)
        self.io.write()

    @staticmethod
    def _write_unit(u: Unit) -> None:
        out = u.machine.out
        drives = u.io.drives
        if out.quick_stop:
            for d in drives:
                d.command(Goal.QUICK_STOP)
        elif out.fault_reset and u.inputs.drives_faulted:
            for d in drives:
                d.command(Goal.FAULT_RESET if d.faulted else Goal.DISABLED)
        elif out.enable:
            sp = out.setpoint_mm
            if sp is None:
                for d in drives:
                    d.command(Goal.ENABLED, None)
            else:
                th = u.kin.inverse(sp[0], sp[1], sp[2])
                if th is not None:
                    for k in range(3):
                        drives[k].command(Goal.ENABLED, th[k])
                else:
                    u.setpoint_faults += 1
                    for d in drives:
                        d.command(Goal.ENABLED, None)
                    u.setpoint_fault = f"setpoint {sp} is outside the workspace"
        else:
            for d in drives:
                d.command(Goal.DISABLED)
        u.io.valve.set(out.valve)

    def _operator(self, command: str, args: dict[str, Any]) -> tuple[bool, str]:
        if command == "belt_speed":
            if self.belt_speed is None:
                return False, "the belt speed is set here only in simulation"
            speed = args.get("speed_mm_s")
            if not isinstance(speed, (int, float)) or isinstance(speed, bool) or not 0 <= speed <= 2000:
                return False, "speed_mm_s must be a number from 0 to 2000"
            self.belt_speed(float(speed))
            return True, ""
        units = self.units
        robot = args.get("robot")
        if robot is not None:
            if not isinstance(robot, int) or isinstance(robot, bool) or not 1 <= robot <= len(units):
                return False, f"robot must be a number from 1 to {len(units)}"
            units = [units[robot - 1]]
        if len(units) == 1:
            return units[0].machine.operator(command)
        answers = [(u, *u.machine.operator(command)) for u in units]
        ok = any(a[1] for a in answers)
        refused = "; ".join(f"{u.name}: {why}" for u, good, why in answers if not good)
        said = "; ".join(f"{u.name}: {why}" for u, good, why in answers if good and why)
        return ok, refused if refused else said

    def snapshot(self) -> StatusSnapshot:
        """What the HMI shows: the line's state, job, queue, counters, drives, cycle timing, recent events,
        vision, and each robot's row.

        Built every ``snapshot_every_cycles`` only: it allocates (rows, tuples, the dataclasses), which the
        rest of the cycle does not.
        """
        speed = self.tracker.velocity_mm_s
        x_window = self.cfg.layout.pick_window_x_mm[0]
        line = len(self.units) > 1

        def job_row(m: PickCycle, job: Any) -> JobRow:
            x = m.device_x_now(job)
            to_window = (x_window - x) / speed if speed > 1.0 else None
            return JobRow(job.job_id, job.device_id, round(x, 1), round(m.device_y(job), 1),
                          None if to_window is None else round(to_window, 2))

        def current(m: PickCycle) -> Any:
            return m.active.job if m.active is not None else (m.planning.job if m.planning is not None else None)

        rows = []
        missed: dict[str, int] = {}
        for u in self.units:
            m = u.machine
            c = m.counters
            job = current(m)
            rows.append(RobotRow(u.name, str(m.state), m.fault_reason, None if job is None else int(job.job_id),
                                 m.out.valve, u.inputs.vacuum, c.jobs_seen, c.picked, sum(c.passed.values()),
                                 sum(c.missed.values())))
            for key, n in c.missed.items():
                missed[key] = missed.get(key, 0) + n
        first = self.machine
        busy = next((u.machine for u in self.units if current(u.machine) is not None), first)
        job = current(busy)
        fault = "; ".join((f"{u.name}: " if line else "") + u.machine.fault_reason
                          for u in self.units if u.machine.fault_reason)
        drives = tuple(DriveStatus(d.name, d.state.name, round(d.actual_rad, 4), d.following_error_counts,
                                   d.error_code) for d in self.io.all_drives)
        cycle = self.cycle_stats() if self.cycle_stats is not None else {}
        vision = self.vision() if self.vision is not None else None
        events = sorted(((t, f"{u.name} {s}" if line else str(s)) for u in self.units
                         for t, s in u.machine.events[-8:]), key=lambda e: e[0])[-8:]
        ends = sorted((e for u in self.units for e in u.machine.ledger[-5:]), key=lambda e: e.t_ns)[-5:]
        return StatusSnapshot(
            state=self.state, fault=fault, bus=self.io.bus.state.value,
            bus_recovery=self.supervisor.state.value,
            belt_speed_mm_s=round(speed, 1), valve=first.out.valve, vacuum=self.inputs.vacuum,
            job=None if job is None else job_row(busy, job),
            queue=tuple(job_row(first, j) for j in sorted(first.pending, key=lambda j: -first.device_x_now(j))[:10]),
            counters=Counters(first.counters.jobs_seen, sum(r.picked for r in rows), missed,
                              int(first.jobs.overflows)),
            drives=drives, cycle=CycleStats(**cycle) if cycle else None,
            events=tuple(Event(round(t * 1e-9, 3), s) for t, s in events),
            vision=None if vision is None else VisionStatus(**vision),
            alarms=tuple(AlarmRow(a.code.value, a.detail, round(a.raised_ns * 1e-9, 3), a.active, a.acked)
                         for a in sorted(self.alarms.listed.values(), key=lambda a: a.raised_ns)),
            recent=tuple(EndRow(e.job_id, e.device_id, e.outcome.value, e.reason.value if e.reason else "",
                                e.robot + 1) for e in ends),
            robots=tuple(rows),
        )

    def _check_alarms(self, now_ns: int) -> None:
        """Bring the alarms up to date (every ``snapshot_every_cycles``: it allocates when one changes)."""
        streak = 0
        for u in self.units:
            ledger = u.machine.ledger
            for k in range(u.ends_seen, len(ledger)):
                e = ledger[k]
                if e.reason is MissReason.VACUUM_NEVER_SEALED:
                    u.vacuum_streak += 1
                elif e.outcome is Outcome.PICKED:
                    u.vacuum_streak = 0
            u.ends_seen = len(ledger)
            streak = max(streak, u.vacuum_streak)
        vision = self.vision() if self.vision is not None else None
        drive_fault = ", ".join(f"{d.name} 0x{d.error_code:04X}" for d in self.io.all_drives if d.faulted)
        bus = self.io.bus.state
        self.alarms.update(Conditions(
            bus_fault=f"bus {bus.value}" if bus is BusState.FAULT else "", drive_fault=drive_fault,
            vacuum_misses_in_row=streak,
            vision_alive=None if vision is None else bool(vision["alive"]),
            flat_age_h=None if vision is None else vision.get("flat_age_h"),
            lines_lost=0 if vision is None else int(vision.get("lines_lost", 0)),
            overflows=int(self.machine.jobs.overflows), watchdog_trips=self._watchdog_trips,
            watchdog_reason=self._watchdog_reason), now_ns)

    def safe_state(self, reason: str) -> None:
        """The watchdog tripped: quick stop now, and every robot's machine to fault."""
        self.io.quick_stop_all()
        self.io.write()
        for u in self.units:
            u.machine.force_fault(f"watchdog: {reason}")
        self._watchdog_trips += 1
        self._watchdog_reason = reason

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
from dataclasses import dataclass
from typing import Any

from cell.config.schema import CellConfig
from cell.io.cell_io import CellIo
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
    StatusSnapshot,
    VisionStatus,
)
from cell.motion import BeltTracker
from cell.motion.kinematics import DeltaGeometry, PointKinematics
from cell.states.alarms import Alarms, Conditions
from cell.states.ledger import MissReason, Outcome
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


class Controller:
    """The :class:`cell.cyclic.executive.CycleTask` of the cell.

    Operator commands come from ``endpoint`` (the HMI's) and ``commands`` (each polled once a cycle, at most
    one command taken from each, the endpoint first); the status snapshot goes to ``endpoint``. ``on_reset``
    is called once each time the machine leaves fault or e-stop (an operator's reset): the composition root
    re-arms the executive's watchdog there. Every command taken is appended to ``audit`` (the ledger's
    writer follows it from its own thread). Every ``snapshot_every_cycles`` the alarms are brought up to date
    from the bus, the drives, the job ends, the vision worker and the watchdog (:class:`Alarms`; its events
    are followed the same way); ``acknowledge`` (args: ``alarm``, its code, or none for all) acknowledges.
    """

    def __init__(self, cfg: CellConfig, io: CellIo, machine: PickCycle, tracker: BeltTracker,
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
        self._setpoint_fault = ""
        self.io = io
        self.machine = machine
        self.tracker = tracker
        self.kin = PointKinematics(DeltaGeometry.from_config(cfg.robot.geometry))
        self.inputs = Inputs()
        self.last_result = ExchangeResult.OK
        self.setpoint_faults = 0
        self.audit: list[CommandRecord] = []
        self.alarms = Alarms(cfg.pick.vacuum_alarm_after)
        self._ends_seen = 0
        self._vacuum_streak = 0
        self._watchdog_trips = 0
        self._watchdog_reason = ""


    def read(self, now_ns: int) -> None:
        """Exchange and decode."""
        sup = self.supervisor
        result, _wkc = sup.exchange()  # BUS_BUSY, nothing sent, while the supervisor holds the bus
        self.last_result = result
        recovery = sup.state
        io = self.io
        io.read()
        self.tracker.update(io.encoder.count(), now_ns)
        inp = self.inputs
        inp.now_ns = now_ns
        drives = io.drives
        inp.drives_enabled = drives[0].enabled and drives[1].enabled and drives[2].enabled
        inp.drives_faulted = drives[0].faulted or drives[1].faulted or drives[2].faulted
        p = self.kin.forward(drives[0].actual_rad, drives[1].actual_rad, drives[2].actual_rad)
        if p is not None:
            inp.position_mm = p
        inp.vacuum = io.vacuum.get()
        inp.bus_recovering = recovery is RecoveryState.RECOVERING
        if self._setpoint_fault:
            inp.fault_reason, self._setpoint_fault = self._setpoint_fault, ""
        elif inp.bus_recovering:
            inp.fault_reason = ""  # the inputs are stale until the bus is back; homing waits for it
        elif result is ExchangeResult.BUS_FAULT:
            inp.fault_reason = sup.reason if recovery is RecoveryState.FAILED else "EtherCAT bus fault"
        elif inp.drives_faulted:
            codes = ", ".join(f"{d.name} 0x{d.error_code:04X}" for d in drives if d.faulted)
            inp.fault_reason = f"drive fault: {codes}"
        else:
            inp.fault_reason = ""

    def update(self, now_ns: int) -> None:
        """One tick of the state machine (and at most one operator command per source, and now and then a
        snapshot)."""
        m = self.machine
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
        before = self.machine.state
        self.machine.tick(self.inputs)
        if before in ("fault", "estop") and self.machine.state == "homing" and self.io.bus.state is BusState.FAULT:
            self.supervisor.request_recovery()  # an operator reset: the supervisor brings the bus back, off the beat
        if before in ("fault", "estop") and m.state == "homing" and self.on_reset is not None:
            self.on_reset()

    def _command_from(self, source: CommandSource, now_ns: int) -> None:
        m = self.machine
        cmd = source.take_command(now_ns, m.state, m.fault_reason)
        if cmd is not None:
            state = m.state
            who = cmd.client or getattr(source, "name", type(source).__name__)
            if cmd.command == "acknowledge":
                alarm = cmd.args.get("alarm")
                ok, reason = self.alarms.acknowledge(None if alarm is None else str(alarm), who, now_ns)
            else:
                ok, reason = self._operator(cmd.command, cmd.args)
            source.reply(cmd, ok, reason)
            self.audit.append(CommandRecord(now_ns, who, cmd.command, str(state), ok, reason))

    def write(self, now_ns: int) -> None:
        """Commands to the drives and the valve."""
        out = self.machine.out
        io = self.io
        if out.quick_stop:
            for d in io.drives:
                d.command(Goal.QUICK_STOP)
        elif out.fault_reset and self.inputs.drives_faulted:
            for d in io.drives:
                d.command(Goal.FAULT_RESET if d.faulted else Goal.DISABLED)
        elif out.enable:
            sp = out.setpoint_mm
            if sp is None:
                for d in io.drives:
                    d.command(Goal.ENABLED, None)
            else:
                th = self.kin.inverse(sp[0], sp[1], sp[2])
                if th is not None:
                    for k in range(3):
                        io.drives[k].command(Goal.ENABLED, th[k])
                else:
                    self.setpoint_faults += 1
                    for d in io.drives:
                        d.command(Goal.ENABLED, None)
                    self._setpoint_fault = f"setpoint {sp} is outside the workspace"
        else:
            for d in io.drives:
                d.command(Goal.DISABLED)
        io.valve.set(out.valve)
        io.write()

    def _operator(self, command: str, args: dict[str, Any]) -> tuple[bool, str]:
        if command == "belt_speed":
            if self.belt_speed is None:
                return False, "the belt speed is set here only in simulation"
            speed = args.get("speed_mm_s")
            if not isinstance(speed, (int, float)) or isinstance(speed, bool) or not 0 <= speed <= 2000:
                return False, "speed_mm_s must be a number from 0 to 2000"
            self.belt_speed(float(speed))
            return True, ""
        return self.machine.operator(command)

    def snapshot(self) -> StatusSnapshot:
        """What the HMI shows: state, job, queue, counters, drives, cycle timing, recent events, vision.

        Built every ``snapshot_every_cycles`` only: it allocates (rows, tuples, the dataclasses), which the
        rest of the cycle does not.
        """
        m = self.machine
        speed = self.tracker.velocity_mm_s
        x_window = self.cfg.layout.pick_window_x_mm[0]

        def job_row(job: Any) -> JobRow:
            x = m.device_x_now(job)
            to_window = (x_window - x) / speed if speed > 1.0 else None
            return JobRow(job.job_id, job.device_id, round(x, 1), round(m.device_y(job), 1),
                          None if to_window is None else round(to_window, 2))

        current = m.active.job if m.active is not None else (m.planning.job if m.planning is not None else None)
        c = m.counters
        drives = tuple(DriveStatus(d.name, d.state.name, round(d.actual_rad, 4), d.following_error_counts,
                                   d.error_code) for d in self.io.drives)
        cycle = self.cycle_stats() if self.cycle_stats is not None else {}
        vision = self.vision() if self.vision is not None else None
        return StatusSnapshot(
            state=m.state, fault=m.fault_reason, bus=self.io.bus.state.value,
            bus_recovery=self.supervisor.state.value,
            belt_speed_mm_s=round(speed, 1), valve=m.out.valve, vacuum=self.inputs.vacuum,
            job=None if current is None else job_row(current),
            queue=tuple(job_row(j) for j in sorted(m.pending, key=lambda j: -m.device_x_now(j))[:10]),
            counters=Counters(c.jobs_seen, c.picked, dict(c.missed), int(m.jobs.overflows)),
            drives=drives, cycle=CycleStats(**cycle) if cycle else None,
            events=tuple(Event(round(t * 1e-9, 3), s) for t, s in m.events[-8:]),
            vision=None if vision is None else VisionStatus(**vision),
            alarms=tuple(AlarmRow(a.code.value, a.detail, round(a.raised_ns * 1e-9, 3), a.active, a.acked)
                         for a in sorted(self.alarms.listed.values(), key=lambda a: a.raised_ns)),
            recent=tuple(EndRow(e.job_id, e.device_id, e.outcome.value, e.reason.value if e.reason else "")
                         for e in m.ledger[-5:]),
        )

    def _check_alarms(self, now_ns: int) -> None:
        """Bring the alarms up to date (every ``snapshot_every_cycles``: it allocates when one changes)."""
        ledger = self.machine.ledger
        for k in range(self._ends_seen, len(ledger)):
            e = ledger[k]
            if e.reason is MissReason.VACUUM_NEVER_SEALED:
                self._vacuum_streak += 1
            elif e.outcome is Outcome.PICKED:
                self._vacuum_streak = 0
        self._ends_seen = len(ledger)
        vision = self.vision() if self.vision is not None else None
        drives = self.io.drives
        drive_fault = ", ".join(f"{d.name} 0x{d.error_code:04X}" for d in drives if d.faulted)
        bus = self.io.bus.state
        self.alarms.update(Conditions(
            bus_fault=f"bus {bus.value}" if bus is BusState.FAULT else "", drive_fault=drive_fault,
            vacuum_misses_in_row=self._vacuum_streak,
            vision_alive=None if vision is None else bool(vision["alive"]),
            overflows=int(self.machine.jobs.overflows), watchdog_trips=self._watchdog_trips,
            watchdog_reason=self._watchdog_reason), now_ns)

    def safe_state(self, reason: str) -> None:
        """The watchdog tripped: quick stop now, and the machine to fault."""
        for d in self.io.drives:
            d.command(Goal.QUICK_STOP)
        self.io.write()
        self.machine.force_fault(f"watchdog: {reason}")
        self._watchdog_trips += 1
        self._watchdog_reason = reason

"""The controller's handles on the configured chain: :func:`attach_cell_io` — after a bus is configured — reads
each drive's scaling over SDO and returns, for every robot, its three drive handles, its valve, the valve's
read-back and its vacuum switch, and the one belt encoder.

Robot k owns the k-th three drives and the k-th I/O terminal in chain order (``[line]``, decision 0029)."""

from __future__ import annotations

import functools
from dataclasses import dataclass

from cell.config.schema import CellConfig
from cell.io.ethercat.bringup import read_scaling
from cell.io.ethercat.bus import Bus, BusError
from cell.io.ethercat.cia402 import Goal
from cell.io.ethercat.drive import Cia402Drive
from cell.io.points import EthercatDigitalInput, EthercatDigitalOutput, EthercatEncoder


@dataclass
class RobotIo:
    """One robot's handles: its three drives (arms 1, 2, 3), its suction valve, the valve's read-back and its
    vacuum switch."""

    drives: list[Cia402Drive]
    valve: EthercatDigitalOutput
    valve_feedback: EthercatDigitalInput
    vacuum: EthercatDigitalInput


@dataclass
class CellIo:
    """The controller's handles on the configured chain: every robot's (upstream first) and the encoder.

    ``drives``, ``valve``, ``valve_feedback`` and ``vacuum`` are the first robot's (a one-robot cell's);
    ``all_drives`` is every robot's in chain order.
    """

    bus: Bus
    robots: list[RobotIo]
    encoder: EthercatEncoder
    scaling_notes: list[str]

    @property
    def drives(self) -> list[Cia402Drive]:
        """The first robot's drives."""
        return self.robots[0].drives

    @property
    def valve(self) -> EthercatDigitalOutput:
        """The first robot's valve."""
        return self.robots[0].valve

    @property
    def valve_feedback(self) -> EthercatDigitalInput:
        """The first robot's valve read-back."""
        return self.robots[0].valve_feedback

    @property
    def vacuum(self) -> EthercatDigitalInput:
        """The first robot's vacuum switch."""
        return self.robots[0].vacuum

    @property
    def all_drives(self) -> list[Cia402Drive]:
        """Every robot's drives, in chain order."""
        return [d for r in self.robots for d in r.drives]

    def read(self) -> None:
        """Decode this cycle's inputs into the handles (call after ``bus.exchange()``)."""
        for r in self.robots:
            for d in r.drives:
                d.read()
        self.encoder.update()

    def write(self) -> None:
        """Encode the handles' commands into the outputs (call before ``bus.exchange()``)."""
        for r in self.robots:
            for d in r.drives:
                d.write()

    def quick_stop_all(self) -> None:
        """Every drive brakes on its quick-stop ramp and ends disabled; the valves stay as they are."""
        for r in self.robots:
            for d in r.drives:
                d.command(Goal.QUICK_STOP)


def drive_name(robot: int, arm: int, robots: int) -> str:
    """A drive's name in messages and the status: ``arm 2``, or ``robot 3 arm 2`` on a line of several."""
    return f"arm {arm + 1}" if robots == 1 else f"robot {robot + 1} arm {arm + 1}"


def attach_cell_io(cfg: CellConfig, bus: Bus) -> CellIo:
    """Handles for a configured bus: every robot's drives (with the scaling they report), valve and vacuum,
    and the encoder. Raises :class:`BusError` when the chain does not hold what the configured robots need."""
    slaves = bus.slaves
    if not slaves:
        raise BusError("the bus has no process data yet: configure() it first")
    n = cfg.robot_count
    drives: list[Cia402Drive] = []
    notes: list[str] = []
    dios = []
    enc = None
    d_cfg = cfg.robot.drive
    for sd in slaves:
        if sd.spec.kind == "el7_drive":
            k = len(drives)
            scaling, note = read_scaling(functools.partial(bus.sdo_read, sd.position), d_cfg.reduction,
                                         d_cfg.counts_per_motor_rev, d_cfg.zero_offset_counts[k % 3])
            if scaling.counts_per_motor_rev != d_cfg.counts_per_motor_rev:
                raise BusError(f"drive at position {sd.position} reports {scaling.counts_per_motor_rev:g} "
                               f"counts per motor turn, the configuration says {d_cfg.counts_per_motor_rev}")
            name = drive_name(k // 3, k % 3, n)
            notes.append(f"{name} (position {sd.position}): {note}")
            drives.append(Cia402Drive(sd, scaling, d_cfg.following_error_window_counts, name))
        elif sd.spec.kind == "dio":
            dios.append(sd)
        elif sd.spec.kind == "encoder" and enc is None:
            enc = sd
    if len(drives) != 3 * n or len(dios) != n or enc is None:
        need = ("3 drives, a digital I/O terminal" if n == 1 else f"{3 * n} drives, {n} digital I/O terminals")
        raise BusError(f"the chain must hold {need} and an encoder interface for {n} robot(s); "
                       f"it holds {len(drives)} drive(s), {len(dios)} I/O terminal(s) and "
                       f"{'an' if enc else 'no'} encoder")
    e = cfg.ethercat
    robots = [RobotIo(drives[3 * k:3 * k + 3], EthercatDigitalOutput(dios[k], e.valve_output_bit),
                      EthercatDigitalInput(dios[k], e.valve_feedback_input_bit),
                      EthercatDigitalInput(dios[k], e.vacuum_input_bit)) for k in range(n)]
    io = CellIo(bus, robots, EthercatEncoder(enc), notes)
    io.read()  # the inputs are valid from SAFE-OP on: start from what the drives report
    return io

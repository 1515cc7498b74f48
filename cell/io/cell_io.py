"""The controller's handles on the configured chain: :func:`attach_cell_io` — after a bus is configured — reads
each drive's scaling over SDO and returns the three drive handles, the valve, its read-back, the vacuum switch and
the belt encoder."""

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
class CellIo:
    """The controller's handles on the configured chain."""

    bus: Bus
    drives: list[Cia402Drive]
    valve: EthercatDigitalOutput
    valve_feedback: EthercatDigitalInput
    vacuum: EthercatDigitalInput
    encoder: EthercatEncoder
    scaling_notes: list[str]

    def read(self) -> None:
        """Decode this cycle's inputs into the handles (call after ``bus.exchange()``)."""
        for d in self.drives:
            d.read()
        self.encoder.update()

    def write(self) -> None:
        """Encode the handles' commands into the outputs (call before ``bus.exchange()``)."""
        for d in self.drives:
            d.write()

    def quick_stop_all(self) -> None:
        """Every drive brakes on its quick-stop ramp and ends disabled; the valve stays as it is."""
        for d in self.drives:
            d.command(Goal.QUICK_STOP)


def attach_cell_io(cfg: CellConfig, bus: Bus) -> CellIo:
    """Handles for a configured bus: the drives (with the scaling they report), valve, vacuum, encoder."""
    slaves = bus.slaves
    if not slaves:
        raise BusError("the bus has no process data yet: configure() it first")
    drives: list[Cia402Drive] = []
    notes: list[str] = []
    dio = enc = None
    d_cfg = cfg.robot.drive
    for sd in slaves:
        if sd.spec.kind == "el7_drive":
            k = len(drives)
            scaling, note = read_scaling(functools.partial(bus.sdo_read, sd.position), d_cfg.reduction,
                                         d_cfg.counts_per_motor_rev, d_cfg.zero_offset_counts[k % 3])
            if scaling.counts_per_motor_rev != d_cfg.counts_per_motor_rev:
                raise BusError(f"drive at position {sd.position} reports {scaling.counts_per_motor_rev:g} "
                               f"counts per motor turn, the configuration says {d_cfg.counts_per_motor_rev}")
            notes.append(f"drive {k + 1} (position {sd.position}): {note}")
            drives.append(Cia402Drive(sd, scaling, d_cfg.following_error_window_counts, f"arm {k + 1}"))
        elif sd.spec.kind == "dio" and dio is None:
            dio = sd
        elif sd.spec.kind == "encoder" and enc is None:
            enc = sd
    if len(drives) != 3 or dio is None or enc is None:
        raise BusError(f"the chain must hold 3 drives, a digital I/O terminal and an encoder interface; "
                       f"it holds {len(drives)} drive(s), {'a' if dio else 'no'} I/O terminal and "
                       f"{'an' if enc else 'no'} encoder")
    e = cfg.ethercat
    io = CellIo(bus, drives, EthercatDigitalOutput(dio, e.valve_output_bit),
                EthercatDigitalInput(dio, e.valve_feedback_input_bit),
                EthercatDigitalInput(dio, e.vacuum_input_bit), EthercatEncoder(enc), notes)
    io.read()  # the inputs are valid from SAFE-OP on: start from what the drives report
    return io

"""One CiA 402 drive as the controller sees it: read, decide, write, once per cycle, allocation-free.

:class:`Cia402Drive` wraps a drive slave's process data. Each cycle the controller calls
:meth:`Cia402Drive.read` after the bus exchange, sets a goal (enable, disable, quick stop, fault reset)
and a wanted position in arm radians, and calls :meth:`Cia402Drive.write` before the next exchange.
The drive holds target = actual until it reports operation enabled, steps the power state machine one
transition per cycle, and flags a following error against its own window.
"""

from __future__ import annotations

from cell.io.ethercat.bus import SlaveData
from cell.io.ethercat.cia402 import (
    DriveState,
    Goal,
    PositionScaling,
    decode_statusword,
    following_error_exceeded,
    next_controlword,
    target_for,
)
from cell.io.ethercat.slaves import El7Inputs, El7Outputs


class Cia402Drive:
    """The controller's handle on one drive (see the module docstring)."""

    __slots__ = ("_in", "_out", "actual_counts", "actual_rad", "error_code", "following_error",
                 "following_error_window_counts", "goal", "name", "scaling", "state", "wanted_counts")

    def __init__(self, slave: SlaveData, scaling: PositionScaling, following_error_window_counts: int,
                 name: str = "") -> None:
        if not isinstance(slave.inputs, El7Inputs) or not isinstance(slave.outputs, El7Outputs):
            raise TypeError(f"slave {slave.position} ({slave.spec.name}) is not a CiA 402 drive")
        self._in: El7Inputs = slave.inputs
        self._out: El7Outputs = slave.outputs
        self.name = name or f"drive@{slave.position}"
        self.scaling = scaling
        self.following_error_window_counts = following_error_window_counts
        self.goal = Goal.DISABLED
        self.state = DriveState.NOT_READY_TO_SWITCH_ON
        self.actual_counts = 0
        self.actual_rad = 0.0
        self.wanted_counts: int | None = None
        self.error_code = 0
        self.following_error = False

    def read(self) -> DriveState:
        """Decode this cycle's inputs; returns the drive's state."""
        i = self._in
        self.state = decode_statusword(i.statusword)
        self.actual_counts = i.position_actual
        self.actual_rad = self.scaling.to_rad(i.position_actual)
        self.error_code = i.error_code
        self.following_error = (self.state is DriveState.OPERATION_ENABLED and self.wanted_counts is not None
                                and following_error_exceeded(self.wanted_counts, i.position_actual,
                                                             self.following_error_window_counts))
        return self.state

    def command(self, goal: Goal, wanted_rad: float | None = None) -> None:
        """What the drive should do from now on; ``wanted_rad`` is the position to follow when enabled."""
        self.goal = goal
        self.wanted_counts = None if wanted_rad is None else self.scaling.to_counts(wanted_rad)

    def command_counts(self, goal: Goal, wanted_counts: int | None) -> None:
        """As :meth:`command`, with the position in drive counts."""
        self.goal = goal
        self.wanted_counts = wanted_counts

    def write(self) -> None:
        """Put this cycle's controlword and target into the outputs."""
        o = self._out
        o.controlword = next_controlword(self.state, self.goal, o.controlword)
        wanted = self.actual_counts if self.wanted_counts is None else self.wanted_counts
        o.target_position = target_for(self.state, wanted, self.actual_counts)

    @property
    def enabled(self) -> bool:
        """True when the drive follows the target."""
        return self.state is DriveState.OPERATION_ENABLED

    @property
    def faulted(self) -> bool:
        """True in fault or fault reaction."""
        return self.state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE)

    @property
    def velocity_rad_s(self) -> float:
        """Arm velocity from 0x606C."""
        return self.scaling.velocity_to_rad_s(self._in.velocity_actual)

    @property
    def following_error_counts(self) -> int:
        """0x60F4 as the drive reports it."""
        return int(self._in.following_error)

"""The plant's ports: what the cell's slaves put on the plant's wires, and what the plant puts back.

A plant (the lockstep plant, the plant twin) never reaches into a slave model; it reads and writes these
few wires through :class:`PlantPorts`:

* read: each drive's actual position and the target the master commands it (counts), whether the suction
  valve's output is on, the belt encoder's unwrapped count;
* write: whether an item seals the cup (the vacuum switch closes on it once the valve has been open for the
  wiring's delay), and the belt's speed (the encoder interface counts it).

Two sides implement it: :class:`SlavePorts` over the slave models in this process (the fake bus's or the
emulator's), and :class:`cell.sim.plantlink.LinkedSlaves` over the shared-memory link to an emulator in
another process. Counts stay counts here: the plant turns them into arm angles with
:class:`cell.io.ethercat.cia402.PositionScaling`, the one place that knows how.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from cell.io.ethercat.fake.slave_models import DioSlave, DriveSlave, EncoderSlave, SlaveModel


class PlantPorts(Protocol):
    """The plant's side of the wires to the slaves (see the module docstring); axes are 0, 1, 2."""

    def actual_counts(self, axis: int) -> int:
        """Where drive ``axis``'s motor stands (0x6064, counts)."""
        ...

    def target_counts(self, axis: int) -> int:
        """What the master commands drive ``axis`` (0x607A, counts)."""
        ...

    @property
    def valve_on(self) -> bool:
        """Whether the suction valve's output is on."""
        ...

    @property
    def belt_counts(self) -> float:
        """The belt encoder's unwrapped count: the belt's travel times the encoder's counts per mm."""
        ...

    def set_item_sealed(self, sealed: bool) -> None:
        """Whether an item seals the cup now (what the vacuum switch senses)."""
        ...

    def set_belt_speed(self, speed_mm_s: float) -> None:
        """The belt's speed from now on (the encoder counts it)."""
        ...


class SlavePorts:
    """:class:`PlantPorts` over the slave models of this process for robot ``robot`` of the line: its three
    drives and its I/O terminal (the ``robot``-th three drives and I/O terminal in chain order) and the encoder
    interface found in ``models``. Beyond the protocol it tells the in-process plant what only the models
    know: the 32-bit count the encoder interface reports and how long the valve has been open against the
    vacuum switch's delay."""

    def __init__(self, models: Sequence[SlaveModel], robot: int = 0) -> None:
        drives = [m for m in models if isinstance(m, DriveSlave)][3 * robot:3 * robot + 3]
        dios = [m for m in models if isinstance(m, DioSlave)]
        dio = dios[robot] if robot < len(dios) else None
        encoder = next((m for m in models if isinstance(m, EncoderSlave)), None)
        if len(drives) != 3 or dio is None or encoder is None:
            raise ValueError(f"a plant needs 3 drives, an I/O terminal and an encoder interface for robot "
                             f"{robot + 1}; the models hold {len(drives)} drive(s), {'a' if dio else 'no'} I/O "
                             f"terminal and {'an' if encoder else 'no'} encoder for it")
        self.robot = robot
        self.drives = drives
        self.dio = dio
        self.encoder = encoder

    def actual_counts(self, axis: int) -> int:
        """Where drive ``axis``'s motor stands (counts)."""
        return self.drives[axis].drive.position_actual

    def target_counts(self, axis: int) -> int:
        """What the master commands drive ``axis`` (counts)."""
        return self.drives[axis].drive.target

    @property
    def valve_on(self) -> bool:
        """Whether the suction valve's output is on."""
        return bool(self.dio.outputs & (1 << self.dio.wiring.valve_bit))

    @property
    def belt_counts(self) -> float:
        """The belt encoder's unwrapped count."""
        return self.encoder.position_counts

    def set_item_sealed(self, sealed: bool) -> None:
        """Whether an item seals the cup now."""
        self.dio.wiring.item_sealed = sealed

    def set_belt_speed(self, speed_mm_s: float) -> None:
        """The belt's speed from now on."""
        self.encoder.speed_mm_s = speed_mm_s

    @property
    def encoder_counter(self) -> int:
        """The 32-bit count the encoder interface reports (what the vision worker stamps a job with)."""
        return self.encoder.counter

    @property
    def vacuum_delay_elapsed(self) -> bool:
        """Whether the valve has been open for the vacuum switch's delay (a sealed item now reads as held)."""
        return self.dio.valve_open_s >= self.dio.wiring.vacuum_delay_s

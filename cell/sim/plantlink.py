"""The wire between the EtherCAT slave emulator and the plant twin when they run as two processes.

In real time the emulator must answer every frame within microseconds, as a slave's ESC does in hardware,
while the plant's physics and X-ray rendering take milliseconds now and then; so they run apart and meet in
a small shared-memory block. Each slave period the emulator writes what its hardware would put on the
plant's wires — the drives' actual and commanded positions, the valve output, the belt encoder's unwrapped
count — and reads what the plant puts back: whether the cup holds an item (the vacuum switch) and the belt
speed (the conveyor's drive). The belt's travel is the encoder's: one integrator, so the X-ray lines, the
robot's belt and the controller's tracking agree.

Layout (little-endian, 128 bytes): magic "CELLPLNK" | seq u64 | t_ns i64 | actual i64×3 | target i64×3 |
valve u8, pad×7 | encoder counts f64 || sealed u8, pad×7 | belt speed f64 | plant seq u64.
A reader copies the emulator's half and takes it if ``seq`` was the same before and after the copy.
"""

from __future__ import annotations

import struct
from typing import Any, Self

from cell.io.links import shm as segments

MAGIC = b"CELLPLNK"
SIZE = 128
_EMU = struct.Struct("<QqqqqqqqB7xd")  # seq, t, actual×3, target×3, valve, counts
_EMU_AT = 8
_PLANT = struct.Struct("<B7xdQ")  # sealed, belt speed, plant seq
_PLANT_AT = _EMU_AT + _EMU.size
_U64 = struct.Struct("<Q")


class PlantLink(segments.Segment):
    """One side's handle (the orchestrator :meth:`create`s it; the emulator and the plant :meth:`attach`)."""

    def __init__(self, shm: Any, *, owner: bool) -> None:
        super().__init__(shm, owner=owner)
        if bytes(self._buf[:8]) != MAGIC:
            raise ValueError(f"shared memory {shm.name!r} is not a plant link")
        self._seq = 0
        self._last: tuple[Any, ...] = (0, 0, 0, 0, 0, 0, 0, 0, 0, 0.0)

    @classmethod
    def create(cls, name: str | None = None) -> Self:
        """A new link (unlinked again on :meth:`close`)."""
        shm = segments.create(name, SIZE)
        assert shm.buf is not None
        shm.buf[:SIZE] = bytes(SIZE)
        shm.buf[:8] = MAGIC
        return cls(shm, owner=True)


    # --- the emulator's side --------------------------------------------------------------------------
    def publish(self, t_ns: int, actual: tuple[int, int, int], target: tuple[int, int, int], valve: bool,
                encoder_counts: float) -> None:
        """One period's wires, as the emulator's slaves drive them."""
        self._seq += 1
        _U64.pack_into(self._buf, _EMU_AT, 0)
        _EMU.pack_into(self._buf, _EMU_AT, 0, t_ns, *actual, *target, int(valve), encoder_counts)
        _U64.pack_into(self._buf, _EMU_AT, self._seq)

    def plant_inputs(self) -> tuple[bool, float, int]:
        """(item held, belt speed mm/s, plant seq) as the plant last wrote them."""
        sealed, speed, seq = _PLANT.unpack_from(self._buf, _PLANT_AT)
        return bool(sealed), float(speed), int(seq)

    # --- the plant's side -----------------------------------------------------------------------------
    def wires(self) -> tuple[Any, ...]:
        """(seq, t_ns, actual×3, target×3, valve, encoder counts): the emulator's latest whole write."""
        for _ in range(8):
            a = _U64.unpack_from(self._buf, _EMU_AT)[0]
            vals = _EMU.unpack_from(self._buf, _EMU_AT)
            b = _U64.unpack_from(self._buf, _EMU_AT)[0]
            if a == b and a != 0:
                self._last = vals
                return vals
        return self._last

    def set_plant(self, sealed: bool, belt_speed_mm_s: float, seq: int) -> None:
        """What the plant puts on the wires: the vacuum switch and the belt speed."""
        _PLANT.pack_into(self._buf, _PLANT_AT, int(sealed), belt_speed_mm_s, seq)


class LinkedSlaves:
    """The plant's :class:`~cell.io.ethercat.fake.ports.PlantPorts` on the slaves at the other end of a
    :class:`PlantLink`. :meth:`refresh` takes the emulator's latest wires (what the reads return until the
    next refresh); the writes are kept here until :meth:`push` puts them on the link. ``valve_bit`` is not
    needed (the link carries the valve's output as a flag) and is accepted for the callers that pass it."""

    def __init__(self, link: PlantLink, valve_bit: int = 0) -> None:
        self.link = link
        self.wires: tuple[Any, ...] = link.wires()
        self.sealed = False
        self.belt_speed = 0.0
        self._seq = 0

    def refresh(self) -> tuple[int, int]:
        """Take the emulator's latest period; returns (its seq, its t_ns)."""
        self.wires = self.link.wires()
        return int(self.wires[0]), int(self.wires[1])

    def push(self) -> None:
        """Publish the vacuum switch and the belt speed."""
        self._seq += 1
        self.link.set_plant(self.sealed, self.belt_speed, self._seq)

    # --- PlantPorts ---------------------------------------------------------------------------------------
    def actual_counts(self, axis: int) -> int:
        """Where drive ``axis``'s motor stood at the last refresh (counts)."""
        return int(self.wires[2 + axis])

    def target_counts(self, axis: int) -> int:
        """What the master commanded drive ``axis`` at the last refresh (counts)."""
        return int(self.wires[5 + axis])

    @property
    def valve_on(self) -> bool:
        """Whether the valve's output was on at the last refresh."""
        return bool(self.wires[8])

    @property
    def belt_counts(self) -> float:
        """The belt encoder's unwrapped count at the last refresh."""
        return float(self.wires[9])

    def set_item_sealed(self, sealed: bool) -> None:
        """Whether an item seals the cup (sent on the next push)."""
        self.sealed = bool(sealed)

    def set_belt_speed(self, speed_mm_s: float) -> None:
        """The belt's speed (sent on the next push)."""
        self.belt_speed = float(speed_mm_s)

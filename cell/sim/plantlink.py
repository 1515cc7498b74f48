"""The wire between the EtherCAT slave emulator and the plant twin when they run as two processes.

In real time the emulator must answer every frame within microseconds, as a slave's ESC does in hardware,
while the plant's physics and X-ray rendering take milliseconds now and then; so they run apart and meet in
a small shared-memory block. Each slave period the emulator writes what its hardware would put on the
plant's wires — the drives' actual and commanded positions, the valve output, the belt encoder's unwrapped
count — and reads what the plant puts back: whether the cup holds an item (the vacuum switch) and the belt
speed (the conveyor's drive). The belt's travel is the encoder's: one integrator, so the X-ray lines, the
robot's belt and the controller's tracking agree.

On a line of several robots it carries every robot's wires, and the vacuum switch of each back.

Besides the latest period the emulator keeps the last :data:`HISTORY` periods in a ring, each slot a seqlock
of its own (slot ``seq % HISTORY``). A plant that wakes late (a loaded host) takes every period it missed
(:meth:`PlantLink.periods_after`) and steps through the drives' path as they moved it, instead of ramping
the targets straight across the stall (which cut corners: a cup could meet a device off its centre).

Layout (little-endian): magic "CELLPLNK" | robots u32, pad×4 || seq u64 | t_ns i64 | encoder counts f64 |
per robot: actual i64×3, target i64×3, valve u8, pad×7 || plant seq u64 | per robot: sealed u8, pad×7 | belt
speed f64 || HISTORY slots of the emulator's half. Each half (and each slot) is a seqlock: its writer zeroes
its seq, writes it, then writes the new (non-zero) seq; a reader copies it and takes it only if the seq was
the same, and not zero, before and after the copy (else the last one it took). ``struct.pack_into``
zero-fills before it writes, so a reader without that check sees zeros mid-write: a belt at 0 mm/s for a
period, a vacuum switch that drops out.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Any, Self

from cell.io.links import shm as segments

MAGIC = b"CELLPLNK"
_HEAD = struct.Struct("<I4x")  # robots
_EMU_AT = 16
_U64 = struct.Struct("<Q")
_ROBOT_WIRES = 7  # actual×3, target×3, valve
HISTORY = 256
"""Periods the link keeps (256 ms at 1 ms): a plant that falls further behind ramps across the rest."""


def _layout(robots: int) -> tuple[struct.Struct, struct.Struct]:
    """The emulator's half and the plant's half for ``robots`` robots."""
    return (struct.Struct("<Qqd" + "qqqqqqB7x" * robots),  # seq, t, counts, per robot: actual×3, target×3, valve
            struct.Struct("<Q" + "B7x" * robots + "d"))  # plant seq, per robot: sealed; belt speed


def link_size(robots: int) -> int:
    """Bytes of a link for ``robots`` robots."""
    emu, plant = _layout(robots)
    return _EMU_AT + emu.size + plant.size + HISTORY * emu.size


class PlantLink(segments.Segment):
    """One side's handle (the orchestrator :meth:`create`s it; the emulator and the plant :meth:`attach`)."""

    def __init__(self, shm: Any, *, owner: bool) -> None:
        super().__init__(shm, owner=owner)
        if bytes(self._buf[:8]) != MAGIC:
            raise ValueError(f"shared memory {shm.name!r} is not a plant link")
        (self.robots,) = _HEAD.unpack_from(self._buf, 8)
        if not 1 <= self.robots <= 64 or len(self._buf) < link_size(self.robots):
            raise ValueError(f"plant link {shm.name!r} says {self.robots} robots in {len(self._buf)} bytes")
        self._emu, self._plant = _layout(self.robots)
        self._plant_at = _EMU_AT + self._emu.size
        self._history_at = self._plant_at + self._plant.size
        self._seq = 0
        self._last: tuple[Any, ...] = (0, 0, 0.0) + (0, 0, 0, 0, 0, 0, 0) * self.robots
        self._last_plant: tuple[tuple[bool, ...], float, int] = ((False,) * self.robots, 0.0, 0)

    @classmethod
    def create(cls, name: str | None = None, robots: int = 1) -> Self:
        """A new link for ``robots`` robots (unlinked again on :meth:`close`)."""
        size = link_size(robots)
        shm = segments.create(name, size)
        assert shm.buf is not None
        shm.buf[:size] = bytes(size)
        shm.buf[:8] = MAGIC
        _HEAD.pack_into(shm.buf, 8, robots)
        return cls(shm, owner=True)

    # --- the emulator's side --------------------------------------------------------------------------
    def publish(self, t_ns: int, actual: Sequence[int], target: Sequence[int], valve: bool | Sequence[bool],
                encoder_counts: float) -> None:
        """One period's wires, as the emulator's slaves drive them: every robot's three drives' actual and
        target positions (3 per robot, in robot order) and its valve, and the encoder's count."""
        valves = (valve,) if isinstance(valve, bool) else tuple(valve)
        flat: list[Any] = []
        for k in range(self.robots):
            flat += (*actual[3 * k:3 * k + 3], *target[3 * k:3 * k + 3], int(valves[k]))
        self._seq += 1
        for at in (self._history_at + (self._seq % HISTORY) * self._emu.size, _EMU_AT):  # the slot, then latest
            _U64.pack_into(self._buf, at, 0)
            self._emu.pack_into(self._buf, at, 0, t_ns, encoder_counts, *flat)
            _U64.pack_into(self._buf, at, self._seq)

    def plant_inputs(self) -> tuple[tuple[bool, ...], float, int]:
        """(each robot's item held, belt speed mm/s, plant seq) as the plant last wrote them whole (a write
        in progress is not read: the last whole one is returned; before the first, nothing held and 0 mm/s)."""
        at = self._plant_at
        for _ in range(8):
            a = _U64.unpack_from(self._buf, at)[0]
            vals = self._plant.unpack_from(self._buf, at)
            b = _U64.unpack_from(self._buf, at)[0]
            if a == b and a != 0:
                self._last_plant = (tuple(bool(v) for v in vals[1:1 + self.robots]), float(vals[-1]), int(a))
                break
        return self._last_plant

    # --- the plant's side -----------------------------------------------------------------------------
    def wires(self) -> tuple[Any, ...]:
        """(seq, t_ns, encoder counts, then per robot actual×3, target×3, valve): the emulator's latest whole
        write."""
        for _ in range(8):
            a = _U64.unpack_from(self._buf, _EMU_AT)[0]
            vals = self._emu.unpack_from(self._buf, _EMU_AT)
            b = _U64.unpack_from(self._buf, _EMU_AT)[0]
            if a == b and a != 0:
                self._last = vals
                return vals
        return self._last

    def periods_after(self, seq: int) -> list[tuple[Any, ...]]:
        """Every whole period after ``seq``, oldest first, as :meth:`wires` gives them: at most the last
        :data:`HISTORY`; it stops at a slot being written (the next call takes it)."""
        latest = int(self.wires()[0])
        out: list[tuple[Any, ...]] = []
        for s in range(max(seq + 1, latest - HISTORY + 1), latest + 1):
            at = self._history_at + (s % HISTORY) * self._emu.size
            a = _U64.unpack_from(self._buf, at)[0]
            vals = self._emu.unpack_from(self._buf, at)
            b = _U64.unpack_from(self._buf, at)[0]
            if not a == b == s:
                break
            out.append(vals)
        return out

    def set_plant(self, sealed: Sequence[bool], belt_speed_mm_s: float, seq: int) -> None:
        """What the plant puts on the wires: each robot's vacuum switch and the belt speed, as write ``seq``
        (≥ 1, growing)."""
        if seq < 1:
            raise ValueError(f"a plant write's seq must be at least 1, not {seq}")
        at = self._plant_at
        _U64.pack_into(self._buf, at, 0)
        self._plant.pack_into(self._buf, at, 0, *(int(x) for x in sealed), belt_speed_mm_s)
        _U64.pack_into(self._buf, at, seq)


class _Shared:
    """What the robots' views of one link share: the last wires taken, the answers waiting to be pushed."""

    def __init__(self, link: PlantLink) -> None:
        self.link = link
        self.wires: tuple[Any, ...] = link.wires()
        self.sealed = [False] * link.robots
        self.belt_speed = 0.0
        self.seq = 0


class LinkedSlaves:
    """The plant's :class:`~cell.io.ethercat.fake.ports.PlantPorts` of robot ``robot`` on the slaves at the
    other end of a :class:`PlantLink`. :meth:`refresh` takes the emulator's latest wires (what the reads of
    every robot's view return until the next refresh); the writes are kept until :meth:`push` puts them on
    the link. :meth:`views` gives every robot's view of the same link. ``valve_bit`` is not needed (the link
    carries the valve's output as a flag) and is accepted for the callers that pass it."""

    def __init__(self, link: PlantLink, valve_bit: int = 0, *, robot: int = 0, shared: _Shared | None = None) -> None:
        self.link = link
        self.robot = robot
        self._shared = shared if shared is not None else _Shared(link)
        self._at = 3 + _ROBOT_WIRES * robot

    def views(self) -> list[LinkedSlaves]:
        """Every robot's ports on this link (this one first when it is robot 0's)."""
        return [self if k == self.robot else LinkedSlaves(self.link, robot=k, shared=self._shared)
                for k in range(self.link.robots)]

    @property
    def wires(self) -> tuple[Any, ...]:
        """The emulator's wires at the last refresh."""
        return self._shared.wires

    def refresh(self) -> tuple[int, int]:
        """Take the emulator's latest period (for every robot's view); returns (its seq, its t_ns)."""
        sh = self._shared
        sh.wires = self.link.wires()
        return int(sh.wires[0]), int(sh.wires[1])

    def missed(self) -> list[tuple[Any, ...]]:
        """The periods since the one taken last, oldest first (:meth:`PlantLink.periods_after`); hand each
        to :meth:`take` in turn to step through them."""
        return self.link.periods_after(int(self._shared.wires[0]))

    def take(self, wires: tuple[Any, ...]) -> tuple[int, int]:
        """Make ``wires`` (one of :meth:`missed`) what every robot's view reads; returns (its seq, its t_ns)."""
        self._shared.wires = wires
        return int(wires[0]), int(wires[1])

    def push(self) -> None:
        """Publish every robot's vacuum switch and the belt speed."""
        sh = self._shared
        sh.seq += 1
        self.link.set_plant(sh.sealed, sh.belt_speed, sh.seq)

    # --- PlantPorts ---------------------------------------------------------------------------------------
    def actual_counts(self, axis: int) -> int:
        """Where drive ``axis``'s motor stood at the last refresh (counts)."""
        return int(self._shared.wires[self._at + axis])

    def target_counts(self, axis: int) -> int:
        """What the master commanded drive ``axis`` at the last refresh (counts)."""
        return int(self._shared.wires[self._at + 3 + axis])

    @property
    def valve_on(self) -> bool:
        """Whether the valve's output was on at the last refresh."""
        return bool(self._shared.wires[self._at + 6])

    @property
    def belt_counts(self) -> float:
        """The belt encoder's unwrapped count at the last refresh."""
        return float(self._shared.wires[2])

    def set_item_sealed(self, sealed: bool) -> None:
        """Whether an item seals this robot's cup (sent on the next push)."""
        self._shared.sealed[self.robot] = bool(sealed)

    def set_belt_speed(self, speed_mm_s: float) -> None:
        """The belt's speed (sent on the next push)."""
        self._shared.belt_speed = float(speed_mm_s)

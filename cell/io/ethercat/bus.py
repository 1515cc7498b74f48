"""The fieldbus protocol every backend implements (SOEM master, in-process fake).

Lifecycle, after ros2_control's hardware components:

    UNCONFIGURED --configure()--> INACTIVE --activate()--> ACTIVE
         ^                            |  ^                    |
         +---------close()------------+  +---deactivate()-----+
                                     FAULT <-- bad working counters, a slave out of OP
                                       +--recover()--> ACTIVE

* INACTIVE: the network is found, checked against the configured chain and mapped; slaves are in
  SAFE-OP: inputs are valid, outputs are ignored by the slaves.
* ACTIVE: slaves in OP, outputs drive the hardware.
* FAULT: more than ``bad_wkc_limit`` consecutive cycles came back with a wrong working counter
  (DESIGN.md §4: a burst up to the limit is only a warning), or a slave left OP. ``exchange()``
  goes on running (inputs may still arrive), returns BUS_FAULT, and the
  cell must hold the drives; ``recover()`` (outside the cycle) tries to bring the slaves back. The cell
  calls it from :class:`cell.io.ethercat.supervisor.BusSupervisor`'s thread, never from the cycle.

``exchange()`` is the only call made inside the cycle: it sends the outputs, receives the inputs and
returns a result code and the working counter; it never raises. Configuration, activation, recovery
and SDO access are outside the cycle and raise :class:`BusError` subclasses with every problem found.
"""

from __future__ import annotations

import ctypes
import enum
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from cell.io.ethercat.slaves import SlaveSpec


class BusState(enum.Enum):
    """Where a bus is in its lifecycle."""

    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FAULT = "fault"


class ExchangeResult(enum.IntEnum):
    """Outcome of one process-data exchange."""

    OK = 0
    WKC_WARNING = 1  # wrong working counter, fewer than the limit in a row: data of this cycle is stale
    BUS_FAULT = 2  # the limit was reached, or a slave left OP: the bus is in FAULT
    NOT_ACTIVE = 3  # exchange() outside ACTIVE/FAULT: nothing was sent
    BUS_BUSY = 4  # the bus supervisor holds the bus (a recovery under way): nothing was sent this cycle


@dataclass(frozen=True)
class SlaveIdentity:
    """A slave as found on the network."""

    position: int  # 1-based, as EtherCAT counts
    name: str
    vendor: int
    product: int
    revision: int
    state: str = ""


@dataclass(frozen=True)
class LayoutMismatch:
    """One way the network differs from the configured chain."""

    position: int
    what: str
    expected: str
    found: str

    def __str__(self) -> str:
        return f"slave {self.position}: {self.what}: expected {self.expected}, found {self.found}"


class BusError(RuntimeError):
    """A bring-up or recovery step that failed; the message says which and why."""


class LayoutError(BusError):
    """The network does not match the configured chain; ``mismatches`` lists every difference."""

    def __init__(self, mismatches: list[LayoutMismatch]) -> None:
        self.mismatches = mismatches
        lines = "\n".join(f"  - {m}" for m in mismatches)
        super().__init__(f"the EtherCAT network does not match the configured chain "
                         f"({len(mismatches)} mismatch(es)):\n{lines}")


class SlaveLostError(BusError):
    """A slave left OP or stopped answering; ``positions`` names them."""

    def __init__(self, positions: list[int], detail: str) -> None:
        self.positions = positions
        super().__init__(detail)


def check_layout(expected: list[SlaveSpec], found: list[SlaveIdentity]) -> list[LayoutMismatch]:
    """Every difference between the configured chain and the slaves found, in position order."""
    out: list[LayoutMismatch] = []
    for pos in range(1, max(len(expected), len(found)) + 1):
        exp = expected[pos - 1] if pos <= len(expected) else None
        got = found[pos - 1] if pos <= len(found) else None
        if exp is None and got is not None:
            out.append(LayoutMismatch(pos, "unexpected slave", "nothing",
                                      f"{got.name} (vendor 0x{got.vendor:08X}, product 0x{got.product:08X})"))
            continue
        if got is None and exp is not None:
            out.append(LayoutMismatch(pos, "missing slave", f"{exp.name} ({exp.kind})", "nothing"))
            continue
        assert exp is not None and got is not None
        if got.vendor != exp.vendor:
            out.append(LayoutMismatch(pos, "vendor", f"0x{exp.vendor:08X} ({exp.name})",
                                      f"0x{got.vendor:08X} ({got.name})"))
        if got.product != exp.product:
            out.append(LayoutMismatch(pos, "product", f"0x{exp.product:08X} ({exp.name})",
                                      f"0x{got.product:08X} ({got.name})"))
    return out


@dataclass
class SlaveData:
    """Typed access to one slave's process data: ``outputs`` (master → slave) and ``inputs``."""

    spec: SlaveSpec
    position: int
    outputs: ctypes.Structure
    inputs: ctypes.Structure
    out_buffer: bytearray
    in_buffer: bytearray

    @classmethod
    def allocate(cls, spec: SlaveSpec, position: int) -> SlaveData:
        """Zeroed images for a slave of ``spec`` at ``position``."""
        ob = bytearray(spec.output_bytes)
        ib = bytearray(spec.input_bytes)
        return cls(spec, position, spec.outputs.from_buffer(ob), spec.inputs.from_buffer(ib), ob, ib)


@runtime_checkable
class Bus(Protocol):
    """What the controller needs of a fieldbus; see the module docstring for the lifecycle."""

    @property
    def state(self) -> BusState:
        """The lifecycle state."""
        ...

    @property
    def slaves(self) -> list[SlaveData]:
        """Process data of each configured slave, in chain order (position 1 first)."""
        ...

    @property
    def expected_wkc(self) -> int:
        """The working counter a good cycle returns."""
        ...

    def configure(self) -> list[SlaveIdentity]:
        """Find the network, check it against the chain (raising :class:`LayoutError`), map it, SAFE-OP."""
        ...

    def activate(self) -> None:
        """Bring every slave to OP."""
        ...

    def exchange(self) -> tuple[ExchangeResult, int]:
        """Send outputs, receive inputs; the result code and the working counter. Never raises."""
        ...

    def deactivate(self) -> None:
        """Back to SAFE-OP (INACTIVE)."""
        ...

    def recover(self) -> bool:
        """Try to bring slaves that left OP back (outside the cycle); True when the bus is ACTIVE again."""
        ...

    def lost_slaves(self) -> list[int]:
        """Positions of the slaves that are not where the bus's state says they should be."""
        ...

    def sdo_read(self, position: int, index: int, subindex: int) -> bytes:
        """Read an object over CoE (outside the cycle)."""
        ...

    def sdo_write(self, position: int, index: int, subindex: int, data: bytes) -> None:
        """Write an object over CoE (outside the cycle)."""
        ...

    def close(self) -> None:
        """Slaves to INIT, release the interface; UNCONFIGURED."""
        ...


class WkcSupervisor:
    """Counts consecutive bad working counters and says when the limit is reached. Allocation-free."""

    __slots__ = ("bad_in_row", "limit", "total_bad")

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self.bad_in_row = 0
        self.total_bad = 0

    def observe(self, wkc: int, expected: int) -> ExchangeResult:
        """OK for a good working counter; WKC_WARNING, then BUS_FAULT once more than ``limit`` in a row."""
        if wkc == expected:
            self.bad_in_row = 0
            return ExchangeResult.OK
        self.bad_in_row += 1
        self.total_bad += 1
        return ExchangeResult.BUS_FAULT if self.bad_in_row > self.limit else ExchangeResult.WKC_WARNING

    def reset(self) -> None:
        """Forget the current run of bad cycles (after a recovery)."""
        self.bad_in_row = 0

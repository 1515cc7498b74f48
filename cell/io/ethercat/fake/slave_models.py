"""Behaviour of the cell's slaves behind their process data: what a slave does with the outputs it
receives and what inputs it returns, one cycle at a time.

The in-process fake bus and the EtherCAT slave emulator both drive these models, so a test against the
fake and a test against the emulator see the same drives, I/O and encoder. Each model also holds the
CoE objects the master reads or writes at bring-up (identity, mode, scaling, PDO assignment).
"""

from __future__ import annotations

import abc
import ctypes
import struct
from dataclasses import dataclass, field, replace

from cell.io.ethercat.cia402 import MODE_CSP, DriveState
from cell.io.ethercat.fake.drive_model import ERR_SYNC_WATCHDOG, Cia402DriveModel, DriveModelParams
from cell.io.ethercat.slaves import (
    ENCODER_CONTROL_SET_COUNTER,
    ENCODER_STATUS_SET_COUNTER_DONE,
    El7Inputs,
    El7Outputs,
    EncoderInputs,
    EncoderOutputs,
    SlaveSpec,
)

# CoE abort codes (CiA 301).
ABORT_NO_OBJECT = 0x06020000
ABORT_NO_SUBINDEX = 0x06090011
ABORT_READ_ONLY = 0x06010002
ABORT_LENGTH = 0x06070010
ABORT_VALUE_RANGE = 0x06090030
ABORT_STATE = 0x08000022  # cannot be transferred because of the present device state


class SdoAbortError(Exception):
    """A CoE transfer the slave refuses, with its CiA 301 abort code."""

    def __init__(self, code: int, index: int, subindex: int) -> None:
        self.code = code
        self.index = index
        self.subindex = subindex
        super().__init__(f"SDO 0x{index:04X}:{subindex:02X} aborted with 0x{code:08X}")


@dataclass
class CoeObject:
    """One subindex of an object: its value as little-endian bytes and whether the master may write it."""

    value: bytes
    writable: bool = False


def _u(bits: int, v: int) -> bytes:
    return int(v).to_bytes(bits // 8, "little", signed=False)


def _i(bits: int, v: int) -> bytes:
    return int(v).to_bytes(bits // 8, "little", signed=True)


@dataclass
class ObjectDictionary:
    """A small CoE object dictionary keyed by (index, subindex)."""

    objects: dict[tuple[int, int], CoeObject] = field(default_factory=dict)

    def add(self, index: int, subindex: int, value: bytes, writable: bool = False) -> None:
        """Define an object."""
        self.objects[(index, subindex)] = CoeObject(value, writable)

    def read(self, index: int, subindex: int) -> bytes:
        """The object's bytes, or :class:`SdoAbortError`."""
        obj = self.objects.get((index, subindex))
        if obj is None:
            has_index = any(k[0] == index for k in self.objects)
            raise SdoAbortError(ABORT_NO_SUBINDEX if has_index else ABORT_NO_OBJECT, index, subindex)
        return obj.value

    def write(self, index: int, subindex: int, data: bytes) -> None:
        """Store ``data`` into a writable object of the same size (or a shorter string), or abort."""
        obj = self.objects.get((index, subindex))
        if obj is None:
            has_index = any(k[0] == index for k in self.objects)
            raise SdoAbortError(ABORT_NO_SUBINDEX if has_index else ABORT_NO_OBJECT, index, subindex)
        if not obj.writable:
            raise SdoAbortError(ABORT_READ_ONLY, index, subindex)
        if len(data) != len(obj.value):
            raise SdoAbortError(ABORT_LENGTH, index, subindex)
        obj.value = bytes(data)

    def read_int(self, index: int, subindex: int, signed: bool = False) -> int:
        """An object's value as an integer."""
        return int.from_bytes(self.read(index, subindex), "little", signed=signed)


def _identity(od: ObjectDictionary, spec: SlaveSpec, serial: int) -> None:
    od.add(0x1018, 0, _u(8, 4))
    od.add(0x1018, 1, _u(32, spec.vendor))
    od.add(0x1018, 2, _u(32, spec.product))
    od.add(0x1018, 3, _u(32, spec.revision))
    od.add(0x1018, 4, _u(32, serial))
    od.add(0x1008, 0, spec.name.encode("ascii"))


def _pdo_objects(od: ObjectDictionary, spec: SlaveSpec) -> None:
    """Mapping (0x16xx/0x1Axx) and assignment (0x1C12/0x1C13) objects, writable in PRE-OP."""
    for assign, pdo in ((0x1C12, spec.rx_pdo), (0x1C13, spec.tx_pdo)):
        if pdo is None:
            od.add(assign, 0, _u(8, 0), writable=True)
            continue
        index, entries = pdo
        od.add(index, 0, _u(8, len(entries)), writable=True)
        for n in range(1, 11):
            value = entries[n - 1].mapping_value if n <= len(entries) else 0
            od.add(index, n, _u(32, value), writable=True)
        od.add(assign, 0, _u(8, 1), writable=True)
        od.add(assign, 1, _u(16, index), writable=True)
    od.add(0x1C00, 0, _u(8, 4))
    for n, t in enumerate((1, 2, 3, 4), start=1):
        od.add(0x1C00, n, _u(8, t))


class SlaveModel(abc.ABC):
    """Base of the slave behaviours: ``apply`` reads the outputs, advances ``dt_s``, writes the inputs."""

    spec: SlaveSpec
    od: ObjectDictionary

    @abc.abstractmethod
    def apply(self, outputs: bytes | bytearray | memoryview, inputs: bytearray | memoryview,
              dt_s: float) -> None:
        """Consume one cycle's outputs and produce its inputs."""

    @abc.abstractmethod
    def hold(self, inputs: bytearray | memoryview, dt_s: float) -> None:
        """A cycle with no valid outputs (SAFE-OP, or outputs lost): run on, write the inputs."""

    def sdo_write(self, index: int, subindex: int, data: bytes) -> None:
        """Write an object (a model that reacts to writes overrides this)."""
        self.od.write(index, subindex, data)

    def sdo_read(self, index: int, subindex: int) -> bytes:
        """Read an object (a model with live objects overrides this)."""
        return self.od.read(index, subindex)

    def power_cycle(self) -> None:  # noqa: B027 - a slave without volatile settings has nothing to do
        """Power lost and back: volatile settings return to their defaults."""

    def watchdog_expired(self) -> None:  # noqa: B027 - most slaves need no action: hold() switches off
        """Process data stopped arriving for the SM watchdog time (a drive faults; others switch off)."""


_LIVE_OBJECTS = (0x6041, 0x6064, 0x606C, 0x603F, 0x60F4)  # answered from the running drive


class DriveSlave(SlaveModel):
    """An EL7 drive: CiA 402 objects over the shared :class:`Cia402DriveModel`."""

    def __init__(self, spec: SlaveSpec, params: DriveModelParams | None = None, position_counts: int = 0,
                 serial: int = 1) -> None:
        self.spec = spec
        self.drive = Cia402DriveModel(params, position_counts)
        self.od = ObjectDictionary()
        p = self.drive.params
        _identity(self.od, spec, serial)
        _pdo_objects(self.od, spec)
        self.od.add(0x1000, 0, _u(32, 0x00020192))  # device type: CiA 402 servo drive
        self.od.add(0x6060, 0, _i(8, 0), writable=True)
        self.od.add(0x6061, 0, _i(8, 0))
        self.od.add(0x6065, 0, _u(32, p.following_error_window_counts), writable=True)
        self.od.add(0x6066, 0, _u(16, round(p.following_error_timeout_s * 1000)), writable=True)
        self.od.add(0x6080, 0, _u(32, round(p.max_motor_speed_rpm)))
        self.od.add(0x6085, 0, _u(32, round(p.quick_stop_decel_counts_s2)), writable=True)
        for sub, v in ((0, 2), (1, p.counts_per_motor_rev), (2, 1)):
            self.od.add(0x608F, sub, _u(8 if sub == 0 else 32, v))
        for sub, v in ((0, 2), (1, 1), (2, 1)):
            self.od.add(0x6091, sub, _u(8 if sub == 0 else 32, v), writable=sub > 0)
        for sub, v in ((0, 2), (1, p.counts_per_motor_rev), (2, 1)):
            self.od.add(0x6092, sub, _u(8 if sub == 0 else 32, v), writable=sub > 0)
        self.od.add(0x60C2, 0, _u(8, 2))
        self.od.add(0x60C2, 1, _u(8, 1), writable=True)
        self.od.add(0x60C2, 2, _i(8, -3), writable=True)
        self._out = El7Outputs()
        self._in = El7Inputs()
        self._defaults = {k: CoeObject(v.value, v.writable) for k, v in self.od.objects.items()}

    def power_cycle(self) -> None:
        """The drive restarts where its motor stands, with its default objects (mode 0, default PDOs)."""
        position = self.drive.position_actual
        self.drive = Cia402DriveModel(self.drive.params, position)
        for k, v in self._defaults.items():
            self.od.objects[k] = CoeObject(v.value, v.writable)
        self._out = El7Outputs()

    def sdo_read(self, index: int, subindex: int) -> bytes:
        """Objects that live in the drive (statusword, positions, error code) are read from it."""
        d = self.drive
        live = {0x6041: _u(16, d.statusword), 0x6064: _i(32, d.position_actual),
                0x606C: _i(32, d.velocity_actual), 0x603F: _u(16, d.error_code),
                0x60F4: _i(32, d.following_error_counts)}
        if subindex == 0 and index in live:
            return live[index]
        return self.od.read(index, subindex)

    def _sync_od(self) -> None:
        mode = self.od.read_int(0x6060, 0, signed=True)
        self.drive.set_mode(mode)
        self.od.objects[(0x6061, 0)].value = _i(8, mode)
        fe = self.od.read_int(0x6065, 0)
        if fe != self.drive.params.following_error_window_counts:
            self.drive.params = replace(self.drive.params, following_error_window_counts=fe)

    def sdo_write(self, index: int, subindex: int, data: bytes) -> None:
        """Write an object and let the drive see it; the live objects are read-only."""
        if subindex == 0 and index in _LIVE_OBJECTS:
            raise SdoAbortError(ABORT_READ_ONLY, index, subindex)
        self.od.write(index, subindex, data)
        self._sync_od()

    def _publish(self, inputs: bytearray | memoryview) -> None:
        d = self.drive
        i = self._in
        i.error_code = d.error_code
        i.statusword = d.statusword
        i.mode_display = d.mode if d.mode <= 127 else 0
        i.position_actual = d.position_actual
        i.velocity_actual = d.velocity_actual
        i.following_error = d.following_error_counts
        i.digital_inputs = 0
        i.touch_probe_status = 0
        i.touch_probe_position = 0
        inputs[: ctypes.sizeof(El7Inputs)] = bytes(i)

    def apply(self, outputs: bytes | bytearray | memoryview, inputs: bytearray | memoryview,
              dt_s: float) -> None:
        """Run the drive one cycle on the master's controlword and target."""
        ctypes.memmove(ctypes.addressof(self._out), bytes(outputs[: ctypes.sizeof(El7Outputs)]),
                       ctypes.sizeof(El7Outputs))
        self.drive.step(self._out.controlword, self._out.target_position, dt_s)
        self._publish(inputs)

    def hold(self, inputs: bytearray | memoryview, dt_s: float) -> None:
        """Without outputs the drive keeps the last controlword and target it had."""
        self.drive.step(self._out.controlword, self._out.target_position, dt_s)
        self._publish(inputs)

    def watchdog_expired(self) -> None:
        """Process data stopped arriving for the SM watchdog time: a powered drive faults."""
        if self.drive.state in (DriveState.OPERATION_ENABLED, DriveState.QUICK_STOP_ACTIVE,
                                DriveState.SWITCHED_ON):
            self.drive.raise_fault(ERR_SYNC_WATCHDOG)


@dataclass
class DioWiring:
    """How the I/O terminal's inputs are wired in the cell.

    ``vacuum_bit``: the vacuum switch, closed when the valve has been open for ``vacuum_delay_s`` and an
    item seals the cup (``item_sealed``, set by the plant); ``feedback_bit``: wired to the valve's coil.
    """

    valve_bit: int = 0
    vacuum_bit: int = 0
    feedback_bit: int = 1
    vacuum_delay_s: float = 0.05
    item_sealed: bool = False


class DioSlave(SlaveModel):
    """An 8-in / 8-out digital terminal wired to the suction valve, its coil and the vacuum switch."""

    def __init__(self, spec: SlaveSpec, wiring: DioWiring | None = None) -> None:
        self.spec = spec
        self.wiring = wiring or DioWiring()
        self.od = ObjectDictionary()
        _identity(self.od, spec, 1)
        self.outputs = 0
        self.extra_inputs = 0  # other field inputs, set by a plant or a test
        self.stuck_mask = 0
        self.stuck_values = 0
        self._valve_open_s = 0.0

    @property
    def valve_open_s(self) -> float:
        """How long the valve's output has been on (0 while it is off)."""
        return self._valve_open_s

    def stick(self, bit: int, value: bool | None) -> None:
        """Stick input ``bit`` at ``value`` (None frees it)."""
        mask = 1 << bit
        if value is None:
            self.stuck_mask &= ~mask
            return
        self.stuck_mask |= mask
        self.stuck_values = (self.stuck_values | mask) if value else (self.stuck_values & ~mask)

    def _inputs(self, dt_s: float) -> int:
        w = self.wiring
        valve = bool(self.outputs & (1 << w.valve_bit))
        self._valve_open_s = self._valve_open_s + dt_s if valve else 0.0
        value = self.extra_inputs & ~((1 << w.vacuum_bit) | (1 << w.feedback_bit))
        if valve:
            value |= 1 << w.feedback_bit
        if valve and w.item_sealed and self._valve_open_s >= w.vacuum_delay_s:
            value |= 1 << w.vacuum_bit
        return (value & ~self.stuck_mask) | (self.stuck_values & self.stuck_mask)

    def apply(self, outputs: bytes | bytearray | memoryview, inputs: bytearray | memoryview,
              dt_s: float) -> None:
        """Latch the outputs and return the wired inputs."""
        self.outputs = outputs[0]
        inputs[0] = self._inputs(dt_s) & 0xFF

    def hold(self, inputs: bytearray | memoryview, dt_s: float) -> None:
        """Without outputs (SAFE-OP or watchdog) the terminal switches its outputs off."""
        self.outputs = 0
        inputs[0] = self._inputs(dt_s) & 0xFF


class EncoderSlave(SlaveModel):
    """An incremental encoder interface on the belt's encoder; the plant sets the belt speed."""

    def __init__(self, spec: SlaveSpec, counts_per_mm: float, speed_mm_s: float = 0.0) -> None:
        self.spec = spec
        self.od = ObjectDictionary()
        _identity(self.od, spec, 1)
        _pdo_objects(self.od, spec)
        self.counts_per_mm = counts_per_mm
        self.speed_mm_s = speed_mm_s
        self.position_counts = 0.0  # unwrapped
        self.offset = 0
        self._set_done = False
        self._in = EncoderInputs()
        self._out = EncoderOutputs()

    @property
    def counter(self) -> int:
        """The 32-bit counter the interface reports."""
        return (int(self.position_counts) + self.offset) & 0xFFFFFFFF

    def _run(self, dt_s: float) -> None:
        self.position_counts += self.speed_mm_s * self.counts_per_mm * dt_s

    def _publish(self, inputs: bytearray | memoryview) -> None:
        self._in.counter = self.counter
        self._in.status = ENCODER_STATUS_SET_COUNTER_DONE if self._set_done else 0
        inputs[: ctypes.sizeof(EncoderInputs)] = bytes(self._in)

    def apply(self, outputs: bytes | bytearray | memoryview, inputs: bytearray | memoryview,
              dt_s: float) -> None:
        """Count one cycle of belt travel; honour a set-counter request."""
        ctypes.memmove(ctypes.addressof(self._out), bytes(outputs[: ctypes.sizeof(EncoderOutputs)]),
                       ctypes.sizeof(EncoderOutputs))
        if self._out.control & ENCODER_CONTROL_SET_COUNTER:
            if not self._set_done:
                self.offset = (self._out.set_counter - int(self.position_counts)) & 0xFFFFFFFF
                self._set_done = True
        else:
            self._set_done = False
        self._run(dt_s)
        self._publish(inputs)

    def hold(self, inputs: bytearray | memoryview, dt_s: float) -> None:
        """The belt moves on whether or not the master writes."""
        self._run(dt_s)
        self._publish(inputs)


def csp_mode_bytes() -> bytes:
    """0x6060 = 8 as the SDO payload."""
    return struct.pack("<b", MODE_CSP)

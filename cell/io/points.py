"""IO points: the suction valve, the vacuum switch, the belt encoder — each behind a small protocol.

Backends side by side: EtherCAT (bits and counters in a slave's process data, valid after each
``exchange()``), GPIO through libgpiod (the paper's Jetson drives the valve from a GPIO pin), and fakes
with fault switches. Reading or writing a point never blocks and never raises inside the cycle.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from cell.io.ethercat.bus import SlaveData
from cell.io.ethercat.slaves import ENCODER_CONTROL_SET_COUNTER, DioInputs, DioOutputs, EncoderInputs, EncoderOutputs


@runtime_checkable
class DigitalOutput(Protocol):
    """A switched output (the suction valve)."""

    def set(self, on: bool) -> None:
        """Switch the output; takes effect with the next exchange."""
        ...

    @property
    def commanded(self) -> bool:
        """What was last asked for."""
        ...


@runtime_checkable
class DigitalInput(Protocol):
    """A binary input (the vacuum switch, a valve read-back)."""

    def get(self) -> bool:
        """The input as of the last exchange."""
        ...


@runtime_checkable
class EncoderCounter(Protocol):
    """An incremental encoder's count, unwrapped to a signed 64-bit range."""

    def count(self) -> int:
        """The encoder's count, as of the last exchange: the counter every line and job is tagged with."""
        ...


# --- EtherCAT ------------------------------------------------------------------------------------
class EthercatDigitalOutput:
    """Bit ``bit`` of a digital terminal's outputs."""

    __slots__ = ("_mask", "_outputs")

    def __init__(self, slave: SlaveData, bit: int) -> None:
        if not isinstance(slave.outputs, DioOutputs):
            raise TypeError(f"slave {slave.position} ({slave.spec.name}) has no digital outputs")
        self._outputs: DioOutputs = slave.outputs
        self._mask = 1 << bit

    def set(self, on: bool) -> None:
        """Switch the output bit."""
        o = self._outputs
        o.outputs = (o.outputs | self._mask) if on else (o.outputs & ~self._mask & 0xFF)

    @property
    def commanded(self) -> bool:
        """The bit as it will be sent."""
        return bool(self._outputs.outputs & self._mask)


class EthercatDigitalInput:
    """Bit ``bit`` of a digital terminal's inputs."""

    __slots__ = ("_inputs", "_mask")

    def __init__(self, slave: SlaveData, bit: int) -> None:
        if not isinstance(slave.inputs, DioInputs):
            raise TypeError(f"slave {slave.position} ({slave.spec.name}) has no digital inputs")
        self._inputs: DioInputs = slave.inputs
        self._mask = 1 << bit

    def get(self) -> bool:
        """The bit as last received."""
        return bool(self._inputs.inputs & self._mask)


class EthercatEncoder:
    """The 32-bit counter of an encoder interface, unwrapped across overflows: the count starts at the
    counter's value at the first :meth:`update` (sign-extended), so it is the interface's count, the one the
    line scanner's lines and the vision's jobs are tagged with, however far the belt ran before start-up.

    Call :meth:`update` once per cycle after the exchange (so that no wrap is missed); :meth:`count`
    then gives the unwrapped count.
    """

    __slots__ = ("_count", "_inputs", "_last_raw", "_outputs", "_started")

    def __init__(self, slave: SlaveData) -> None:
        if not isinstance(slave.inputs, EncoderInputs) or not isinstance(slave.outputs, EncoderOutputs):
            raise TypeError(f"slave {slave.position} ({slave.spec.name}) is not an encoder interface")
        self._inputs: EncoderInputs = slave.inputs
        self._outputs: EncoderOutputs = slave.outputs
        self._last_raw = 0
        self._count = 0
        self._started = False

    def update(self) -> None:
        """Fold this cycle's raw counter into the unwrapped count."""
        raw = self._inputs.counter
        if not self._started:
            # The count is the interface's own counter (sign-extended), not the travel since this process's
            # first cycle: the scanner's lines and the jobs carry that counter, and the belt may already run.
            self._count = raw - (1 << 32) if raw >= 0x80000000 else raw
            self._last_raw = raw
            self._started = True
            return
        delta = (raw - self._last_raw) & 0xFFFFFFFF
        if delta >= 0x80000000:
            delta -= 0x100000000
        self._count += delta
        self._last_raw = raw

    def count(self) -> int:
        """The unwrapped count."""
        return self._count

    def request_set(self, value: int) -> None:
        """Ask the interface to load ``value`` into its counter (bit 2 of the control word)."""
        self._outputs.set_counter = value & 0xFFFFFFFF
        self._outputs.control |= ENCODER_CONTROL_SET_COUNTER

    def clear_set_request(self) -> None:
        """Drop the set request once the status reports it done."""
        self._outputs.control &= ~ENCODER_CONTROL_SET_COUNTER & 0xFFFF


# --- GPIO (libgpiod) ------------------------------------------------------------------------------
class GpiodOutput:
    """A GPIO line driven through libgpiod's Python binding (``gpiod`` ≥ 2), e.g. a Jetson header pin.

    The line is requested at construction (outside the cycle), so a missing chip or a busy line is a
    start-up error; :meth:`set` only writes the value.
    """

    def __init__(self, chip_path: str, line_offset: int, consumer: str = "cell-suction",
                 active_low: bool = False) -> None:
        import gpiod  # imported here: only a host that drives a GPIO needs the binding
        from gpiod.line import Direction, Value

        self._value_on = Value.ACTIVE
        self._value_off = Value.INACTIVE
        self._offset = line_offset
        settings = gpiod.LineSettings(direction=Direction.OUTPUT, output_value=Value.INACTIVE,
                                      active_low=active_low)
        self._request: Any = gpiod.request_lines(chip_path, consumer=consumer,
                                                 config={line_offset: settings})
        self._on = False

    def set(self, on: bool) -> None:
        """Drive the line."""
        self._request.set_value(self._offset, self._value_on if on else self._value_off)
        self._on = on

    @property
    def commanded(self) -> bool:
        """What the line was last set to."""
        return self._on

    def close(self) -> None:
        """Release the line (it returns to its default)."""
        self._request.release()


# --- fakes ----------------------------------------------------------------------------------------
class FakeDigitalOutput:
    """An output that remembers what it was told; ``stuck`` makes it ignore commands."""

    def __init__(self) -> None:
        self._on = False
        self.stuck: bool | None = None
        self.changes = 0

    def set(self, on: bool) -> None:
        """Switch, unless stuck."""
        if self.stuck is None and on != self._on:
            self._on = on
            self.changes += 1

    @property
    def commanded(self) -> bool:
        """The output's state."""
        return self._on if self.stuck is None else self.stuck


class FakeDigitalInput:
    """An input whose value a test or a plant sets; ``stuck`` overrides it."""

    def __init__(self, value: bool = False) -> None:
        self.value = value
        self.stuck: bool | None = None

    def get(self) -> bool:
        """The value, or the stuck value."""
        return self.value if self.stuck is None else self.stuck


class FakeEncoder:
    """A counter a test or plant advances."""

    def __init__(self) -> None:
        self.value = 0

    def advance(self, counts: int) -> None:
        """Add ``counts`` (negative runs backwards)."""
        self.value += counts

    def count(self) -> int:
        """The count."""
        return self.value

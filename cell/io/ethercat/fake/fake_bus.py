"""An in-process fieldbus: the configured chain of slaves as models, exchanged in lockstep.

Each :meth:`FakeBus.exchange` hands the outputs to every slave model, advances the models by one cycle
period and returns their inputs, exactly as a real network would deliver them a cycle later — without
frames, sockets or a clock. The models are those the EtherCAT emulator runs (:mod:`cell.io.ethercat.fake.slave_models`).

Fault switches, for tests and ``--sim`` runs: drop frames, offset the working counter, lose a slave,
freeze a drive's feedback, stick a digital input, raise a drive error code, make recovery slow.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from cell.io.ethercat.bringup import setup_steps
from cell.io.ethercat.bus import (
    BusError,
    BusState,
    ExchangeResult,
    LayoutError,
    SlaveData,
    SlaveIdentity,
    SlaveLostError,
    WkcSupervisor,
    check_layout,
)
from cell.io.ethercat.fake.slave_models import DioSlave, DriveSlave, SdoAbortError, SlaveModel
from cell.io.ethercat.slaves import SlaveSpec

_WKC_PER_SLAVE = 3  # LRW: +1 for the read of its inputs, +2 for the write of its outputs


class FakeBus:
    """The :class:`cell.io.ethercat.bus.Bus` protocol over in-process slave models."""

    def __init__(self, chain: Sequence[SlaveSpec], models: Sequence[SlaveModel], period_s: float,
                 bad_wkc_limit: int = 3, following_error_window_counts: int = 30000,
                 watchdog_s: float = 0.1) -> None:
        self._chain = list(chain)
        self._models = list(models)
        self.period_s = period_s
        self.following_error_window_counts = following_error_window_counts
        self.watchdog_s = watchdog_s
        self._state = BusState.UNCONFIGURED
        self._slaves: list[SlaveData] = []
        self._staging: list[bytearray] = []
        self._supervisor = WkcSupervisor(bad_wkc_limit)
        self._lost: set[int] = set()
        self._needs_setup: set[int] = set()
        self._in_op: list[bool] = []
        self._since_outputs: list[float] = []
        self._drop_frames = 0
        self._wkc_offset = 0
        self._recovery_delay_s = 0.0
        self.cycles = 0
        self.wkc_errors = 0
        self.after_step: list[Callable[[float], None]] = []  # a plant stepped with the slaves

    # --- the Bus protocol ----------------------------------------------------------------------
    @property
    def state(self) -> BusState:
        """The lifecycle state."""
        return self._state

    @property
    def slaves(self) -> list[SlaveData]:
        """Process data of each configured slave."""
        return self._slaves

    @property
    def expected_wkc(self) -> int:
        """Three per slave (LRW read + write)."""
        return _WKC_PER_SLAVE * len(self._chain)

    @property
    def models(self) -> list[SlaveModel]:
        """The slave models, in chain order (for the plant or a test to reach)."""
        return self._models

    def scan(self) -> list[SlaveIdentity]:
        """The slaves present, as a network scan would list them."""
        out = []
        for pos, m in enumerate(self._models, start=1):
            if pos in self._lost:
                continue
            state = "OP" if self._in_op and self._in_op[pos - 1] else "PRE-OP"
            out.append(SlaveIdentity(pos, m.spec.name, m.spec.vendor, m.spec.product, m.spec.revision, state))
        return out

    def configure(self) -> list[SlaveIdentity]:
        """Check the models against the chain, write the PRE-OP setup, map, and go to SAFE-OP."""
        if self._state is not BusState.UNCONFIGURED:
            raise BusError(f"configure() needs an unconfigured bus, this one is {self._state.value}")
        found = self.scan()
        mismatches = check_layout(self._chain, found)
        if mismatches:
            raise LayoutError(mismatches)
        for pos, spec in enumerate(self._chain, start=1):
            for step in setup_steps(spec, self.following_error_window_counts):
                self.sdo_write(pos, step.index, step.subindex, step.data)
        self._slaves = [SlaveData.allocate(spec, pos) for pos, spec in enumerate(self._chain, start=1)]
        self._staging = [bytearray(spec.input_bytes) for spec in self._chain]
        self._in_op = [False] * len(self._chain)
        self._since_outputs = [0.0] * len(self._chain)
        for k, m in enumerate(self._models):
            m.hold(self._staging[k], 0.0)
            self._slaves[k].in_buffer[:] = self._staging[k]
        self._state = BusState.INACTIVE
        return found

    def activate(self) -> None:
        """Every slave to OP."""
        if self._state is not BusState.INACTIVE:
            raise BusError(f"activate() needs an inactive bus, this one is {self._state.value}")
        if self._lost:
            raise SlaveLostError(sorted(self._lost), f"slave(s) {sorted(self._lost)} do not answer")
        self._in_op = [True] * len(self._chain)
        self._supervisor.reset()
        self._state = BusState.ACTIVE

    def deactivate(self) -> None:
        """Back to SAFE-OP."""
        if self._state in (BusState.ACTIVE, BusState.FAULT):
            self._in_op = [False] * len(self._chain)
            self._state = BusState.INACTIVE

    def close(self) -> None:
        """Everything to INIT."""
        self._in_op = [False] * len(self._chain)
        self._slaves = []
        self._state = BusState.UNCONFIGURED

    def exchange(self) -> tuple[ExchangeResult, int]:
        """One cycle: outputs to the models, the models run one period, their inputs back."""
        if self._state in (BusState.UNCONFIGURED,):
            return ExchangeResult.NOT_ACTIVE, 0
        self.cycles += 1
        dt = self.period_s
        active = self._state in (BusState.ACTIVE, BusState.FAULT)
        if self._drop_frames > 0:
            # The frame never reached the slaves: they run on without new outputs.
            self._drop_frames -= 1
            for k, m in enumerate(self._models):
                self._advance_without_outputs(k, m, dt)
            wkc = 0
        else:
            wkc = 0
            for k, m in enumerate(self._models):
                pos = k + 1
                if pos in self._lost:
                    continue  # a slave that is gone neither answers nor runs for us
                if active and self._in_op[k]:
                    m.apply(self._slaves[k].out_buffer, self._staging[k], dt)
                    self._since_outputs[k] = 0.0
                    wkc += _WKC_PER_SLAVE
                else:
                    self._advance_without_outputs(k, m, dt)
                    wkc += 1
                self._slaves[k].in_buffer[:] = self._staging[k]
            wkc += self._wkc_offset
        for hook in self.after_step:
            hook(dt)
        if not active:
            return ExchangeResult.OK, wkc
        result = self._supervisor.observe(wkc, self.expected_wkc)
        if result is not ExchangeResult.OK:
            self.wkc_errors += 1
        if result is ExchangeResult.BUS_FAULT:
            self._state = BusState.FAULT
        if self._state is BusState.FAULT:
            return ExchangeResult.BUS_FAULT, wkc
        return result, wkc

    def _advance_without_outputs(self, k: int, m: SlaveModel, dt: float) -> None:
        before = self._since_outputs[k]
        self._since_outputs[k] = before + dt
        if before < self.watchdog_s <= self._since_outputs[k] and self._in_op and self._in_op[k]:
            m.watchdog_expired()
        m.hold(self._staging[k], dt)

    def lost_slaves(self) -> list[int]:
        """Positions of slaves that stopped answering."""
        return sorted(self._lost)

    def recover(self) -> bool:
        """After a fault: back to ACTIVE if every slave answers again."""
        if self._state is not BusState.FAULT:
            return self._state is BusState.ACTIVE
        if self._recovery_delay_s > 0.0:
            time.sleep(self._recovery_delay_s)  # what a real network's state changes and reconfiguration take
        if self._lost:
            return False
        for pos in sorted(self._needs_setup):  # a slave that lost power comes back unconfigured
            for step in setup_steps(self._chain[pos - 1], self.following_error_window_counts):
                self.sdo_write(pos, step.index, step.subindex, step.data)
        self._needs_setup.clear()
        self._in_op = [True] * len(self._chain)
        self._supervisor.reset()
        self._state = BusState.ACTIVE
        return True

    def sdo_read(self, position: int, index: int, subindex: int) -> bytes:
        """Read a CoE object of the slave at ``position``."""
        m = self._model(position)
        try:
            return m.sdo_read(index, subindex)
        except SdoAbortError as exc:
            raise BusError(f"slave {position}: {exc}") from exc

    def sdo_write(self, position: int, index: int, subindex: int, data: bytes) -> None:
        """Write a CoE object of the slave at ``position``."""
        m = self._model(position)
        try:
            m.sdo_write(index, subindex, data)
        except SdoAbortError as exc:
            raise BusError(f"slave {position}: {exc}") from exc

    def _model(self, position: int) -> SlaveModel:
        if not 1 <= position <= len(self._models) or position in self._lost:
            raise BusError(f"no slave answers at position {position}")
        return self._models[position - 1]

    # --- fault switches ------------------------------------------------------------------------
    def drop_frames(self, cycles: int) -> None:
        """Lose the next ``cycles`` frames entirely (working counter 0, slaves see no outputs)."""
        self._drop_frames = cycles

    def offset_wkc(self, delta: int) -> None:
        """Add ``delta`` to every returned working counter until set back to 0."""
        self._wkc_offset = delta

    def slow_recovery(self, seconds: float) -> None:
        """Every :meth:`recover` call takes ``seconds`` of wall-clock time (0: as fast as the models)."""
        self._recovery_delay_s = seconds

    def lose_slave(self, position: int) -> None:
        """The slave at ``position`` stops answering (cable pulled, power lost)."""
        self._lost.add(position)

    def restore_slave(self, position: int) -> None:
        """The slave answers again (in PRE-OP, as after a power cycle; :meth:`recover` brings it up)."""
        self._lost.discard(position)
        self._needs_setup.add(position)
        self._models[position - 1].power_cycle()
        if self._in_op:
            self._in_op[position - 1] = False

    def freeze_feedback(self, position: int, frozen: bool = True) -> None:
        """The drive at ``position`` keeps reporting the same position (a dead encoder)."""
        m = self._model(position)
        if not isinstance(m, DriveSlave):
            raise BusError(f"slave {position} is not a drive")
        m.drive.freeze(frozen)

    def displace_drive(self, position: int, counts: int) -> None:
        """The drive at ``position``, disabled, has been moved to ``counts`` (a coast, a released brake)."""
        m = self._model(position)
        if not isinstance(m, DriveSlave):
            raise BusError(f"slave {position} is not a drive")
        m.drive.displace(counts)

    def raise_drive_error(self, position: int, code: int) -> None:
        """The drive at ``position`` faults with error code ``code``."""
        m = self._model(position)
        if not isinstance(m, DriveSlave):
            raise BusError(f"slave {position} is not a drive")
        m.drive.raise_fault(code)

    def stick_input(self, bit: int, value: bool | None) -> None:
        """Stick digital input ``bit`` of the I/O terminal at ``value`` (None frees it)."""
        for m in self._models:
            if isinstance(m, DioSlave):
                m.stick(bit, value)
                return
        raise BusError("the chain has no digital I/O terminal")

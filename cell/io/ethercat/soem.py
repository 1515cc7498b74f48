"""The SOEM backend of the bus protocol: the real open-source EtherCAT master, through ``pysoem``.

This is the only module that imports pysoem. Bring-up follows DESIGN.md §7: ``config_init`` → check the
found slaves against the configured chain (every mismatch at once) → per-slave setup in PRE-OP (the
shared :mod:`cell.io.ethercat.bringup` steps, through pysoem's PRE-OP→SAFE-OP hook) → ``config_map`` → check the
mapped sizes → ``config_dc`` → SAFE-OP → ``dc_sync`` with the cycle period → priming cycles → OP.
Each cycle, :meth:`SoemBus.exchange` copies the outputs into SOEM's IO map, sends, receives, and
copies the inputs back only when the working counter is right, so stale data never looks fresh.
"""

from __future__ import annotations

import logging
import time
import warnings
from collections.abc import Sequence
from typing import Any

import pysoem

from cell.config.schema import CellConfig
from cell.io.ethercat.bringup import setup_steps
from cell.io.ethercat.bus import (
    BusError,
    BusState,
    ExchangeResult,
    LayoutError,
    LayoutMismatch,
    SlaveData,
    SlaveIdentity,
    SlaveLostError,
    WkcSupervisor,
    check_layout,
)
from cell.io.ethercat.slaves import SlaveSpec

log = logging.getLogger("cell.io.ethercat.soem")

_STATE_NAMES = {0: "NONE", 1: "INIT", 2: "PRE-OP", 3: "BOOT", 4: "SAFE-OP", 8: "OP"}
_RECEIVE_TIMEOUT_US = 2000


def state_name(state: int) -> str:
    """AL state as words, with "+ERROR" when the error flag is set."""
    base = _STATE_NAMES.get(state & 0x0F, f"0x{state & 0x0F:X}")
    return base + ("+ERROR" if state & 0x10 else "")


def scan(interface: str) -> list[SlaveIdentity]:
    """The slaves on any EtherCAT network at ``interface`` (a read-only look: INIT/PRE-OP only)."""
    master = pysoem.Master()
    try:
        master.open(interface)
    except Exception as exc:  # pysoem raises ConnectionError or its own errors for a bad interface
        raise BusError(f"cannot open {interface}: {exc}") from exc
    try:
        n = master.config_init()
        if n <= 0:
            return []
        master.read_state()
        return [_identity(k + 1, s) for k, s in enumerate(master.slaves)]
    finally:
        master.close()


def _identity(position: int, slave: Any) -> SlaveIdentity:
    name = slave.name.decode(errors="replace") if isinstance(slave.name, bytes) else str(slave.name)
    return SlaveIdentity(position, name, int(slave.man), int(slave.id), int(slave.rev), state_name(slave.state))


class _NoSlaveError(LayoutError):
    """No slave answered at all: final only if none answers on a fresh bring-up either."""


class _SizeMismatchError(LayoutError):
    """A process-data size differs from the chain's: final only if it stays so on a fresh bring-up."""


class SoemBus:
    """The :class:`cell.io.ethercat.bus.Bus` protocol over a real EtherCAT network (or the emulator)."""

    def __init__(self, interface: str, chain: Sequence[SlaveSpec], period_ns: int, *, bad_wkc_limit: int = 3,
                 following_error_window_counts: int = 30000, priming_cycles: int = 10,
                 state_timeout_s: float = 3.0, watchdog_ms: float | None = None) -> None:
        self.interface = interface
        # how long one exchange waits for its frame (a simulated plant in lockstep may take longer than a wire)
        self.receive_timeout_us = _RECEIVE_TIMEOUT_US
        self._chain = list(chain)
        self.period_ns = period_ns
        self.following_error_window_counts = following_error_window_counts
        self.priming_cycles = priming_cycles
        self.state_timeout_s = state_timeout_s
        self.watchdog_ms = watchdog_ms
        self.no_slave_pause_s = 0.3  # before a bring-up that found no slave starts again
        self._master: Any = None
        self._state = BusState.UNCONFIGURED
        self._slaves: list[SlaveData] = []
        self._supervisor = WkcSupervisor(bad_wkc_limit)
        self._expected = 0
        self._expected_inputs = 0
        self._setup_errors: list[str] = []
        self.cycles = 0
        self.wkc_errors = 0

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
        """What SOEM computed from the mapping (outputs × 2 + inputs)."""
        return self._expected

    def configure(self, attempts: int = 3) -> list[SlaveIdentity]:
        """Find, check, set up, map and synchronise the network; SAFE-OP.

        A mailbox exchange that fails on the wire (a lost or late frame during the PRE-OP set-up) makes
        the whole bring-up start again, up to ``attempts`` times. So does a process-data size that differs
        from the chain's: SOEM reads the PDO assignment back over the mailbox and a late reply there
        silently shortens the mapping. So does a network where no slave answers at all (a link that is
        still coming up), after a short pause. Any other layout mismatch (identity, count) is final at once.
        """
        if self._state is not BusState.UNCONFIGURED:
            raise BusError(f"configure() needs an unconfigured bus, this one is {self._state.value}")
        for attempt in range(1, attempts + 1):
            try:
                return self._configure_once()
            except _SizeMismatchError as exc:
                if attempt == attempts:
                    raise LayoutError(exc.mismatches) from None
                log.warning("bring-up attempt %d read a process-data size that differs from the chain "
                            "(%s); starting again", attempt, "; ".join(str(m) for m in exc.mismatches))
            except _NoSlaveError as exc:
                if attempt == attempts:
                    raise LayoutError(exc.mismatches) from None
                log.warning("bring-up attempt %d: no slave answered on %s; starting again", attempt,
                            self.interface)
                time.sleep(self.no_slave_pause_s)
            except LayoutError:
                raise
            except (BusError, pysoem.WkcError, pysoem.PacketError, pysoem.MailboxError) as exc:
                if attempt == attempts:
                    if isinstance(exc, BusError):
                        raise
                    raise BusError(f"bring-up failed on the wire: {type(exc).__name__} {exc}") from exc
                log.warning("bring-up attempt %d failed (%s: %s); starting again", attempt,
                            type(exc).__name__, exc)
        raise BusError("bring-up was not attempted")  # attempts < 1

    def _configure_once(self) -> list[SlaveIdentity]:
        master = pysoem.Master()
        try:
            master.open(self.interface)
        except Exception as exc:
            raise BusError(f"cannot open network interface {self.interface}: {exc}") from exc
        self._master = master
        try:
            found = self._configure(master)
        except BaseException:
            self._master = None
            master.close()
            raise
        self._state = BusState.INACTIVE
        return found

    def _configure(self, master: Any) -> list[SlaveIdentity]:
        n = master.config_init()
        found = [_identity(k + 1, s) for k, s in enumerate(master.slaves)] if n > 0 else []
        mismatches = check_layout(self._chain, found)
        if mismatches:
            raise (_NoSlaveError if not found and self._chain else LayoutError)(mismatches)
        self._setup_errors = []
        for k, slave in enumerate(master.slaves):
            slave.config_func = self._setup_hook(k)
        try:
            master.config_map()
        except pysoem.ConfigMapError as exc:
            raise BusError(f"mapping failed: {'; '.join(str(e) for e in exc.error_list)}") from exc
        if self._setup_errors:
            raise BusError("PRE-OP set-up failed:\n  - " + "\n  - ".join(self._setup_errors))
        size_errors = []
        for k, (spec, slave) in enumerate(zip(self._chain, master.slaves, strict=True)):
            o, i = len(slave.output), len(slave.input)
            if (o, i) != (spec.output_bytes, spec.input_bytes):
                size_errors.append(LayoutMismatch(k + 1, "process data size",
                                                  f"{spec.output_bytes} out / {spec.input_bytes} in bytes",
                                                  f"{o} out / {i} in bytes"))
        if size_errors:
            raise _SizeMismatchError(size_errors)
        if self.watchdog_ms is not None:
            for slave in master.slaves:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # "differs due to resolution": 0.1 ms steps are fine
                    slave.set_watchdog("processdata", self.watchdog_ms)
        master.config_dc()
        if master.state_check(pysoem.SAFEOP_STATE, int(self.state_timeout_s * 1e6)) != pysoem.SAFEOP_STATE:
            master.read_state()
            raise BusError("slaves did not reach SAFE-OP: " + self._describe_states())
        for spec, slave in zip(self._chain, master.slaves, strict=True):
            if spec.has_dc:
                slave.dc_sync(True, self.period_ns)
        self._expected = int(master.expected_wkc)
        self._expected_inputs = sum(1 for spec in self._chain if spec.input_bytes)
        self._slaves = [SlaveData.allocate(spec, k + 1) for k, spec in enumerate(self._chain)]
        return found

    def _setup_hook(self, index: int) -> Any:
        spec = self._chain[index]
        steps = setup_steps(spec, self.following_error_window_counts)

        def hook(_slave_index: int) -> None:  # pysoem passes the 0-based index; ours is bound already
            slave = self._master.slaves[index]
            for step in steps:
                try:
                    slave.sdo_write(step.index, step.subindex, step.data)
                except pysoem.SdoError as exc:
                    self._setup_errors.append(f"slave {index + 1}: {step.why} (0x{step.index:04X}:"
                                              f"{step.subindex:02X}) aborted with 0x{exc.abort_code:08X} "
                                              f"({exc.desc})")
                    return

        return hook

    def _describe_states(self) -> str:
        parts = []
        for k, s in enumerate(self._master.slaves):
            parts.append(f"slave {k + 1} {state_name(s.state)} (AL status 0x{s.al_status:04X})")
        return ", ".join(parts)

    def activate(self) -> None:
        """Prime the outputs in SAFE-OP, then bring every slave to OP."""
        if self._state is not BusState.INACTIVE:
            raise BusError(f"activate() needs an inactive bus, this one is {self._state.value}")
        m = self._master
        for _ in range(self.priming_cycles):
            self._raw_exchange()
        m.state = pysoem.OP_STATE
        m.write_state()
        deadline = time.monotonic() + self.state_timeout_s
        while time.monotonic() < deadline:
            self._raw_exchange()
            if m.state_check(pysoem.OP_STATE, 1000) == pysoem.OP_STATE:
                self._supervisor.reset()
                self._state = BusState.ACTIVE
                return
        m.read_state()
        raise BusError("slaves did not reach OP: " + self._describe_states())

    def _raw_exchange(self, release_gil: bool = False) -> int:
        m = self._master
        for sd, slave in zip(self._slaves, m.slaves, strict=True):
            slave.output = bytes(sd.out_buffer)
        m.send_processdata()
        wkc = int(m.receive_processdata(self.receive_timeout_us, release_gil=release_gil))
        # In SAFE-OP the slaves take no outputs, so a good cycle counts only the reads of the inputs.
        good = self._expected if self._state is not BusState.INACTIVE else self._expected_inputs
        if wkc == good:
            for sd, slave in zip(self._slaves, m.slaves, strict=True):
                sd.in_buffer[:] = slave.input
        return wkc

    def exchange(self) -> tuple[ExchangeResult, int]:
        """One cycle over the wire; never raises."""
        if self._state in (BusState.UNCONFIGURED,) or self._master is None:
            return ExchangeResult.NOT_ACTIVE, 0
        self.cycles += 1
        try:
            wkc = self._raw_exchange()
        except Exception:
            wkc = -1
        if self._state is BusState.INACTIVE:
            return ExchangeResult.OK, wkc
        result = self._supervisor.observe(wkc, self._expected)
        if result is not ExchangeResult.OK:
            self.wkc_errors += 1
        if result is ExchangeResult.BUS_FAULT:
            self._state = BusState.FAULT
        if self._state is BusState.FAULT:
            return ExchangeResult.BUS_FAULT, wkc
        return result, wkc

    def deactivate(self) -> None:
        """Back to SAFE-OP."""
        if self._state in (BusState.ACTIVE, BusState.FAULT):
            self._master.state = pysoem.SAFEOP_STATE
            self._master.write_state()
            self._state = BusState.INACTIVE

    def lost_slaves(self) -> list[int]:
        """Positions whose slave is not in OP (or does not answer at all)."""
        if self._master is None:
            return []
        self._master.read_state()
        want = pysoem.OP_STATE if self._state in (BusState.ACTIVE, BusState.FAULT) else pysoem.SAFEOP_STATE
        return [k + 1 for k, s in enumerate(self._master.slaves) if s.state != want]

    def recover(self) -> bool:
        """Bring slaves that left OP back: acknowledge errors, reconfigure power-cycled ones, OP again.

        The cell calls it from the bus supervisor's thread (:mod:`cell.io.ethercat.supervisor`), which holds the bus
        meanwhile. pysoem keeps the GIL inside its calls, stopping the cycle's thread for as long as a call
        lasts: so no call here waits long. A state is awaited by polls of one frame each with sleeps between
        (not ``state_check``, which spins with the GIL held until its timeout), and process data is received
        with the GIL released.
        """
        if self._state is not BusState.FAULT:
            return self._state is BusState.ACTIVE
        m = self._master
        lost = self.lost_slaves()
        for pos in lost:
            slave = m.slaves[pos - 1]
            state = slave.state
            if state == pysoem.NONE_STATE:
                if slave.recover() <= 0:
                    return False
                slave.reconfig()
            elif state & 0x10:
                slave.state = (state & 0x0F) | 0x10  # acknowledge the error
                slave.write_state()
            if not self._await_state(slave, pysoem.SAFEOP_STATE, 0.2):
                slave.state = pysoem.SAFEOP_STATE
                slave.write_state()
            slave.state = pysoem.OP_STATE
            slave.write_state()
        deadline = time.monotonic() + self.state_timeout_s
        while time.monotonic() < deadline:
            wkc = self._raw_exchange(release_gil=True)
            if wkc == self._expected and not self.lost_slaves():
                self._supervisor.reset()
                self._state = BusState.ACTIVE
                return True
            time.sleep(self.period_ns * 1e-9)
        return False

    def _await_state(self, slave: Any, state: int, timeout_s: float, poll_s: float = 0.002) -> bool:
        """Whether ``slave`` reaches ``state`` within ``timeout_s``: one state read per poll, asleep between."""
        deadline = time.monotonic() + timeout_s
        while True:
            self._master.read_state()
            if slave.state == state:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(poll_s)

    def sdo_read(self, position: int, index: int, subindex: int) -> bytes:
        """Read a CoE object (outside the cycle)."""
        slave = self._slave(position)
        try:
            return bytes(slave.sdo_read(index, subindex))
        except pysoem.SdoError as exc:
            raise BusError(f"slave {position}: SDO 0x{index:04X}:{subindex:02X} aborted with "
                           f"0x{exc.abort_code:08X} ({exc.desc})") from exc
        except (pysoem.WkcError, pysoem.PacketError, pysoem.MailboxError) as exc:
            raise BusError(f"slave {position}: SDO 0x{index:04X}:{subindex:02X} failed: {exc}") from exc

    def sdo_write(self, position: int, index: int, subindex: int, data: bytes) -> None:
        """Write a CoE object (outside the cycle)."""
        slave = self._slave(position)
        try:
            slave.sdo_write(index, subindex, bytes(data))
        except pysoem.SdoError as exc:
            raise BusError(f"slave {position}: SDO 0x{index:04X}:{subindex:02X} aborted with "
                           f"0x{exc.abort_code:08X} ({exc.desc})") from exc
        except (pysoem.WkcError, pysoem.PacketError, pysoem.MailboxError) as exc:
            raise BusError(f"slave {position}: SDO 0x{index:04X}:{subindex:02X} failed: {exc}") from exc

    def _slave(self, position: int) -> Any:
        if self._master is None or not 1 <= position <= len(self._master.slaves):
            raise BusError(f"no slave at position {position}")
        return self._master.slaves[position - 1]

    def close(self) -> None:
        """Slaves to INIT, interface released."""
        if self._master is not None:
            try:
                self._master.state = pysoem.INIT_STATE
                self._master.write_state()
            finally:
                self._master.close()
                self._master = None
        self._slaves = []
        self._state = BusState.UNCONFIGURED

    def require_no_lost(self) -> None:
        """Raise :class:`SlaveLostError` naming the slaves not in the bus's state."""
        lost = self.lost_slaves()
        if lost:
            raise SlaveLostError(lost, "slave(s) not in the expected state: " + self._describe_states())


def soem_bus_for(cfg: CellConfig, interface: str | None = None) -> SoemBus:
    """The SOEM bus for the configured chain, cycle and bring-up settings (``interface`` overrides the config's)."""
    from cell.io.ethercat.slaves import chain_specs

    e = cfg.ethercat
    return SoemBus(interface or e.interface, chain_specs(cfg), cfg.cycle.period_ns,
                   bad_wkc_limit=cfg.cycle.bad_wkc_limit,
                   following_error_window_counts=cfg.robot.drive.following_error_window_counts,
                   priming_cycles=e.priming_cycles, state_timeout_s=e.state_timeout_s, watchdog_ms=e.watchdog_ms)

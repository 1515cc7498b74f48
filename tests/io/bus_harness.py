"""One harness over both bus backends, so the same contract tests run against each.

* ``fake``: the in-process :class:`~cell.io.ethercat.fake.fake_bus.FakeBus`, stepped in lockstep (no sleeping).
* ``emulated``: the real SOEM master (pysoem) on one end of a veth pair, the slave emulator in a network
  namespace on the other. Needs root, as CI runs. The bring-up runs on the wall clock (SOEM's own
  timeouts); from the first cycle on, the slaves run in lockstep: each cycle first tells the emulator to run
  its slaves one period (``tick`` on its control socket), then exchanges real frames, and the master waits
  up to ``LOCKSTEP_RECEIVE_TIMEOUT_US`` for each reply. So the slaves' clock (drive motion, the belt, the
  vacuum, the process-data watchdog) counts cycles, not wall time, and a stall of this shared VM (a
  preempted master, a hypervisor pause) delays a cycle without losing its frame: the contract's outcomes are
  the same on every run, as on the fake bus. How the bus keeps time at 1 kHz is measured elsewhere
  (``tests/sim/ethercat/test_soem_end_to_end.py``, ``cell bench bus``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

from cell.config import CellConfig
from cell.io.cell_io import CellIo, attach_cell_io
from cell.io.ethercat.bus import Bus, ExchangeResult
from cell.io.ethercat.fake.chain import build_fake_bus
from cell.io.ethercat.fake.fake_bus import FakeBus
from cell.io.ethercat.fake.slave_models import DioSlave, EncoderSlave

# How long a lockstep cycle waits for its frame: a lost frame (a fault switch) costs this much wall time; a
# stall shorter than this costs nothing.
LOCKSTEP_RECEIVE_TIMEOUT_US = 100_000


@dataclass
class Harness:
    """A configured-but-not-yet-activated bus plus the fault switches of its backend."""

    kind: str
    cfg: CellConfig
    bus: Bus
    fake: FakeBus | None = None
    net: object | None = None
    results: list[ExchangeResult] = field(default_factory=list)
    lockstep: bool = False

    def bring_up(self) -> CellIo:
        """configure → activate → handles."""
        self.bus.configure()
        self.bus.activate()
        return attach_cell_io(self.cfg, self.bus)

    def cycle(self, io: CellIo | None, n: int = 1) -> list[tuple[ExchangeResult, int]]:
        """Run ``n`` cycles: write handles, (emulated: the slaves one period), exchange, read handles."""
        out = []
        for _ in range(n):
            if io is not None:
                io.write()
            self.tick()
            r = self.bus.exchange()
            out.append(r)
            self.results.append(r[0])
            if io is not None:
                io.read()
        return out

    def tick(self) -> None:
        """Emulated: the slaves run one period (the first call switches the emulator to lockstep); fake: nothing,
        the fake bus runs its models inside ``exchange``."""
        if self.fake is not None:
            return
        if not self.lockstep:
            self._send(cmd="lockstep", on=True)
            self.bus.receive_timeout_us = LOCKSTEP_RECEIVE_TIMEOUT_US  # type: ignore[attr-defined]
            self.lockstep = True
        self._send(cmd="tick", n=1)

    # --- fault switches, one meaning on both backends -------------------------------------------
    def _send(self, **msg: object) -> None:
        assert self.net is not None
        self.net.send(**msg)  # type: ignore[attr-defined]

    def drop_frames(self, n: int) -> None:
        if self.fake is not None:
            self.fake.drop_frames(n)
        else:
            self._send(cmd="drop", frames=n)

    def drive_fault(self, position: int, code: int) -> None:
        if self.fake is not None:
            self.fake.raise_drive_error(position, code)
        else:
            self._send(cmd="drive_fault", position=position, code=code)

    def remove_last_slave(self) -> int:
        """Disconnect the last slave of the chain; returns its position."""
        pos = len(self.cfg.ethercat.chain)
        if self.fake is not None:
            self.fake.lose_slave(pos)
        else:
            self._send(cmd="remove", position=pos)
        return pos

    def reconnect(self) -> None:
        if self.fake is not None:
            for pos in self.fake.lost_slaves():
                self.fake.restore_slave(pos)
        else:
            self._send(cmd="reconnect")

    def set_belt_speed(self, speed_mm_s: float) -> None:
        if self.fake is not None:
            for m in self.fake.models:
                if isinstance(m, EncoderSlave):
                    m.speed_mm_s = speed_mm_s
        else:
            self._send(cmd="belt", speed_mm_s=speed_mm_s)

    def seal(self, on: bool) -> None:
        if self.fake is not None:
            for m in self.fake.models:
                if isinstance(m, DioSlave):
                    m.wiring.item_sealed = on
        else:
            self._send(cmd="seal", on=on)

    def stick(self, bit: int, value: bool | None) -> None:
        if self.fake is not None:
            self.fake.stick_input(bit, value)
        else:
            self._send(cmd="stick", bit=bit, value=value)

    def freeze(self, position: int) -> None:
        if self.fake is not None:
            self.fake.freeze_feedback(position)
        else:
            self._send(cmd="freeze", position=position, on=True)


@contextmanager
def make_harness(kind: str, cfg: CellConfig | None = None) -> Iterator[Harness]:
    """A harness of ``kind`` ("fake" or "emulated"); everything it made is removed on exit.

    The contract tests are not about the process-data watchdog (its own tests are): they set it to 500 ms,
    since this VM now and then stalls a process for over 100 ms, which would trip it mid-test.
    """
    if cfg is None:
        base = CellConfig()
        cfg = dataclasses.replace(base, ethercat=dataclasses.replace(base.ethercat, watchdog_ms=500.0))
    if kind == "fake":
        fake = build_fake_bus(cfg)
        h = Harness(kind, cfg, fake, fake=fake)
        try:
            yield h
        finally:
            fake.close()
        return
    from cell.io.ethercat.soem import soem_bus_for
    from cell.sim.ethercat.netns import MASTER_IF, EmulatedNetwork

    with EmulatedNetwork() as net:
        bus = soem_bus_for(cfg, MASTER_IF)
        h = Harness(kind, cfg, bus, net=net)
        try:
            yield h
        finally:
            bus.close()

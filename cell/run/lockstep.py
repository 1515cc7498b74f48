"""Wiring of the whole cell, the CLI layer's part: it may import every package (DESIGN.md §2).

:class:`LockstepCell`: the real controller (executive, state machine, drive handles) on the fake bus with the
kinematic plant, one simulated clock, no sleeping — for scenario tests, `cell bench cycle` and runs
without a network namespace.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence

from cell.config import CellConfig
from cell.cyclic.clock import LockstepClock
from cell.io.commands import CommandSource
from cell.io.ethercat.fake.chain import build_fake_bus
from cell.io.links.endpoint import StatusEndpoint
from cell.io.links.jobs import FakeJobQueue
from cell.run.assemble import build_controller, home_counts
from cell.sim.lockstep import Device, LockstepPlant
from cell.states.ledger import Outcome
from cell.states.planner import Planner


class LockstepCell:
    """Everything of the cell but the hardware, stepped one period at a time.

    The controller is :func:`cell.run.assemble.build_controller`'s, on the fake bus (whose steps move the
    kinematic plant) and a :class:`~cell.cyclic.clock.LockstepClock`; the robot starts where
    :func:`~cell.run.assemble.home_counts` puts it, zero offsets included.
    """

    def __init__(self, devices: Sequence[Device] = (), cfg: CellConfig | None = None, belt_speed_mm_s: float = 350.0,
                 queue_capacity: int = 64, endpoint: StatusEndpoint | None = None,
                 commands: Sequence[CommandSource] = (), planner: Planner | None = None) -> None:
        self.cfg = cfg = cfg or CellConfig()
        self.bus = build_fake_bus(cfg, home_counts(cfg))
        self.bus.configure()
        self.bus.activate()
        self.queue = FakeJobQueue(queue_capacity)
        self.plant = LockstepPlant(cfg, self.bus, self.queue, list(devices), belt_speed_mm_s)
        self.clock = LockstepClock(0)
        parts = build_controller(cfg, self.bus, self.queue, clock=self.clock, commands=commands, endpoint=endpoint,
                                 belt_speed=self.plant.set_belt_speed, planner=planner)
        self.parts = parts
        self.io = parts.io
        self.tracker = parts.tracker
        self.machine = parts.machine
        self.machines = parts.machines
        self.controller = parts.controller
        self.executive = parts.executive
        self._thread: threading.Thread | None = None
        self._running = False

    @property
    def state(self) -> str:
        return self.machine.state

    @property
    def states_seen(self) -> list[str]:
        """Every state entered, in order (from the machine's own event log)."""
        return ["homing"] + [s for _, s in self.machine.events]

    def run(self, seconds: float) -> None:
        """Run the cell for ``seconds`` of simulated time."""
        self.executive.run(round(seconds / self.cfg.cycle.period_s), freeze_gc=False)

    def run_until(self, done: Callable[[], bool], max_seconds: float, step_s: float = 0.01) -> bool:
        """Run until ``done()`` (checked every ``step_s``) or ``max_seconds``; True if it became done."""
        t = 0.0
        while t < max_seconds:
            if done():
                return True
            self.run(step_s)
            t += step_s
        return done()

    def start_paced(self, speed: float = 1.0, step_s: float = 0.01) -> None:
        """Run in a background thread, ``speed`` simulated seconds per wall second (for the HMI and its tests).

        The thread steps ``step_s`` of simulated time, then sleeps until wall time catches up.
        """
        if self._thread is not None:
            return
        self._running = True

        def loop() -> None:
            t0 = time.monotonic()
            sim = 0.0
            while self._running:
                self.run(step_s)
                sim += step_s
                delay = t0 + sim / speed - time.monotonic()
                if delay > 0:
                    time.sleep(delay)

        self._thread = threading.Thread(target=loop, name="lockstep-cell", daemon=True)
        self._thread.start()

    def stop_paced(self) -> None:
        """Stop the background thread."""
        self._running = False
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None

    def picked(self) -> list[int]:
        """The devices picked, by every robot (upstream robot's first)."""
        return [e.device_id for m in self.machines for e in m.ledger if e.outcome is Outcome.PICKED]

    def missed(self) -> dict[int, str]:
        """The devices whose jobs ended missed (passes on a line are not misses), with the reason."""
        return {e.device_id: e.reason.value for m in self.machines for e in m.ledger
                if e.outcome is Outcome.MISSED and e.reason is not None}

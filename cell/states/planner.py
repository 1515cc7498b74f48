"""Planning the moving moves away from the beat.

Planning an approach or a place takes milliseconds; the cycle has one. The state machine therefore asks a
:class:`Planner` for a plan (``submit``) and looks for the answer in later ticks (``poll``), going on with
what it was doing meanwhile. Two planners behind the same protocol:

* :class:`InlinePlanner` plans at ``submit`` and answers at the next ``poll``: deterministic, for lockstep
  runs and tests (the planning time then falls into one tick).
* :class:`ProcessPlanner` plans in a separate process (its own interpreter, so it never holds the
  controller's GIL), for real-time runs; ``poll`` is a non-blocking look at a pipe. Its worker says when it
  is ready (imports done, one plan made), so start-up waits for it off the beat rather than the first job's
  admission timing out. It runs at a real-time priority, below the cycle's and the plant's hardware and
  above the vision worker, on every CPU (on the cycle's only while the cycle sleeps). It answers the
  requests a robot waits on (an approach, a place move) before the background refinements of a seal
  deadline (``background``), which on a line of robots would otherwise queue ahead of another robot's
  admission.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Protocol, Self

import numpy as np

from cell.config.schema import CellConfig
from cell.motion import JointLimits, MotionSettings, PlannedMove, PlanStatus, plan_approach, plan_place


@dataclass(frozen=True)
class PlanRequest:
    """One move to plan: ``approach`` from rest at ``start`` to the hover point ``target`` (as it is at the
    time of the request, moving at ``speed_mm_s``), or ``place`` from ``start`` (moving) to rest at ``target``."""

    kind: str
    start_mm: tuple[float, float, float]
    target_mm: tuple[float, float, float]
    speed_mm_s: float
    background: bool = False  # nobody waits on it (a refinement): answered after every waiting request


class Planner(Protocol):
    """Plans requested in the cycle, answered later."""

    def submit(self, request: PlanRequest) -> int:
        """Queue a request; returns its ticket (never blocks)."""
        ...

    def poll(self, ticket: int) -> PlannedMove | None:
        """The plan for ``ticket`` once it is ready, else None (never blocks)."""
        ...

    def close(self) -> None:
        """Release what the planner holds."""
        ...


def _plan(settings: MotionSettings, full: JointLimits, min_match_s: float, req: PlanRequest) -> PlannedMove:
    start = np.asarray(req.start_mm, dtype=np.float64)
    target = np.asarray(req.target_mm, dtype=np.float64)
    if req.kind == "approach":
        return plan_approach(settings, full, start, target, req.speed_mm_s, min_match_s)
    if req.kind == "place":
        return plan_place(settings, full, start, target, req.speed_mm_s, min_match_s)
    return PlannedMove(PlanStatus.UNREACHABLE, detail=f"unknown move {req.kind!r}")


def _limits(cfg: CellConfig) -> JointLimits:
    lim = cfg.robot.limits
    return JointLimits.uniform(lim.velocity_rad_s, lim.acceleration_rad_s2, lim.jerk_rad_s3)


class InlinePlanner:
    """Plans at once; the answer is there at the next poll."""

    def __init__(self, cfg: CellConfig) -> None:
        self.settings = MotionSettings.from_config(cfg)
        self.full = _limits(cfg)
        self.min_match_s = cfg.pick.speed_match_min_s
        self._next = 1
        self._done: dict[int, PlannedMove] = {}

    def submit(self, request: PlanRequest) -> int:
        """Plan now."""
        ticket = self._next
        self._next += 1
        self._done[ticket] = _plan(self.settings, self.full, self.min_match_s, request)
        return ticket

    def poll(self, ticket: int) -> PlannedMove | None:
        """The plan (once)."""
        return self._done.pop(ticket, None)

    def close(self) -> None:
        """Nothing to release."""
        self._done.clear()


def _worker(cfg: CellConfig, conn: Connection, priority: int) -> None:
    import os

    warnings: list[str] = []
    if priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except OSError as exc:
            warnings.append(f"SCHED_FIFO priority {priority} refused: {exc}")
    settings = MotionSettings.from_config(cfg)
    full = _limits(cfg)
    home = cfg.layout.home_robot_mm
    _plan(settings, full, cfg.pick.speed_match_min_s, PlanRequest("place", home, home, 0.0))  # warm
    conn.send(("ready", warnings))
    waiting: list[tuple[int, PlanRequest]] = []
    while True:
        # Everything that has arrived, then the oldest request a robot waits on before any refinement.
        try:
            while not waiting or conn.poll():
                msg = conn.recv()
                if msg is None:
                    return
                waiting.append(msg)
        except EOFError:
            return
        k = next((i for i, (_t, r) in enumerate(waiting) if not r.background), 0)
        ticket, req = waiting.pop(k)
        conn.send((ticket, _plan(settings, full, cfg.pick.speed_match_min_s, req)))


class PlannerStartError(RuntimeError):
    """The planner's worker did not start."""


class ProcessPlanner:
    """Plans in a worker process; requests and answers travel over a pipe.

    ``priority`` (SCHED_FIFO, 0: ordinary) is the worker's; a refusal is a warning in :attr:`warnings` once it
    is ready (:meth:`wait_ready`), never an error.
    """

    def __init__(self, cfg: CellConfig, *, priority: int = 0) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=_worker, args=(cfg, child, priority), daemon=True,
                                 name="cell-planner")
        self._proc.start()
        child.close()
        self._next = 1
        self._done: dict[int, PlannedMove] = {}
        self.ready = False
        self.warnings: list[str] = []

    @classmethod
    def started(cls, cfg: CellConfig, timeout_s: float = 60.0) -> Self:
        """A planner whose worker is ready, at ``[cycle] planner_priority`` on every CPU (below the cycle's
        priority it takes the cycle's CPU only while the cycle sleeps). Blocks until ready (start-up only);
        :class:`PlannerStartError` when the worker is not ready within ``timeout_s``."""
        planner = cls(cfg, priority=cfg.cycle.planner_priority)
        if not planner.wait_ready(timeout_s):
            planner.close()
            raise PlannerStartError(f"the motion planner's process was not ready within {timeout_s:.0f} s")
        return planner

    def wait_ready(self, timeout_s: float) -> bool:
        """Block (at start-up, never in the cycle) until the worker has said it is ready; False when it has
        not within ``timeout_s`` or has died."""
        import time

        end = time.monotonic() + timeout_s
        while not self.ready:
            left = end - time.monotonic()
            if left <= 0 or not self._proc.is_alive():
                return False
            if self._conn.poll(min(left, 0.1)):
                self._take(self._conn.recv())
        return True

    def _take(self, msg: tuple[object, object]) -> None:
        tag, body = msg
        if tag == "ready":
            self.ready = True
            self.warnings = [str(w) for w in body]  # type: ignore[attr-defined]
        elif isinstance(tag, int) and isinstance(body, PlannedMove):
            self._done[tag] = body
            while len(self._done) > 256:  # answers nobody collects (their admission timed out)
                del self._done[next(iter(self._done))]

    def submit(self, request: PlanRequest) -> int:
        """Send the request to the worker."""
        ticket = self._next
        self._next += 1
        self._conn.send((ticket, request))
        return ticket

    def poll(self, ticket: int) -> PlannedMove | None:
        """Collect answers that arrived; the one for ``ticket`` if it is among them."""
        while self._conn.poll():
            self._take(self._conn.recv())
        return self._done.pop(ticket, None)

    def close(self) -> None:
        """Stop the worker."""
        with contextlib.suppress(BrokenPipeError, OSError):
            self._conn.send(None)
        self._proc.join(timeout=2)
        if self._proc.is_alive():
            self._proc.terminate()
        self._conn.close()

"""Planning the moving moves away from the beat.

Planning an approach or a place takes milliseconds; the cycle has one. The state machine therefore asks a
:class:`Planner` for a plan (``submit``) and looks for the answer in later ticks (``poll``), going on with
what it was doing meanwhile. Two planners behind the same protocol:

* :class:`InlinePlanner` plans at ``submit`` and answers at the next ``poll``: deterministic, for lockstep
  runs and tests (the planning time then falls into one tick).
* :class:`ProcessPlanner` plans in a separate process (its own interpreter, so it never holds the
  controller's GIL), for real-time runs; ``poll`` is a non-blocking look at a pipe.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Protocol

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


def _worker(cfg: CellConfig, conn: Connection) -> None:
    settings = MotionSettings.from_config(cfg)
    full = _limits(cfg)
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        ticket, req = msg
        conn.send((ticket, _plan(settings, full, cfg.pick.speed_match_min_s, req)))


class ProcessPlanner:
    """Plans in a worker process; requests and answers travel over a pipe."""

    def __init__(self, cfg: CellConfig) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=_worker, args=(cfg, child), daemon=True, name="cell-planner")
        self._proc.start()
        child.close()
        self._next = 1
        self._done: dict[int, PlannedMove] = {}

    def submit(self, request: PlanRequest) -> int:
        """Send the request to the worker."""
        ticket = self._next
        self._next += 1
        self._conn.send((ticket, request))
        return ticket

    def poll(self, ticket: int) -> PlannedMove | None:
        """Collect answers that arrived; the one for ``ticket`` if it is among them."""
        while self._conn.poll():
            t, profile = self._conn.recv()
            self._done[t] = profile
        return self._done.pop(ticket, None)

    def close(self) -> None:
        """Stop the worker."""
        with contextlib.suppress(BrokenPipeError, OSError):
            self._conn.send(None)
        self._proc.join(timeout=2)
        if self._proc.is_alive():
            self._proc.terminate()
        self._conn.close()

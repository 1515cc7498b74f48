"""Several robots on one belt: how they share its jobs (docs/decisions/0029-robot-line.md).

Every job goes first to the most upstream robot: its device reaches that robot first, so that robot can meet it
soonest. A robot that cannot take a job in time (already past its window, too close behind its previous pick,
out of its reach, not sealed, or the robot stopped or paused) passes it to the next robot downstream through a
:class:`Handoff`, and its ledger says so with the reason; the last robot's misses are the line's misses. A job
is in one robot's hands at a time, so no two robots ever plan the same device.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

from cell.io.links.jobs import Job
from cell.states.names import State

S = State


class Handoff:
    """The jobs one robot passed on, waiting for the next robot downstream: a
    :class:`~cell.io.links.jobs.JobSource` that never overflows."""

    def __init__(self) -> None:
        self._jobs: deque[Job] = deque()

    def push(self, job: Job) -> None:
        """A job passed on (the upstream robot's ledger has said why)."""
        self._jobs.append(job)

    def pop(self) -> Job | None:
        """The oldest job passed on, or None."""
        return self._jobs.popleft() if self._jobs else None

    @property
    def overflows(self) -> int:
        """Always 0: a handoff holds every job it is given."""
        return 0

    def __len__(self) -> int:
        return len(self._jobs)


_SEVERITY = (S.ESTOP, S.FAULT, S.HOMING, S.PAUSED)


def line_state(states: Sequence[str]) -> str:
    """The line's state from its robots' (upstream first): the most severe of e-stop, fault, homing and
    paused that any robot is in, else the first robot's that is picking, else idle. One robot: its state."""
    if len(states) == 1:
        return states[0]
    for s in _SEVERITY:  # no allocation: the controller asks every cycle
        if s in states:
            return s
    for state in states:
        if state != S.IDLE:
            return state
    return S.IDLE

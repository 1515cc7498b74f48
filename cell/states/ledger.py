"""The ledger: how every job ended (picked, or missed with a reason), and the counters the status shows.

Every job the controller takes ends in exactly one :class:`LedgerEntry` of one robot's ledger that says
picked or missed; on a line of several robots (decision 0029) it may before that have been *passed* by the
robots upstream, each pass one entry of that robot's ledger with the reason it could not take the job.
:meth:`Ledger.record` is the only way in, so the entries and the counters never disagree.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass, field

from cell.io.links.jobs import Job


class Outcome(enum.Enum):
    """How a job ended."""

    PICKED = "picked"
    MISSED = "missed"
    PASSED = "passed"  # left to the next robot downstream, with the reason this one could not take it


class MissReason(enum.Enum):
    """Why a job was not picked."""

    OUT_OF_REACH = "out of reach"
    TOO_CLOSE = "too close to the previous"
    ALREADY_PAST = "already past"
    VACUUM_NEVER_SEALED = "vacuum never sealed"
    SEAL_OUT_OF_REACH = "not sealed before the reach's end"  # a later seal would leave no place move
    GRIP_LOST = "grip lost"
    FAULT = "fault"
    ESTOP = "e-stop"
    PAUSED = "paused"  # the robot was paused (a line's robot passes its jobs on meanwhile)
    PLANNER_LATE = "planner late"  # the planner did not answer the job's admission in time (a loaded host)


PASSABLE = frozenset({MissReason.OUT_OF_REACH, MissReason.TOO_CLOSE, MissReason.ALREADY_PAST,
                      MissReason.VACUUM_NEVER_SEALED, MissReason.SEAL_OUT_OF_REACH, MissReason.FAULT,
                      MissReason.ESTOP, MissReason.PAUSED, MissReason.PLANNER_LATE})
"""The reasons after which the device still rides the belt, so that a robot downstream may take it (a grip
lost on the way to the bin leaves the device anywhere: that one ends where it happened)."""


@dataclass(frozen=True)
class LedgerEntry:
    """One job's end."""

    job_id: int
    device_id: int
    outcome: Outcome
    reason: MissReason | None
    t_ns: int
    grip_error_mm: float | None = None  # cup centre vs measured device centre at the grip
    robot: int = 0  # which robot's ledger (0: the upstream one)


@dataclass
class Counters:
    """For the status snapshot and the run report."""

    jobs_seen: int = 0
    picked: int = 0
    missed: dict[str, int] = field(default_factory=dict)
    passed: dict[str, int] = field(default_factory=dict)  # jobs left to the robots downstream, by reason


class Ledger:
    """The entries in the order the jobs ended, and the counters over them.

    ``robot`` numbers the robot whose ledger this is; ``pass_on``, where a robot downstream exists, takes a job
    this robot misses for a :data:`PASSABLE` reason while its device is still on the belt (the entry then says
    passed).
    """

    def __init__(self, robot: int = 0, pass_on: Callable[[Job], None] | None = None) -> None:
        self.robot = robot
        self.pass_on = pass_on
        self.entries: list[LedgerEntry] = []
        self.counters = Counters()

    def seen(self) -> None:
        """One more job taken from the queue."""
        self.counters.jobs_seen += 1

    def record(self, job: Job, outcome: Outcome, reason: MissReason | None, t_ns: int,
               grip_error_mm: float | None = None) -> None:
        """``job`` ended at ``t_ns``: one entry, and the counters follow (a miss under its reason's text)."""
        self.entries.append(LedgerEntry(job.job_id, job.device_id, outcome, reason, t_ns, grip_error_mm, self.robot))
        if outcome is Outcome.PICKED:
            self.counters.picked += 1
        else:
            key = reason.value if reason else "unknown"
            table = self.counters.passed if outcome is Outcome.PASSED else self.counters.missed
            table[key] = table.get(key, 0) + 1

    def picked(self, job: Job, t_ns: int, grip_error_mm: float | None) -> None:
        """``job`` is in the bin."""
        self.record(job, Outcome.PICKED, None, t_ns, grip_error_mm)

    def missed(self, job: Job, reason: MissReason, t_ns: int, on_belt: bool = True) -> None:
        """``job`` was not picked by this robot, for ``reason``: passed on downstream when a robot there may
        still take it (its device ``on_belt``, the reason :data:`PASSABLE`), else missed."""
        if self.pass_on is not None and on_belt and reason in PASSABLE:
            self.record(job, Outcome.PASSED, reason, t_ns)
            self.pass_on(job)
            return
        self.record(job, Outcome.MISSED, reason, t_ns)

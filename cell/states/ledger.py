"""The ledger: how every job ended (picked, or missed with a reason), and the counters the status shows.

Every job the controller takes ends in exactly one :class:`LedgerEntry`. :meth:`Ledger.record` is the only
way in, so the entries and the counters never disagree.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from cell.io.links.jobs import Job


class Outcome(enum.Enum):
    """How a job ended."""

    PICKED = "picked"
    MISSED = "missed"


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


@dataclass(frozen=True)
class LedgerEntry:
    """One job's end."""

    job_id: int
    device_id: int
    outcome: Outcome
    reason: MissReason | None
    t_ns: int
    grip_error_mm: float | None = None  # cup centre vs measured device centre at the grip


@dataclass
class Counters:
    """For the status snapshot and the run report."""

    jobs_seen: int = 0
    picked: int = 0
    missed: dict[str, int] = field(default_factory=dict)


class Ledger:
    """The entries in the order the jobs ended, and the counters over them."""

    def __init__(self) -> None:
        self.entries: list[LedgerEntry] = []
        self.counters = Counters()

    def seen(self) -> None:
        """One more job taken from the queue."""
        self.counters.jobs_seen += 1

    def record(self, job: Job, outcome: Outcome, reason: MissReason | None, t_ns: int,
               grip_error_mm: float | None = None) -> None:
        """``job`` ended at ``t_ns``: one entry, and the counters follow (a miss under its reason's text)."""
        self.entries.append(LedgerEntry(job.job_id, job.device_id, outcome, reason, t_ns, grip_error_mm))
        if outcome is Outcome.PICKED:
            self.counters.picked += 1
        else:
            key = reason.value if reason else "unknown"
            self.counters.missed[key] = self.counters.missed.get(key, 0) + 1

    def picked(self, job: Job, t_ns: int, grip_error_mm: float | None) -> None:
        """``job`` is in the bin."""
        self.record(job, Outcome.PICKED, None, t_ns, grip_error_mm)

    def missed(self, job: Job, reason: MissReason, t_ns: int) -> None:
        """``job`` was not picked, for ``reason``."""
        self.record(job, Outcome.MISSED, reason, t_ns)

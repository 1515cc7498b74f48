"""Pick jobs and the queue that brings them from the vision worker to the controller.

A :class:`Job` is one battery-containing device (DESIGN.md §4): its centre and box in the belt frame at
acquisition, the encoder count of that acquisition, and its batteries. The controller predicts where the
device is now from the belt travel since that count. The queue protocol is small: the controller pops
jobs in its cycle and reads the overflow count; the shared-memory ring arrives with the vision worker,
the in-process :class:`FakeJobQueue` serves the lockstep tests and the fake bus runs.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Protocol

BATTERY_CLASSES = ("cylindrical", "pouch", "button", "other")
"""The paper's battery classes, in label order (YOLO and COCO ids 0..3)."""


@dataclass(frozen=True)
class Battery:
    """One detected battery: class and box (belt frame, mm) and the detector's confidence."""

    cls: str
    centre_mm: tuple[float, float]
    size_mm: tuple[float, float]
    confidence: float


@dataclass(frozen=True)
class Job:
    """Pick this device. Positions are in the belt frame B at the acquisition's encoder count."""

    job_id: int
    device_id: int
    centre_mm: tuple[float, float]  # (x along travel from the scan line, y across from pixel 0)
    size_mm: tuple[float, float]  # device box length (along x) and width
    angle_rad: float  # in-plane rotation of the device's box
    encoder_count: int  # belt encoder count when the device's centre line was acquired
    acquired_ns: int
    window_id: int
    batteries: tuple[Battery, ...] = ()


class JobSource(Protocol):
    """Where the controller gets its jobs from, inside the cycle."""

    def pop(self) -> Job | None:
        """The next job, or None when there is none (never blocks)."""
        ...

    @property
    def overflows(self) -> int:
        """Jobs the producer could not enqueue because the queue was full."""
        ...


class FakeJobQueue:
    """A bounded in-process queue with the overflow accounting of the real one."""

    def __init__(self, capacity: int = 64) -> None:
        self.capacity = capacity
        self._q: deque[Job] = deque()
        self._overflows = 0
        self.rejected: list[Job] = []

    def push(self, job: Job) -> bool:
        """Enqueue; False (and counted, and kept in ``rejected``) when full."""
        if len(self._q) >= self.capacity:
            self._overflows += 1
            self.rejected.append(job)
            return False
        self._q.append(job)
        return True

    def pop(self) -> Job | None:
        """The oldest job, or None."""
        return self._q.popleft() if self._q else None

    @property
    def overflows(self) -> int:
        """Rejected pushes so far."""
        return self._overflows

    def __len__(self) -> int:
        return len(self._q)


class RecordingJobs:
    """A :class:`JobSource` in front of another, remembering each job it handed out (for a run's report)."""

    def __init__(self, inner: JobSource) -> None:
        self.inner = inner
        self.jobs: list[Job] = []

    def pop(self) -> Job | None:
        """The inner source's next job (and keep it)."""
        job = self.inner.pop()
        if job is not None:
            self.jobs.append(job)
        return job

    @property
    def overflows(self) -> int:
        """The inner source's overflow count."""
        return int(self.inner.overflows)

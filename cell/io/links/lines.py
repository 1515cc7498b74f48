"""The detector line source: one small protocol that a real line-scanner driver and the X-ray twin share.

A photon-counting line scanner triggered by the belt encoder delivers one :class:`Line` per line pitch of
belt travel (0.1 mm native, 0.4 mm when the detector bins 4×4): the high-energy and total-energy counts of
every pixel, the line's index, the belt encoder count at which it was acquired and the (monotonic) time.
A stopped belt gives no lines.

The protocol is the *non-blocking read* form, like :class:`cell.io.links.jobs.JobSource`: ``read()`` returns the
oldest line not yet read, or ``None`` at once when none has arrived, so a consumer polls it from its own loop
and never waits inside a driver. (An iterator form would have to block or to end at the first gap; a poll
does neither.)

A :class:`Line` is a plain record and checks nothing: a driver hands on what the detector sent, and the
acquisition flags a line of the wrong length or dtype, or a gap in the indices or encoder counts, instead
of the record refusing to exist. :class:`LineQueue` is the in-process source (bounded, counting what it
had to drop) that tests and the twin fill.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True, eq=False)
class Line:
    """One detector line: HE (> 60 keV) and TE (> 10 keV) counts per pixel, uint16, pixel 0 first.

    ``line_index`` counts lines from the start of acquisition (0, 1, 2, … without gaps unless lines were
    lost); ``encoder_count`` is the belt encoder count at which the line's integration ended (its strip of
    belt then lies between the scan line and one pitch downstream); ``t_ns`` the monotonic time of that
    moment. Pixel ``j`` sees belt-frame y = (j + 0.5)·pitch (DESIGN.md §3).
    """

    he: NDArray[np.uint16]
    te: NDArray[np.uint16]
    line_index: int
    encoder_count: int
    t_ns: int

    @property
    def n_pixels(self) -> int:
        """Pixels in the line (of the TE array; a well-formed line has as many in HE)."""
        return int(self.te.shape[-1]) if self.te.ndim else 0


class LineSource(Protocol):
    """Where detector lines come from: a real scanner's driver, or the twin (``cell.sim.xray.stream``)."""

    def read(self) -> Line | None:
        """The oldest line not yet read, or None when none is waiting (never blocks)."""
        ...


class LineQueue:
    """A bounded FIFO line source: ``push`` on one side, ``read`` on the other, overflow counted.

    A full queue drops the *new* line and counts it in ``dropped`` (a detector whose buffer is not read in
    time loses lines; the consumer sees the gap in ``line_index``).
    """

    def __init__(self, capacity: int = 4096) -> None:
        if capacity < 1:
            raise ValueError(f"capacity {capacity} < 1")
        self.capacity = capacity
        self._q: deque[Line] = deque()
        self.dropped = 0

    def push(self, line: Line) -> bool:
        """Enqueue the line; False (and counted in ``dropped``) when the queue is full."""
        if len(self._q) >= self.capacity:
            self.dropped += 1
            return False
        self._q.append(line)
        return True

    def read(self) -> Line | None:
        """The oldest line, or None."""
        return self._q.popleft() if self._q else None

    def __len__(self) -> int:
        return len(self._q)

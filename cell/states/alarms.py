"""Alarms: raised when a condition starts, cleared when it ends, acknowledged by an operator.

The states follow ISA-18.2 in short: an alarm is *active* while its condition holds; one that has been
raised stays listed until it has both cleared and been acknowledged (acknowledged while active, it stays
active and acknowledged; cleared before anyone acknowledged it, it is listed as cleared, unacknowledged).
A momentary condition (a queue overflow, lost scanner lines, a watchdog trip) is raised and cleared at once
and waits for its acknowledgement. :class:`Alarms` decides only from the conditions and the time it is
handed (it never reads a clock); every change is appended to :attr:`Alarms.events`, which the ledger's
writer follows.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class AlarmCode(enum.Enum):
    """The alarms of the cell and what each one says."""

    BUS_FAULT = "bus fault"
    DRIVE_FAULT = "drive fault"
    VACUUM_NEVER_SEALED = "vacuum never sealed"
    VISION_LOST = "vision lost"
    CALIBRATION_STALE = "calibration stale"
    LINES_LOST = "lines lost"
    QUEUE_OVERFLOW = "queue overflow"
    WATCHDOG = "watchdog"


@dataclass(frozen=True)
class AlarmEvent:
    """One change of one alarm: raised, cleared or acknowledged (by ``source``), at ``t_ns``."""

    t_ns: int
    alarm: str
    event: str
    detail: str
    source: str = ""


@dataclass
class Alarm:
    """One listed alarm: what it says, when it was raised, whether it is active and acknowledged."""

    code: AlarmCode
    detail: str
    raised_ns: int
    active: bool = True
    acked: bool = False


@dataclass(frozen=True)
class Conditions:
    """What the alarms are decided from, read by the controller every few cycles.

    ``bus_fault`` / ``drive_fault``: the fault's text while it lasts ("" without one); ``vacuum_misses_in_row``:
    the latest job ends that were "vacuum never sealed", counted back to the last other end; ``vision_alive``:
    None where no vision worker is watched; ``flat_age_h``: how old the vision worker's flat field is (None:
    not said); ``lines_lost``: the scanner lines the vision worker never got so far (a device in them gets
    no job); ``overflows``: the job queue's overflow count so far; ``watchdog_trips``: the executive's
    count so far.
    """

    bus_fault: str = ""
    drive_fault: str = ""
    vacuum_misses_in_row: int = 0
    vision_alive: bool | None = None
    flat_age_h: float | None = None
    lines_lost: int = 0
    overflows: int = 0
    watchdog_trips: int = 0
    watchdog_reason: str = ""


class Alarms:
    """The alarm list and its history (see the module docstring); ``vacuum_after`` misses in a row raise
    :attr:`AlarmCode.VACUUM_NEVER_SEALED`, a flat field older than ``flat_max_age_h`` (0: never)
    :attr:`AlarmCode.CALIBRATION_STALE`."""

    def __init__(self, vacuum_after: int = 3, flat_max_age_h: float = 0.0) -> None:
        self.vacuum_after = vacuum_after
        self.flat_max_age_h = flat_max_age_h
        self.listed: dict[AlarmCode, Alarm] = {}
        self.events: list[AlarmEvent] = []
        self._overflows = 0
        self._trips = 0
        self._lines_lost = 0

    def update(self, c: Conditions, now_ns: int) -> None:
        """Raise what has started and clear what has ended since the last call."""
        self._hold(AlarmCode.BUS_FAULT, c.bus_fault, now_ns)
        self._hold(AlarmCode.DRIVE_FAULT, c.drive_fault, now_ns)
        vac = c.vacuum_misses_in_row >= self.vacuum_after
        self._hold(AlarmCode.VACUUM_NEVER_SEALED, f"{c.vacuum_misses_in_row} picks in a row" if vac else "",
                   now_ns)
        self._hold(AlarmCode.VISION_LOST, "no heartbeat from the vision worker" if c.vision_alive is False else "",
                   now_ns)
        stale = self.flat_max_age_h > 0 and c.flat_age_h is not None and c.flat_age_h > self.flat_max_age_h
        self._hold(AlarmCode.CALIBRATION_STALE, f"the scanner's flat field is over {self.flat_max_age_h:g} h old: "
                   "take dark and flat again (`cell calibrate`)" if stale else "", now_ns)
        if c.overflows > self._overflows:
            self._momentary(AlarmCode.QUEUE_OVERFLOW, f"{c.overflows - self._overflows} jobs not queued "
                            f"({c.overflows} in all)", now_ns)
        self._overflows = max(self._overflows, c.overflows)
        if c.lines_lost > self._lines_lost:
            self._momentary(AlarmCode.LINES_LOST, f"the vision worker never got {c.lines_lost - self._lines_lost} "
                            f"scanner lines ({c.lines_lost} in all): a device in them gets no job", now_ns)
        self._lines_lost = max(self._lines_lost, c.lines_lost)
        if c.watchdog_trips > self._trips:
            self._momentary(AlarmCode.WATCHDOG, c.watchdog_reason or f"{c.watchdog_trips} trips", now_ns)
        self._trips = max(self._trips, c.watchdog_trips)

    def acknowledge(self, code: str | None, source: str, now_ns: int) -> tuple[bool, str]:
        """Acknowledge one alarm (by its code's value, ``"bus fault"``) or, with None, every unacknowledged
        one; (accepted, why not). An alarm both cleared and acknowledged leaves the list."""
        if code is None:
            todo = [a for a in self.listed.values() if not a.acked]
            if not todo:
                return False, "no alarm waits for acknowledgement"
        else:
            match = [a for a in self.listed.values() if a.code.value == code]
            if not match:
                return False, f"no alarm {code!r} listed"
            if match[0].acked:
                return False, f"{code} is acknowledged already"
            todo = match
        for a in todo:
            a.acked = True
            self.events.append(AlarmEvent(now_ns, a.code.value, "acknowledged", a.detail, source))
            if not a.active:
                del self.listed[a.code]
        return True, ""

    @property
    def unacknowledged(self) -> int:
        """How many listed alarms wait for an operator."""
        return sum(1 for a in self.listed.values() if not a.acked)

    def _hold(self, code: AlarmCode, detail: str, now_ns: int) -> None:
        a = self.listed.get(code)
        if detail and (a is None or not a.active):
            self._raise(code, detail, now_ns)
        elif not detail and a is not None and a.active:
            self._clear(a, now_ns)

    def _momentary(self, code: AlarmCode, detail: str, now_ns: int) -> None:
        self._raise(code, detail, now_ns)
        self._clear(self.listed[code], now_ns)

    def _raise(self, code: AlarmCode, detail: str, now_ns: int) -> None:
        self.listed[code] = Alarm(code, detail, now_ns)
        self.events.append(AlarmEvent(now_ns, code.value, "raised", detail))

    def _clear(self, a: Alarm, now_ns: int) -> None:
        a.active = False
        self.events.append(AlarmEvent(now_ns, a.code.value, "cleared", a.detail))
        if a.acked:
            del self.listed[a.code]

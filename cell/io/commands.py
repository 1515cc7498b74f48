"""Where the controller's operator commands come from: the HMI's endpoint, and a simulated operator.

The controller polls every :class:`CommandSource` it was given once a cycle, passing the cycle's time and
the machine's state, and answers each command it takes through the source's ``reply``. The status
endpoint (:class:`cell.io.links.endpoint.StatusEndpoint`) is one source: a person at `cell hmi`. The
:class:`SimulatedOperator` is another, for unattended simulated runs: it resets a fault once the cell
has stood in it for a while, deciding only from the ``now_ns`` and state it is handed (it never reads a
clock), and counts the resets it made for the run report. Like a person at the cell, it gives up on a fault
that a reset does not clear: after ``give_up_after`` resets in a row that never brought the cell back to
work, it leaves the cell in fault for someone to look at, and says so once.
"""

from __future__ import annotations

import logging
from typing import Protocol

from cell.io.links.endpoint import Command

log = logging.getLogger("cell.io.commands")


class CommandSource(Protocol):
    """Operator commands for the cycle; neither method may block."""

    def take_command(self, now_ns: int, state: str, fault: str) -> Command | None:
        """The next command for the controller, or None; ``state`` and ``fault`` are the machine's now."""
        ...

    def reply(self, command: Command, ok: bool, reason: str = "") -> None:
        """The outcome of a command this source handed out."""
        ...


_NOT_AT_WORK = frozenset({"fault", "estop", "homing"})
"""States in which a reset has not yet brought the cell back to work (homing is the reset's own move)."""


class SimulatedOperator:
    """Resets a fault after the cell has been in it ``reset_after_ns`` (the default: 1 s of cycle time).

    One reset per stay in fault: after a reset is refused or the cell is back in fault, the wait starts
    again. ``resets`` lists the fault reasons it reset, in order. A reset is futile when the cell is back in
    fault without having left homing for work (idle, a pick, paused); after ``give_up_after`` futile
    resets in a row it resets no more, and ``gave_up`` holds the fault it left standing (empty until then).
    Ten by default: on a loaded host a watchdog trip can stop the homing move that a reset started, and
    a few such in a row are the host's, not a fault that stays.
    """

    def __init__(self, reset_after_ns: int = 1_000_000_000, give_up_after: int = 10) -> None:
        if give_up_after < 1:
            raise ValueError(f"give_up_after must be at least 1, not {give_up_after}")
        self.reset_after_ns = reset_after_ns
        self.give_up_after = give_up_after
        self.resets: list[str] = []
        self.gave_up = ""
        self._since: int | None = None
        self._fault = ""
        self._asked = False
        self._futile = 0  # resets in a row after which the cell came back to fault before it came to work
        self._pending = False  # a reset was carried out and the cell has not yet come to work since
        self.name = "simulated operator"
        self._reset = Command("reset", {}, 0, self.name)  # made once: taking it allocates nothing in the cycle

    def take_command(self, now_ns: int, state: str, fault: str) -> Command | None:
        """A reset once the cell has stood in fault long enough, else None (always None once it gave up)."""
        if state != "fault":
            self._since = None
            self._asked = False
            if self._pending and state not in _NOT_AT_WORK:
                self._pending, self._futile = False, 0  # the last reset brought the cell back to work
            return None
        if self.gave_up:
            return None
        if self._since is None:
            self._since = now_ns
            self._fault = fault
            if self._pending:  # back in fault and the last reset never reached work
                self._pending = False
                self._futile += 1
                if self._futile >= self.give_up_after:
                    self.gave_up = fault
                    log.error("simulated operator: '%s' came back after %d resets in a row; left standing "
                              "for a person to look at", fault, self._futile)
                    return None
            return None
        if self._asked or now_ns - self._since < self.reset_after_ns:
            return None
        self._asked = True
        return self._reset

    def reply(self, command: Command, ok: bool, reason: str = "") -> None:
        """Count a reset that was carried out; a refused one is tried again after the same wait."""
        if ok:
            self.resets.append(self._fault)
            self._pending = True
            log.warning("simulated operator: reset after '%s'", self._fault)
        else:
            self._since, self._asked = None, False

"""Where the controller's operator commands come from: the HMI's endpoint, and a simulated operator.

The controller polls every :class:`CommandSource` it was given once a cycle, passing the cycle's time and
the machine's state, and answers each command it takes through the source's ``reply``. The status
endpoint (:class:`cell.io.links.endpoint.StatusEndpoint`) is one source: a person at `cell hmi`. The
:class:`SimulatedOperator` is another, for unattended simulated runs: it resets a fault once the cell
has stood in it for a while, deciding only from the ``now_ns`` and state it is handed (it never reads a
clock), and counts the resets it made for the run report.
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


class SimulatedOperator:
    """Resets a fault after the cell has been in it ``reset_after_ns`` (the default: 1 s of cycle time).

    One reset per stay in fault: after a reset is refused or the cell is back in fault, the wait starts
    again. ``resets`` lists the fault reasons it reset, in order.
    """

    def __init__(self, reset_after_ns: int = 1_000_000_000) -> None:
        self.reset_after_ns = reset_after_ns
        self.resets: list[str] = []
        self._since: int | None = None
        self._fault = ""
        self._asked = False
        self.name = "simulated operator"
        self._reset = Command("reset", {}, 0, self.name)  # made once: taking it allocates nothing in the cycle

    def take_command(self, now_ns: int, state: str, fault: str) -> Command | None:
        """A reset once the cell has stood in fault long enough, else None."""
        if state != "fault":
            self._since = None
            self._asked = False
            return None
        if self._since is None:
            self._since = now_ns
            self._fault = fault
            return None
        if self._asked or now_ns - self._since < self.reset_after_ns:
            return None
        self._asked = True
        return self._reset

    def reply(self, command: Command, ok: bool, reason: str = "") -> None:
        """Count a reset that was carried out; a refused one is tried again after the same wait."""
        if ok:
            self.resets.append(self._fault)
            log.warning("simulated operator: reset after '%s'", self._fault)
        else:
            self._since, self._asked = None, False

"""Operator commands: what each one asks of the pick cycle, or why it is refused now.

:func:`decide` is pure: a command and what it depends on (the state, the fault's reason, whether a pause is
already asked for, whether a pick is under way) in, a :class:`Decision` out. The machine carries it out
(:meth:`cell.states.machine.PickCycle.operator`): e-stop, reset and pause become :class:`Requests` taken at the
next tick; resume and home act at once.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from cell.states.names import STOPPED, State


class Action(enum.Enum):
    """What an accepted command does."""

    ESTOP = "estop"  # stop now, from any state (taken at the next tick)
    RESET = "reset"  # leave fault or e-stop: reset the drives and home again (next tick)
    RESUME = "resume"  # leave pause, or withdraw a pause not yet taken (now)
    PAUSE = "pause"  # pause when the current pick is done, at idle (next tick at idle)
    HOME = "home"  # home again from idle or paused (now)


@dataclass(frozen=True)
class Decision:
    """An accepted command's action and an optional note for the operator, or a refusal (no action) and why."""

    action: Action | None
    message: str = ""

    @property
    def ok(self) -> bool:
        """True when the command is accepted."""
        return self.action is not None


@dataclass
class Requests:
    """Commands accepted and not yet taken by a tick."""

    pause: bool = False
    reset: bool = False
    estop: bool = False


def decide(command: str, state: State, *, fault_reason: str, pause_requested: bool, busy: bool) -> Decision:
    """What ``command`` (start, stop, pause, resume, estop, reset, home) does in ``state``, or why it is refused.

    ``busy``: a pick is under way (planned or moving), so a pause waits for its end and says so.
    """
    if command == "estop":
        return Decision(Action.ESTOP)
    if command == "reset":
        if state not in STOPPED:
            return Decision(None, f"nothing to reset: the cell is {state}")
        return Decision(Action.RESET)
    if state in STOPPED:
        return Decision(None, f"the cell is in {state}" + (f" ({fault_reason})" if fault_reason else "")
                        + "; reset first")
    if command in ("start", "resume"):
        if state != State.PAUSED and not pause_requested:
            return Decision(None, "already running")
        return Decision(Action.RESUME)
    if command in ("stop", "pause"):
        if state == State.PAUSED or pause_requested:
            return Decision(None, "already paused")
        return Decision(Action.PAUSE, "pauses after the current pick" if busy else "")
    if command == "home":
        if state not in (State.IDLE, State.PAUSED):
            return Decision(None, f"can only home from idle or paused, the cell is {state}")
        return Decision(Action.HOME)
    return Decision(None, f"unknown command {command!r}")

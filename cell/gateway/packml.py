"""The cell's states on the PackML state model (ISA-TR88.00.02), and PackML's commands as the cell's.

Pure functions, no I/O. The pick cycle has no *Stopped*, *Complete* or *Suspended*: it homes (PackML
*Starting*), picks while it runs (*Execute*, waiting for a device included — a sorter on a running belt is
producing), pauses between picks (*Held*) and stops in fault or on its software stop (*Aborted*); the
gateway says *Undefined* (0) while it has no status from the controller. Decision 0026 gives the reasons.
"""

from __future__ import annotations

import enum


class PackMLState(enum.IntEnum):
    """The PackML states and their numbers (ISA-TR88.00.02, the ``StateCurrent`` of a PackTag)."""

    UNDEFINED = 0
    CLEARING = 1
    STOPPED = 2
    STARTING = 3
    IDLE = 4
    SUSPENDED = 5
    EXECUTE = 6
    STOPPING = 7
    ABORTING = 8
    ABORTED = 9
    HOLDING = 10
    HELD = 11
    UNHOLDING = 12
    SUSPENDING = 13
    UNSUSPENDING = 14
    RESETTING = 15
    COMPLETING = 16
    COMPLETE = 17


class PackMLCommand(enum.IntEnum):
    """The PackML commands and their numbers (the ``CntrlCmd`` of a PackTag)."""

    RESET = 1
    START = 2
    STOP = 3
    HOLD = 4
    UNHOLD = 5
    SUSPEND = 6
    UNSUSPEND = 7
    ABORT = 8
    CLEAR = 9


_STATE = {
    "homing": PackMLState.STARTING,
    "idle": PackMLState.EXECUTE, "approach": PackMLState.EXECUTE, "track": PackMLState.EXECUTE,
    "grip": PackMLState.EXECUTE, "lift": PackMLState.EXECUTE, "place": PackMLState.EXECUTE,
    "release": PackMLState.EXECUTE,
    "paused": PackMLState.HELD,
    "fault": PackMLState.ABORTED, "estop": PackMLState.ABORTED,
}

_COMMAND = {
    PackMLCommand.START: "start", PackMLCommand.UNHOLD: "resume", PackMLCommand.UNSUSPEND: "resume",
    PackMLCommand.STOP: "stop", PackMLCommand.HOLD: "pause", PackMLCommand.SUSPEND: "pause",
    PackMLCommand.ABORT: "estop", PackMLCommand.RESET: "reset", PackMLCommand.CLEAR: "reset",
}


def packml_state(cell_state: str | None) -> PackMLState:
    """The PackML state of the pick cycle's state (None, or a state this module does not know: UNDEFINED)."""
    if cell_state is None:
        return PackMLState.UNDEFINED
    return _STATE.get(cell_state, PackMLState.UNDEFINED)


def cell_command(command: PackMLCommand) -> str:
    """The controller's command for a PackML command (Stop pauses after the current pick, as Hold does;
    Clear and Reset both reset a fault and home again; Abort is the software quick stop)."""
    return _COMMAND[command]

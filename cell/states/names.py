"""The pick cycle's states, defined once: the state machine runs on them, the HMI shows them.

Light on purpose (no numpy, no ``transitions``): the HMI imports it. A :class:`State` is a ``str`` (a
:class:`enum.StrEnum`), so it equals, hashes and formats as its name: ``State.IDLE == "idle"``, a state read
back from a JSON status snapshot is found in :data:`PICKING`, and ``f"{State.IDLE}"`` is ``"idle"``.
"""

from __future__ import annotations

import enum


class State(enum.StrEnum):
    """A state of the pick cycle (DESIGN.md; the graph is :data:`cell.states.machine.TRANSITIONS`)."""

    HOMING = "homing"
    IDLE = "idle"
    APPROACH = "approach"
    TRACK = "track"
    GRIP = "grip"
    LIFT = "lift"
    PLACE = "place"
    RELEASE = "release"
    PAUSED = "paused"
    FAULT = "fault"
    ESTOP = "estop"


STATES: tuple[State, ...] = tuple(State)
"""Every state, in the order of a pick."""

PICKING: frozenset[State] = frozenset({State.APPROACH, State.TRACK, State.GRIP, State.LIFT, State.PLACE,
                                        State.RELEASE})
"""A pick in progress: the robot moves for a job (the HMI shows these as "running (…)")."""

MOVING: frozenset[State] = PICKING | {State.HOMING}
"""The robot may move on its own: a pick, or the homing move (fault is one step from each)."""

STOPPED: frozenset[State] = frozenset({State.FAULT, State.ESTOP})
"""The drives are held in quick stop until an operator's reset."""

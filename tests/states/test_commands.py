"""Operator commands: what each asks in each state, or why it is refused (the pure parser)."""

from __future__ import annotations

import pytest

from cell.states.commands import Action, Decision, decide
from cell.states.names import MOVING, PICKING, STATES, STOPPED, State


def _decide(command: str, state: State, *, fault: str = "", pause: bool = False, busy: bool = False) -> Decision:
    return decide(command, state, fault_reason=fault, pause_requested=pause, busy=busy)


@pytest.mark.parametrize("state", STATES)
def test_estop_is_taken_in_every_state(state: State) -> None:
    assert _decide("estop", state).action is Action.ESTOP


def test_reset_only_from_fault_or_estop_and_nothing_else_there() -> None:
    assert _decide("reset", State.FAULT).action is Action.RESET
    assert _decide("reset", State.ESTOP).action is Action.RESET
    d = _decide("reset", State.IDLE)
    assert not d.ok and d.message == "nothing to reset: the cell is idle"
    d = _decide("start", State.FAULT, fault="a drive faulted")
    assert not d.ok and d.message == "the cell is in fault (a drive faulted); reset first"
    assert _decide("home", State.ESTOP).message == "the cell is in estop; reset first"


def test_pause_and_resume() -> None:
    assert _decide("pause", State.IDLE) == _decide("stop", State.IDLE)
    d = _decide("pause", State.IDLE)
    assert d.action is Action.PAUSE and d.message == ""
    assert _decide("pause", State.GRIP, busy=True).message == "pauses after the current pick"
    assert _decide("pause", State.PAUSED).message == "already paused"
    assert _decide("pause", State.IDLE, pause=True).message == "already paused"
    assert _decide("resume", State.PAUSED).action is Action.RESUME
    assert _decide("start", State.LIFT, pause=True).action is Action.RESUME  # withdraws the pause not yet taken
    assert _decide("start", State.IDLE).message == "already running"


def test_home_only_from_idle_or_paused() -> None:
    assert _decide("home", State.IDLE).action is Action.HOME
    assert _decide("home", State.PAUSED).action is Action.HOME
    assert _decide("home", State.TRACK).message == "can only home from idle or paused, the cell is track"
    assert _decide("jump", State.IDLE).message == "unknown command 'jump'"


def test_the_state_names_are_strings_and_the_sets_nest() -> None:
    assert State.IDLE == "idle" and f"{State.ESTOP}" == "estop"
    assert "grip" in PICKING and "homing" not in PICKING  # a state read back from JSON is a plain str
    assert PICKING | {State.HOMING} == MOVING
    assert not (MOVING & STOPPED) and State.IDLE not in MOVING
    assert [s.value for s in STATES] == ["homing", "idle", "approach", "track", "grip", "lift", "place", "release",
                                         "paused", "fault", "estop"]

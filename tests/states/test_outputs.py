"""Every tick starts from safe outputs: nothing a handler commanded carries over to the next tick but the valve
(which fault, e-stop and the wait for the bus keep, so a held device stays held)."""

from __future__ import annotations

from cell.sim.lockstep import Device, Where
from cell.states.names import PICKING, STOPPED, State
from tests.states.rig import Rig

Row = tuple[State, bool, bool, bool, "tuple[float, float, float] | None", bool]


def _run(corrupt: bool) -> tuple[list[Row], Rig]:
    """One pick, an e-stop on the way to the bin, a reset that takes the held device there; every tick's outputs."""
    rig = Rig([Device(1, x_mm=-200.0, y_mm=400.0)])
    m = rig.machine
    rows: list[Row] = []

    def between_ticks(_deadline_ns: int) -> None:
        """A clock hook: the outputs the last tick left, then (``corrupt``) what a latched output would leak."""
        if rig.executive.stats.cycles == 0:
            return
        o = m.out
        rows.append((m.state, o.enable, o.quick_stop, o.fault_reset, o.setpoint_mm, o.valve))
        if corrupt:
            o.enable, o.quick_stop, o.fault_reset, o.setpoint_mm = True, True, True, (1.0, 2.0, 3.0)

    rig.clock.add_hook(between_ticks)
    assert rig.run_until(lambda: rig.state == State.PLACE, 12.0)
    rig.run(0.05)
    m.request_estop()
    rig.run(0.3)
    m.request_reset()
    assert rig.run_until(lambda: rig.state == State.IDLE, 5.0), (rig.states_seen, m.fault_reason)
    return rows, rig


def test_no_output_but_the_valve_carries_over_between_ticks() -> None:
    clean, rig = _run(corrupt=False)
    corrupted, _ = _run(corrupt=True)
    assert corrupted == clean
    assert rig.plant.devices[0].where is Where.IN_BIN


def test_each_state_commands_what_it_needs() -> None:
    rows, _ = _run(corrupt=False)
    held_at_estop = None
    for state, enable, quick_stop, _fault_reset, setpoint, valve in rows:
        if state in PICKING or state == State.IDLE:
            assert enable and not quick_stop and setpoint is not None, state
        if state in STOPPED:
            assert quick_stop and not enable and setpoint is None
            if held_at_estop is None:
                held_at_estop = valve
            assert valve == held_at_estop  # the valve as the place move left it: the device stays held
    assert held_at_estop is True

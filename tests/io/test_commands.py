"""Operator command sources: the simulated operator decides from the time and state it is handed."""

from __future__ import annotations

from cell.io.commands import SimulatedOperator
from cell.run.lockstep import LockstepCell
from cell.sim.lockstep import Device


def test_the_simulated_operator_resets_a_fault_after_its_wait_once_per_stay() -> None:
    op = SimulatedOperator(reset_after_ns=1_000)
    assert op.take_command(0, "idle", "") is None
    assert op.take_command(10, "fault", "bus") is None  # the fault begins
    assert op.take_command(900, "fault", "bus") is None
    cmd = op.take_command(1_010, "fault", "bus")
    assert cmd is not None and cmd.command == "reset"
    assert op.take_command(1_020, "fault", "bus") is None  # asked once
    op.reply(cmd, True)
    assert op.resets == ["bus"]
    assert op.take_command(2_000, "homing", "") is None
    assert op.take_command(3_000, "fault", "drive") is None
    refused = op.take_command(4_000, "fault", "drive")
    assert refused is not None
    op.reply(refused, False, "no")
    assert op.resets == ["bus"]  # a refused reset is not counted, and is tried again after the wait
    assert op.take_command(4_500, "fault", "drive") is None
    assert op.take_command(5_600, "fault", "drive") is not None


def test_a_reset_from_a_command_source_rearms_the_watchdog() -> None:
    op = SimulatedOperator(reset_after_ns=200_000_000)
    cell = LockstepCell([Device(1, x_mm=-3000.0, y_mm=400.0)], commands=[op])
    cell.run(0.5)
    cell.executive._trip("a test stall")  # what a watchdog trip does
    assert cell.executive.tripped and cell.state == "fault"
    cell.run(0.5)
    assert op.resets == ["watchdog: a test stall"]
    assert cell.state != "fault" and not cell.executive.tripped


def test_the_simulated_operator_gives_up_on_a_fault_that_comes_back_before_the_cell_works() -> None:
    op = SimulatedOperator(reset_after_ns=1_000, give_up_after=2)
    t = 0
    for _ in range(2):  # reset, the homing fails, fault again: futile twice
        assert op.take_command(t, "fault", "homing: joint limit") is None
        cmd = op.take_command(t + 1_000, "fault", "homing: joint limit")
        assert cmd is not None
        op.reply(cmd, True)
        assert op.take_command(t + 1_500, "homing", "") is None
        t += 2_000
    assert op.take_command(t, "fault", "homing: joint limit") is None
    assert op.gave_up == "homing: joint limit"
    assert op.take_command(t + 10_000, "fault", "homing: joint limit") is None  # left standing
    assert op.resets == ["homing: joint limit"] * 2


def test_a_reset_that_brings_the_cell_back_to_work_keeps_the_simulated_operator_resetting() -> None:
    op = SimulatedOperator(reset_after_ns=1_000, give_up_after=2)
    t = 0
    for _ in range(4):  # a watchdog trip now and then, the cell working in between: never given up
        assert op.take_command(t, "fault", "watchdog") is None
        cmd = op.take_command(t + 1_000, "fault", "watchdog")
        assert cmd is not None
        op.reply(cmd, True)
        assert op.take_command(t + 1_500, "homing", "") is None
        assert op.take_command(t + 1_800, "idle", "") is None
        t += 2_000
    assert op.gave_up == "" and len(op.resets) == 4

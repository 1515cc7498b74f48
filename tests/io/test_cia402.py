"""The CiA 402 master-side functions: statusword decoding, controlword sequencing, scaling."""

from __future__ import annotations

import math

import pytest

from cell.io.ethercat.cia402 import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_FAULT_RESET_BIT,
    CW_QUICK_STOP,
    CW_SHUTDOWN,
    CW_SWITCH_ON,
    DriveState,
    Goal,
    PositionScaling,
    decode_statusword,
    following_error_exceeded,
    next_controlword,
    target_for,
)


@pytest.mark.parametrize(("statusword", "state"), [
    (0x0000, DriveState.NOT_READY_TO_SWITCH_ON),
    (0x0250, DriveState.SWITCH_ON_DISABLED),
    (0x0231, DriveState.READY_TO_SWITCH_ON),
    (0x0233, DriveState.SWITCHED_ON),
    (0x1237, DriveState.OPERATION_ENABLED),
    (0x0217, DriveState.QUICK_STOP_ACTIVE),
    (0x021F, DriveState.FAULT_REACTION_ACTIVE),
    (0x0218, DriveState.FAULT),
    (0x0238, DriveState.FAULT),  # quick-stop bit set in fault does not matter
])
def test_statusword_decodes_to_the_power_state(statusword: int, state: DriveState) -> None:
    assert decode_statusword(statusword) is state


def test_enable_walks_shutdown_switch_on_enable_one_step_at_a_time() -> None:
    seq = [next_controlword(s, Goal.ENABLED, 0) for s in
           (DriveState.SWITCH_ON_DISABLED, DriveState.READY_TO_SWITCH_ON, DriveState.SWITCHED_ON,
            DriveState.OPERATION_ENABLED)]
    assert seq == [CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE_OPERATION, CW_ENABLE_OPERATION]


def test_a_fault_is_left_only_by_a_rising_edge_of_bit_7() -> None:
    assert next_controlword(DriveState.FAULT, Goal.ENABLED, 0) == CW_DISABLE_VOLTAGE
    first = next_controlword(DriveState.FAULT, Goal.FAULT_RESET, 0)
    assert first & CW_FAULT_RESET_BIT
    second = next_controlword(DriveState.FAULT, Goal.FAULT_RESET, first)
    assert not second & CW_FAULT_RESET_BIT  # dropped, so the next call makes a new edge
    assert next_controlword(DriveState.FAULT, Goal.FAULT_RESET, second) & CW_FAULT_RESET_BIT


def test_quick_stop_and_disable() -> None:
    assert next_controlword(DriveState.OPERATION_ENABLED, Goal.QUICK_STOP, CW_ENABLE_OPERATION) == CW_QUICK_STOP
    assert next_controlword(DriveState.SWITCH_ON_DISABLED, Goal.QUICK_STOP, 0) == CW_DISABLE_VOLTAGE
    assert next_controlword(DriveState.OPERATION_ENABLED, Goal.DISABLED, CW_ENABLE_OPERATION) == CW_DISABLE_VOLTAGE


def test_target_equals_actual_until_operation_enabled() -> None:
    for s in DriveState:
        expected = 500 if s is DriveState.OPERATION_ENABLED else 123
        assert target_for(s, 500, 123) == expected


def test_scaling_from_the_drive_objects_and_through_the_gearbox() -> None:
    s = PositionScaling.from_drive_objects(10000, 1, 1, 1, 10000, 1, reduction=25.0)
    assert s.counts_per_motor_rev == 10000
    assert s.counts_per_rad == pytest.approx(10000 * 25 / (2 * math.pi))
    assert s.to_counts(1.0) == round(10000 * 25 / (2 * math.pi))
    assert s.to_rad(s.to_counts(0.7)) == pytest.approx(0.7, abs=1 / s.counts_per_rad)
    # A drive whose feed constant says 2 user units per shaft turn of a 2:1 internal gear.
    s2 = PositionScaling.from_drive_objects(8388608, 1, 2, 1, 4, 1, reduction=25.0)
    assert s2.counts_per_motor_rev == 2.0
    offset = PositionScaling(10000.0, 25.0, zero_offset_counts=1000)
    assert offset.to_rad(1000) == 0.0
    with pytest.raises(ValueError, match="feed"):
        PositionScaling.from_drive_objects(10000, 1, 1, 1, 0, 1, reduction=25.0)


def test_following_error_against_the_window() -> None:
    assert not following_error_exceeded(1000, 970, 30)
    assert following_error_exceeded(1000, 969, 30)
    assert following_error_exceeded(-1000, -969, 30)

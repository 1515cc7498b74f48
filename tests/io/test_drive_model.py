"""The emulated drive: its power state machine, position loop, quick stop and faults."""

from __future__ import annotations

import pytest

from cell.io.ethercat.cia402 import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_FAULT_RESET_BIT,
    CW_QUICK_STOP,
    CW_SHUTDOWN,
    CW_SWITCH_ON,
    MODE_CSP,
    DriveState,
    decode_statusword,
)
from cell.io.ethercat.fake.drive_model import ERR_FOLLOWING_ERROR, ERR_OVERCURRENT, Cia402DriveModel

DT = 1e-3


def _enabled_drive(start: int = 0) -> Cia402DriveModel:
    d = Cia402DriveModel(position_counts=start)
    d.set_mode(MODE_CSP)
    for cw in (CW_DISABLE_VOLTAGE, CW_DISABLE_VOLTAGE, CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE_OPERATION):
        d.step(cw, start, DT)
    assert d.state is DriveState.OPERATION_ENABLED
    return d


def test_statusword_of_every_state_decodes_back_to_it() -> None:
    d = Cia402DriveModel()
    seen = {decode_statusword(d.statusword)}
    for cw in (CW_DISABLE_VOLTAGE, CW_DISABLE_VOLTAGE, CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE_OPERATION):
        d.step(cw, 0, DT)
        assert decode_statusword(d.statusword) is d.state
        seen.add(d.state)
    assert seen == {DriveState.NOT_READY_TO_SWITCH_ON, DriveState.SWITCH_ON_DISABLED,
                    DriveState.READY_TO_SWITCH_ON, DriveState.SWITCHED_ON, DriveState.OPERATION_ENABLED}


def test_drive_follows_a_csp_ramp_with_a_small_lag_and_settles() -> None:
    d = _enabled_drive()
    speed = 100_000.0  # counts/s, 2.5 rad/s at the arm
    for k in range(1, 501):
        d.step(CW_ENABLE_OPERATION, round(speed * k * DT), DT)
    lag = speed * 500 * DT - d.position_actual
    assert 0 < lag < 2000  # behind, by less than 0.05 rad
    assert abs(d.following_error_counts - lag) <= 1
    for _ in range(300):
        d.step(CW_ENABLE_OPERATION, 50_000, DT)
    assert abs(d.position_actual - 50_000) <= 2
    assert d.velocity_actual == pytest.approx(0, abs=50)


def test_target_is_ignored_outside_operation_enabled() -> None:
    d = Cia402DriveModel(position_counts=1000)
    d.set_mode(MODE_CSP)
    for _ in range(50):
        d.step(CW_SHUTDOWN, 90_000, DT)
    assert d.position_actual == 1000


def test_quick_stop_ramps_down_then_disables() -> None:
    d = _enabled_drive()
    for k in range(1, 201):
        d.step(CW_ENABLE_OPERATION, 200 * k, DT)  # 200 000 counts/s
    d.step(CW_QUICK_STOP, 0, DT)
    assert d.state is DriveState.QUICK_STOP_ACTIVE
    steps = 0
    while d.state is DriveState.QUICK_STOP_ACTIVE and steps < 1000:
        d.step(CW_QUICK_STOP, 0, DT)
        steps += 1
    assert d.state is DriveState.SWITCH_ON_DISABLED
    assert d.velocity_actual == 0
    assert 10 <= steps <= 40  # 2e5 counts/s at 1e7 counts/s² takes 20 ms


def test_injected_fault_reports_its_code_and_a_reset_clears_it() -> None:
    d = _enabled_drive()
    d.raise_fault(ERR_OVERCURRENT)
    d.step(CW_ENABLE_OPERATION, 0, DT)
    assert d.state is DriveState.FAULT_REACTION_ACTIVE
    for _ in range(5):
        d.step(CW_ENABLE_OPERATION, 0, DT)
    assert d.state is DriveState.FAULT and d.error_code == ERR_OVERCURRENT
    d.step(CW_DISABLE_VOLTAGE | CW_FAULT_RESET_BIT, 0, DT)
    assert d.state is DriveState.SWITCH_ON_DISABLED and d.error_code == 0


def test_holding_the_reset_bit_does_not_reset_twice() -> None:
    d = _enabled_drive()
    d.raise_fault(ERR_OVERCURRENT)
    for _ in range(5):
        d.step(CW_FAULT_RESET_BIT, 0, DT)  # the bit was already high when the fault came
    assert d.state is DriveState.FAULT


def test_dead_encoder_trips_the_following_error_fault() -> None:
    d = _enabled_drive()
    d.freeze()
    for k in range(1, 2000):
        d.step(CW_ENABLE_OPERATION, 400 * k, DT)
        if d.state is not DriveState.OPERATION_ENABLED:
            break
    assert d.error_code == ERR_FOLLOWING_ERROR
    assert d.state in (DriveState.FAULT_REACTION_ACTIVE, DriveState.FAULT)

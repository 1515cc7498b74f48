"""IO points and the fake bus's own switches: encoder wrap-around, GPIO start-up errors, watchdog."""

from __future__ import annotations

import pytest

from cell.config import CellConfig
from cell.io.cell_io import attach_cell_io
from cell.io.ethercat.bus import BusState, SlaveData
from cell.io.ethercat.cia402 import DriveState, Goal
from cell.io.ethercat.fake.chain import build_fake_bus
from cell.io.ethercat.fake.drive_model import ERR_SYNC_WATCHDOG
from cell.io.ethercat.slaves import DIO_SPEC, ENCODER_SPEC, el7_spec
from cell.io.points import (
    EthercatDigitalOutput,
    EthercatEncoder,
    FakeDigitalInput,
    FakeDigitalOutput,
    FakeEncoder,
    GpiodOutput,
)


def test_encoder_count_unwraps_across_the_32_bit_counter() -> None:
    sd = SlaveData.allocate(ENCODER_SPEC, 5)
    enc = EthercatEncoder(sd)
    sd.inputs.counter = 0xFFFFFFF0  # type: ignore[attr-defined]
    enc.update()
    for step in (0x10, 0x20, 0x7FFFFFFF):
        sd.inputs.counter = (sd.inputs.counter + step) & 0xFFFFFFFF  # type: ignore[attr-defined]
        enc.update()
    assert enc.count() == -0x10 + 0x10 + 0x20 + 0x7FFFFFFF
    sd.inputs.counter = (sd.inputs.counter - 0x100) & 0xFFFFFFFF  # type: ignore[attr-defined]
    enc.update()
    assert enc.count() == -0x10 + 0x10 + 0x20 + 0x7FFFFFFF - 0x100


def test_a_controller_that_starts_after_the_belt_ran_counts_what_the_interface_counts() -> None:
    # The lines and the jobs carry the interface's counter: a count from this process's first cycle would
    # put every device behind by the travel before it (on the wall clock, a different offset every run).
    sd = SlaveData.allocate(ENCODER_SPEC, 5)
    enc = EthercatEncoder(sd)
    sd.inputs.counter = 7_700  # type: ignore[attr-defined]
    enc.update()
    assert enc.count() == 7_700
    sd.inputs.counter = 7_750  # type: ignore[attr-defined]
    enc.update()
    assert enc.count() == 7_750


def test_points_refuse_a_slave_of_the_wrong_kind() -> None:
    with pytest.raises(TypeError, match="no digital outputs"):
        EthercatDigitalOutput(SlaveData.allocate(el7_spec(), 1), 0)
    with pytest.raises(TypeError, match="not an encoder"):
        EthercatEncoder(SlaveData.allocate(DIO_SPEC, 4))


def test_gpio_output_on_a_missing_chip_is_a_start_up_error() -> None:
    with pytest.raises(OSError):
        GpiodOutput("/dev/gpiochip-that-does-not-exist", 5)


def test_fakes_follow_their_switches() -> None:
    out = FakeDigitalOutput()
    out.set(True)
    assert out.commanded and out.changes == 1
    out.stuck = False
    out.set(True)
    assert not out.commanded
    inp = FakeDigitalInput()
    inp.value = True
    inp.stuck = False
    assert not inp.get()
    enc = FakeEncoder()
    enc.advance(-5)
    assert enc.count() == -5


def test_fake_bus_drives_fault_when_outputs_stop_for_the_watchdog_time() -> None:
    cfg = CellConfig()
    bus = build_fake_bus(cfg)
    bus.configure()
    bus.activate()
    io = attach_cell_io(cfg, bus)
    for d in io.drives:
        d.command(Goal.ENABLED)
    for _ in range(20):
        io.write()
        bus.exchange()
        io.read()
    assert all(d.enabled for d in io.drives)
    bus.drop_frames(150)  # 150 ms without a frame
    for _ in range(160):
        io.write()
        bus.exchange()
        io.read()
    assert bus.state is BusState.FAULT
    assert all(d.state is DriveState.FAULT and d.error_code == ERR_SYNC_WATCHDOG for d in io.drives)


def test_target_stays_at_the_actual_position_until_the_drive_is_enabled() -> None:
    cfg = CellConfig()
    bus = build_fake_bus(cfg, drive_positions_counts=(1000, 2000, 3000))
    bus.configure()
    bus.activate()
    io = attach_cell_io(cfg, bus)
    d = io.drives[0]
    d.command_counts(Goal.ENABLED, 50_000)
    seen = []
    for _ in range(10):
        io.write()
        seen.append((d.state, bus.slaves[0].outputs.target_position))  # type: ignore[attr-defined]
        bus.exchange()
        io.read()
    for state, target in seen:
        if state is not DriveState.OPERATION_ENABLED:
            assert target == 1000
    assert seen[-1] == (DriveState.OPERATION_ENABLED, 50_000)

"""One belt: a late plant step or a stalled emulator loses no belt travel (shared/notes/realtime-grip-offset.md).

The encoder counts the belt; the X-ray lines, the jobs and the controller's tracking follow that count. The
robot twin's devices must lie where the count says, also after a step that came 50 ms late (a loaded host),
and the emulator must hand its slaves the whole time of a stall, not drop the periods it skips.
"""

from __future__ import annotations

from typing import Any

import pytest

from cell.config import CellConfig
from cell.io.ethercat.fake.chain import build_fake_bus
from cell.io.ethercat.fake.slave_models import EncoderSlave
from cell.run.assemble import home_counts
from cell.run.twin import SimOptions, build_plant
from cell.sim.ethercat import emulator
from cell.sim.ethercat.emulator import Ticker, build_chain


def test_a_plant_step_across_a_50ms_gap_keeps_every_device_where_the_encoder_puts_it() -> None:
    cfg = CellConfig()
    bus = build_fake_bus(cfg, home_counts(cfg))
    opts = SimOptions(devices=8, seed=4, progress=False, hmi=False)
    plant = build_plant(cfg, bus.models, opts, lambda line: None)
    enc = next(m for m in bus.models if isinstance(m, EncoderSlave))
    speed = 350.0
    plant.set_belt_speed(speed)
    starts = {d.device_id: d.start_x_mm for d in plant.devices.values()}
    t_ns = 0

    def step(dt_s: float) -> None:
        nonlocal t_ns
        enc.position_counts += speed * cfg.belt.encoder_counts_per_mm * dt_s  # what the slave counts
        t_ns += round(dt_s * 1e9)
        plant.step(dt_s, t_ns)

    for _ in range(6000):  # 2.1 m: the first devices are in the robot's zone, as bodies
        step(0.001)
    step(0.050)  # the host stalled: one long step
    for _ in range(300):
        step(0.001)
    travel = plant.travel_mm
    assert travel == pytest.approx(speed * 6.35, abs=0.01)
    assert plant.slip_mm() == pytest.approx(0.0, abs=1e-6)
    assert plant.summary()["longest_step_ms"] == pytest.approx(50.0)
    for k, x0 in starts.items():
        x, _y, _z, _yaw = plant.robot.device_pose_belt(k)
        assert x == pytest.approx(x0 + travel, abs=1.0), k


def test_an_emulator_that_stalls_hands_its_slaves_every_period_of_the_stall(monkeypatch: Any) -> None:
    chain = build_chain(CellConfig())
    seen: list[tuple[float, int]] = []
    ticker = Ticker(chain, on_tick=lambda dt_s, t_ns: seen.append((dt_s, t_ns)))
    now = [ticker.next_tick]
    monkeypatch.setattr(emulator.time, "monotonic_ns", lambda: now[0])
    for _ in range(10):
        now[0] += 1_000_000
        ticker.run_due()
    now[0] += 137_000_000  # 137 ms without a look at the clock
    ticker.run_due()
    total = sum(dt for dt, _ in seen)
    assert total == pytest.approx((10 + 137 + 1) * 1e-3, abs=1e-9)  # the first period is due at once
    assert ticker.skipped_ticks == 136 - 20  # 136 periods behind: the last 20 run one by one, 116 as one
    stamps = [t for _, t in seen]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)


def test_the_run_s_grip_error_is_the_battery_devices_a_false_pick_is_counted_as_one() -> None:
    cfg = CellConfig()
    bus = build_fake_bus(cfg, home_counts(cfg))
    plant = build_plant(cfg, bus.models, SimOptions(devices=8, seed=4, progress=False, hmi=False), lambda line: None)
    devs = list(plant.devices.values())
    battery = next(d for d in devs if d.has_battery)
    free = next(d for d in devs if not d.has_battery)
    for d, err in ((battery, 1.5), (free, 120.0)):  # a cable gripped on its plug, far from its centre
        d.scanned, d.gripped_at_s, d.grip_error_mm = True, 1.0, err
    s = plant.summary()
    assert s["false_picks"] == 1
    assert s["grip_error_rms_mm"] == pytest.approx(1.5) and s["grip_error_max_mm"] == pytest.approx(1.5)


def test_an_emulator_catching_up_on_a_stall_answers_frames_between_its_periods(monkeypatch: Any) -> None:
    chain = build_chain(CellConfig())
    order: list[str] = []
    ticker = Ticker(chain, on_tick=lambda dt_s, t_ns: order.append("tick"))
    now = [ticker.next_tick]
    monkeypatch.setattr(emulator.time, "monotonic_ns", lambda: now[0])
    ticker.run_due(lambda: order.append("answer"))
    assert order == ["tick"]  # one period due: nothing to answer between
    order.clear()
    now[0] += 5_000_000  # 5 ms without a look: five periods due
    ticker.run_due(lambda: order.append("answer"))
    assert order == ["tick", "answer"] * 4 + ["tick"]  # an ESC answers while its application catches up

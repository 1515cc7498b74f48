"""The plant's ports: both sides that carry the wires between slaves and plant offer the same small protocol."""

from __future__ import annotations

import inspect
import uuid

import pytest

from cell.config.schema import CellConfig
from cell.io.ethercat.fake.chain import build_fake_bus
from cell.io.ethercat.fake.ports import PlantPorts, SlavePorts
from cell.sim.plantlink import LinkedSlaves, PlantLink


def _members(cls: type) -> set[str]:
    return {n for n, _ in inspect.getmembers(cls) if not n.startswith("_")}


@pytest.mark.parametrize("side", [SlavePorts, LinkedSlaves])
def test_each_side_offers_every_port(side: type) -> None:
    wanted = {n for n in vars(PlantPorts) if not n.startswith("_")}
    assert wanted == {"actual_counts", "target_counts", "valve_on", "belt_counts", "set_item_sealed", "set_belt_speed"}
    assert wanted <= _members(side)


def test_the_slave_ports_read_and_write_the_models() -> None:
    bus = build_fake_bus(CellConfig())
    ports: PlantPorts = SlavePorts(bus.models)
    sp = SlavePorts(bus.models)
    assert [ports.actual_counts(k) for k in range(3)] == [d.drive.position_actual for d in sp.drives]
    assert not ports.valve_on
    ports.set_belt_speed(123.0)
    ports.set_item_sealed(True)
    assert sp.encoder.speed_mm_s == 123.0 and sp.dio.wiring.item_sealed
    with pytest.raises(ValueError, match="3 drives"):
        SlavePorts(bus.models[:2])


def test_the_linked_slaves_are_ports() -> None:
    owner = PlantLink.create(f"cell-plnk-test-{uuid.uuid4().hex[:8]}")
    try:
        ports: PlantPorts = LinkedSlaves(PlantLink.attach(owner.name))
        assert ports.actual_counts(0) == 0 and not ports.valve_on
    finally:
        owner.close()


class _StillRobot:
    """A robot model that stands where its joints are told and holds whatever the valve says."""

    def __init__(self) -> None:
        import numpy as np

        self.joint_angles_rad = np.zeros(3)
        self.valve = False

    def step(self, dt_s: float, joint_targets_rad: object, belt_speed_mm_s: float) -> None:
        self.joint_angles_rad = joint_targets_rad

    def cup_position_belt_mm(self) -> tuple[float, float, float]:
        return (0.0, 0.0, 0.0)

    def set_valve(self, on: bool) -> None:
        self.valve = on

    @property
    def held_device(self) -> int | None:
        return None

    @property
    def vacuum_ok(self) -> bool:
        return self.valve

    def device_pose_belt(self, device_id: int) -> tuple[float, float, float, float]:
        return (0.0, 0.0, 0.0, 0.0)

    def in_bin(self, device_id: int) -> bool:
        return False


def test_the_plant_twin_runs_on_linked_ports_as_on_the_models() -> None:
    """The twin's plant reads the link's wires and answers on it (the two-process real-time run)."""
    from cell.io.ethercat.cia402 import PositionScaling
    from cell.sim.plant import SimPlant

    cfg = CellConfig()
    owner = PlantLink.create(f"cell-plnk-test-{uuid.uuid4().hex[:8]}")
    try:
        emu = PlantLink.attach(owner.name)
        ports = LinkedSlaves(PlantLink.attach(owner.name))
        robot = _StillRobot()
        plant = SimPlant(cfg, ports, [], robot, belt_speed_mm_s=250.0)
        sc = PositionScaling.for_arms(cfg.robot.drive)
        counts = tuple(s.to_counts(0.3) for s in sc)
        emu.publish(1_000_000, counts, counts, True, 20.0 * cfg.belt.encoder_counts_per_mm)  # type: ignore[arg-type]
        ports.refresh()
        plant.step(0.001, 1_000_000)
        ports.push()
        assert plant.travel_mm == pytest.approx(20.0)
        assert list(plant.joint_targets_rad()) == pytest.approx([0.3, 0.3, 0.3], abs=1e-4)
        sealed, speed, _ = emu.plant_inputs()
        assert sealed == (True,) and speed == 250.0  # the valve was on, the robot's vacuum holds
    finally:
        owner.close()

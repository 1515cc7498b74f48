"""The plant link between the emulator's slaves and the plant twin in another process."""

from __future__ import annotations

import uuid

from cell.sim.plantlink import LinkedSlaves, PlantLink


def test_the_wires_the_emulator_writes_reach_the_plant_and_its_answers_come_back() -> None:
    owner = PlantLink.create(f"cell-plnk-test-{uuid.uuid4().hex[:8]}")
    try:
        emu = PlantLink.attach(owner.name)
        slaves = LinkedSlaves(PlantLink.attach(owner.name), valve_bit=2)
        emu.publish(123_000_000, (10, 20, 30), (11, 21, 31), True, 4567.5)
        assert slaves.refresh() == (1, 123_000_000)
        assert [slaves.actual_counts(k) for k in range(3)] == [10, 20, 30]
        assert [slaves.target_counts(k) for k in range(3)] == [11, 21, 31]
        assert slaves.valve_on
        assert slaves.belt_counts == 4567.5
        slaves.set_item_sealed(True)
        slaves.set_belt_speed(350.0)
        slaves.push()
        sealed, speed, seq = emu.plant_inputs()
        assert sealed == (True,) and speed == 350.0 and seq == 1
        emu.publish(124_000_000, (1, 2, 3), (1, 2, 3), False, 4571.0)
        assert slaves.refresh() == (2, 124_000_000)
        assert not slaves.valve_on
    finally:
        owner.close()


def test_a_link_that_never_saw_a_period_reads_as_nothing_yet() -> None:
    owner = PlantLink.create(f"cell-plnk-test-{uuid.uuid4().hex[:8]}")
    try:
        slaves = LinkedSlaves(PlantLink.attach(owner.name), valve_bit=0)
        assert slaves.refresh() == (0, 0)
    finally:
        owner.close()


def test_a_link_for_a_line_carries_every_robot_s_wires_and_each_vacuum_back() -> None:
    owner = PlantLink.create(f"cell-plnk-test-{uuid.uuid4().hex[:8]}", robots=2)
    try:
        emu = PlantLink.attach(owner.name)
        assert emu.robots == 2
        first = LinkedSlaves(PlantLink.attach(owner.name))
        views = first.views()
        assert views[0] is first and [v.robot for v in views] == [0, 1]
        emu.publish(5_000_000, (1, 2, 3, 4, 5, 6), (11, 12, 13, 14, 15, 16), (False, True), 99.5)
        assert first.refresh() == (1, 5_000_000)  # one refresh serves every robot's view
        assert [views[1].actual_counts(k) for k in range(3)] == [4, 5, 6]
        assert [views[1].target_counts(k) for k in range(3)] == [14, 15, 16]
        assert [views[0].actual_counts(k) for k in range(3)] == [1, 2, 3]
        assert (views[0].valve_on, views[1].valve_on) == (False, True)
        assert views[1].belt_counts == 99.5
        views[1].set_item_sealed(True)
        views[0].set_belt_speed(700.0)
        first.push()
        assert emu.plant_inputs() == ((False, True), 700.0, 1)
    finally:
        owner.close()

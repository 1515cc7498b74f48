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


def _write_plant_half(name: str, seconds: float) -> None:
    import time

    link = PlantLink.attach(name)
    seq, end = 1, time.monotonic() + seconds
    while time.monotonic() < end:
        link.set_plant((True, True), 700.0, seq)
        seq += 1
    link.close()


def _write_emulator_half(name: str, seconds: float) -> None:
    import time

    link = PlantLink.attach(name)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        link.publish(7, (1, 2, 3, 4, 5, 6), (1, 2, 3, 4, 5, 6), (True, True), 99.5)
    link.close()


def test_a_reader_never_takes_a_half_written_period_from_either_side() -> None:
    # struct.pack_into zero-fills before it writes: a reader without the seqlock's check saw a belt at
    # 0 mm/s and the vacuum switch off for a period now and then (the devices on the twin's belt fell
    # behind the encoder by millimetres each time, on the wall clock only).
    import multiprocessing
    import time

    owner = PlantLink.create(f"cell-plnk-test-{uuid.uuid4().hex[:8]}", robots=2)
    ctx = multiprocessing.get_context("fork")
    writers = [ctx.Process(target=f, args=(owner.name, 1.0)) for f in (_write_plant_half, _write_emulator_half)]
    try:
        emu = PlantLink.attach(owner.name)
        plant = PlantLink.attach(owner.name)
        for w in writers:
            w.start()
        while emu.plant_inputs()[2] == 0 or plant.wires()[0] == 0:
            time.sleep(0.001)
        reads = 0
        while writers[0].is_alive() and writers[1].is_alive():
            sealed, speed, _ = emu.plant_inputs()
            wires = plant.wires()
            assert sealed == (True, True) and speed == 700.0
            assert wires[2] == 99.5 and wires[3:10] == (1, 2, 3, 1, 2, 3, 1)
            reads += 1
        assert reads > 1000
    finally:
        for w in writers:
            w.join(5.0)
        owner.close()


def test_a_plant_that_wakes_late_takes_every_period_it_missed_in_order() -> None:
    # A late plant used to take only the latest period and ramp the drives' targets straight across the
    # stall; with the periods it steps through the path the drives took.
    from cell.sim.plantlink import HISTORY

    owner = PlantLink.create(f"cell-plnk-test-{uuid.uuid4().hex[:8]}")
    try:
        emu = PlantLink.attach(owner.name)
        slaves = LinkedSlaves(PlantLink.attach(owner.name))
        emu.publish(1_000_000, (0, 0, 0), (0, 0, 0), False, 0.0)
        assert slaves.refresh() == (1, 1_000_000)
        for k in range(2, 12):
            emu.publish(k * 1_000_000, (k, 2 * k, 3 * k), (k, k, k), k % 2 == 0, 0.7 * k)
        missed = slaves.missed()
        assert [int(w[0]) for w in missed] == list(range(2, 12))
        assert [int(w[1]) for w in missed] == [k * 1_000_000 for k in range(2, 12)]
        assert slaves.take(missed[4]) == (6, 6_000_000)
        assert [slaves.actual_counts(a) for a in range(3)] == [6, 12, 18] and slaves.valve_on
        assert slaves.belt_counts == 0.7 * 6
        assert [int(w[0]) for w in slaves.missed()] == list(range(7, 12))  # after the one taken
        for k in range(12, 12 + HISTORY + 40):
            emu.publish(k * 1_000_000, (k, k, k), (k, k, k), False, 0.0)
        behind = slaves.missed()  # more than the history behind: the newest HISTORY periods
        assert len(behind) == HISTORY and int(behind[-1][0]) == 11 + HISTORY + 40
    finally:
        owner.close()

"""A line of several robots on one belt (decision 0029): the jobs shared, the layout checked, the ledger kept.

Lockstep scenarios against the kinematic plant: the real controller with one pick cycle per robot on the fake
bus (3 drives and an I/O terminal per robot, one encoder).
"""

from __future__ import annotations

import tomllib

import pytest

from cell.config.line import line_chain, line_problems, with_robots
from cell.config.loader import check_mapping, to_toml
from cell.config.schema import CellConfig
from cell.io.ethercat.fake.drive_model import ERR_OVERCURRENT
from cell.io.links.endpoint import Command
from cell.sim.lockstep import Device, Where
from cell.states.ledger import MissReason, Outcome
from cell.states.line import line_state
from tests.states.rig import Rig

TWO = with_robots(CellConfig(), 2)


def _burst(n: int, spacing_mm: float) -> list[Device]:
    return [Device(i + 1, x_mm=-200.0 - spacing_mm * i, y_mm=400.0 + (-1) ** i * 120.0) for i in range(n)]


def _ends_by_job(rig: Rig) -> dict[int, list[tuple[int, Outcome, MissReason | None]]]:
    out: dict[int, list[tuple[int, Outcome, MissReason | None]]] = {}
    for m in rig.machines:
        for e in m.ledger:
            out.setdefault(e.job_id, []).append((e.robot, e.outcome, e.reason))
    return out


def _each_job_ends_once_passed_only_downstream(rig: Rig, jobs: int) -> None:
    """Every job: passed by robots 0..k-1 (in that order), ended (picked or missed) by robot k, nothing more."""
    ends = _ends_by_job(rig)
    assert len(ends) == jobs
    for job, rows in ends.items():
        rows.sort()
        robots = [r for r, _, _ in rows]
        assert robots == list(range(len(rows))), (job, rows)
        assert all(o is Outcome.PASSED for _, o, _ in rows[:-1]), (job, rows)
        assert rows[-1][1] in (Outcome.PICKED, Outcome.MISSED), (job, rows)


def _done(rig: Rig, devices: list[Device]) -> bool:
    return (all(d.where is not Where.UPSTREAM for d in devices)
            and all(d.where is not Where.ON_BELT or d.x_mm > 3600.0 for d in devices)
            and all(m.active is None for m in rig.machines))


def test_a_burst_too_close_for_one_robot_is_fully_picked_by_two_each_device_by_exactly_one() -> None:
    one = Rig(_burst(8, 150.0))
    assert one.run_until(lambda: _done(one, one.plant.devices), 30.0, step_s=0.05)
    assert one.missed(), "the burst must be too close for one robot"

    devices = _burst(8, 150.0)
    rig = Rig(devices, TWO)
    assert rig.run_until(lambda: _done(rig, devices), 30.0, step_s=0.05)
    assert rig.missed() == {}
    assert sorted(rig.picked()) == [d.device_id for d in devices]
    assert all(d.where is Where.IN_BIN for d in devices)
    by_robot = {m.robot: [e.device_id for e in m.ledger if e.outcome is Outcome.PICKED] for m in rig.machines}
    assert by_robot[0] and by_robot[1], by_robot  # both robots picked
    assert not set(by_robot[0]) & set(by_robot[1])
    assert all(d.robot == (0 if d.device_id in by_robot[0] else 1) for d in devices)  # the plant agrees
    _each_job_ends_once_passed_only_downstream(rig, len(devices))
    assert rig.executive.stats.task_errors == 0


def test_a_robot_faulted_mid_run_leaves_its_jobs_to_the_next_and_the_ledger_says_so() -> None:
    devices = [Device(i + 1, x_mm=-200.0 - 700.0 * i, y_mm=400.0) for i in range(5)]
    rig = Rig(devices, TWO)
    first, second = rig.machines
    assert rig.run_until(lambda: first.state == "approach", 12.0)
    rig.run(0.05)
    rig.bus.raise_drive_error(1, ERR_OVERCURRENT)  # robot 1's first drive (chain position 1)
    assert rig.run_until(lambda: first.state == "fault", 0.5)
    assert second.state not in ("fault", "estop")
    assert rig.run_until(lambda: _done(rig, devices), 30.0, step_s=0.05)
    assert first.state == "fault"
    assert rig.missed() == {}
    assert all(d.where is Where.IN_BIN for d in devices)
    passed = [(e.job_id, e.reason) for e in first.ledger if e.outcome is Outcome.PASSED]
    assert passed and all(r is MissReason.FAULT for _, r in passed)  # the one it was on, and every later one
    assert len(passed) == len(devices) - sum(1 for e in first.ledger if e.outcome is Outcome.PICKED)
    assert {e.job_id for e in second.ledger if e.outcome is Outcome.PICKED} >= {j for j, _ in passed}
    _each_job_ends_once_passed_only_downstream(rig, len(devices))
    snap = rig.controller.snapshot()
    assert snap.state == "fault" and snap.fault.startswith("robot 1: drive fault")
    assert [r.state for r in snap.robots] == ["fault", "idle"]
    assert snap.robots[0].passed == len(passed) and snap.robots[1].picked >= len(passed)


def test_a_command_goes_to_every_robot_or_to_the_one_it_names() -> None:
    rig = Rig([], TWO)
    assert rig.run_until(lambda: all(m.state == "idle" for m in rig.machines), 3.0)
    ok, why = rig.controller._operator("estop", {"robot": 2})
    assert ok, why
    rig.run(0.01)
    assert [m.state for m in rig.machines] == ["idle", "estop"]
    assert rig.controller.state == "estop"
    ok, why = rig.controller._operator("reset", {"robot": 3})
    assert not ok and "1 to 2" in why
    ok, why = rig.controller._operator("reset", {})
    assert ok and "robot 1" in why  # robot 1 refuses (nothing to reset), robot 2 resets
    assert rig.run_until(lambda: all(m.state == "idle" for m in rig.machines), 3.0)


def test_the_line_state_is_its_most_severe_robot_state() -> None:
    assert line_state(["track"]) == "track"
    assert line_state(["idle", "fault"]) == "fault"
    assert line_state(["estop", "fault"]) == "estop"
    assert line_state(["idle", "grip"]) == "grip"
    assert line_state(["idle", "idle"]) == "idle"


def test_a_layout_whose_robots_could_meet_is_refused_at_start_up_and_by_the_check() -> None:
    close = with_robots(CellConfig(), 2, pitch_mm=800.0)
    problems = line_problems(close)
    assert problems and "robot 2's working volume meets robot 1's by 100 mm" in problems[0][1]
    with pytest.raises(ValueError, match="working volume meets"):
        Rig([], close)
    _cfg, found = check_mapping(tomllib.loads(to_toml(close)))
    assert any("working volume meets" in p.message for p in found)
    assert line_problems(TWO) == []


def test_a_line_in_toml_reads_back_equal_and_a_chain_without_its_slaves_is_refused() -> None:
    three = with_robots(CellConfig(), 3)
    assert three.ethercat.chain == line_chain(3) and len(three.ethercat.chain) == 13
    assert three.belt.length_mm >= three.placements()[-1].x_mm + 1000.0
    back, problems = check_mapping(tomllib.loads(to_toml(three)))
    assert problems == [] and back == three
    assert [three.for_robot(k).layout.robot_x_mm for k in range(3)] == [2000.0, 3000.0, 4000.0]
    data = tomllib.loads(to_toml(three))
    data["ethercat"]["chain"] = list(line_chain(2))
    _cfg, problems = check_mapping(data)
    assert any(p.path == "ethercat.chain" and "9 drives" in p.message for p in problems)
    data = tomllib.loads(to_toml(three))
    data["layout"]["robot_x_mm"] = 1800.0  # a second place for the first robot's base
    _cfg, problems = check_mapping(data)
    assert any(p.path == "layout.robot_x_mm" and "1800" in p.message for p in problems)
    del data["layout"]["robot_x_mm"]
    data["line"]["robots"][0]["x_mm"] = 1900.0
    moved, problems = check_mapping(data)
    assert problems == [] and moved.layout.robot_x_mm == 1900.0  # [layout] is the first robot's view


def test_one_robot_made_by_with_robots_is_the_default_cell() -> None:
    assert with_robots(CellConfig(), 1) == CellConfig()
    assert with_robots(TWO, 1) == CellConfig()  # the two-robot belt (4 m) is the default one


def test_a_command_record_names_the_line_state() -> None:
    rig = Rig([], TWO)
    assert rig.run_until(lambda: all(m.state == "idle" for m in rig.machines), 3.0)

    class Once:
        name = "test"

        def __init__(self) -> None:
            self.sent = False
            self.replies: list[tuple[bool, str]] = []

        def take_command(self, now_ns: int, state: str, fault: str) -> Command | None:
            if self.sent:
                return None
            self.sent = True
            return Command("pause", {}, 1)

        def reply(self, cmd: Command, ok: bool, reason: str) -> None:
            self.replies.append((ok, reason))

    src = Once()
    rig.controller.commands = (src,)
    rig.run(0.01)
    assert src.replies and src.replies[0][0]
    assert rig.controller.audit[-1].command == "pause" and rig.controller.audit[-1].state == "idle"
    assert rig.run_until(lambda: all(m.state == "paused" for m in rig.machines), 1.0)

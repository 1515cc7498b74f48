"""Lockstep scenarios: the controller, state machine and drives against the kinematic plant."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest

from cell.config.schema import CellConfig
from cell.io.ethercat.fake.drive_model import ERR_OVERCURRENT
from cell.io.links.jobs import Job
from cell.sim.lockstep import Device, Where
from cell.states.ledger import MissReason, Outcome
from cell.states.names import STATES, State
from tests.states.rig import Rig


def _stream(n: int, spacing_mm: float, battery_share: float = 0.7, seed: int = 1) -> list[Device]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        out.append(Device(i + 1, x_mm=-200.0 - spacing_mm * i, y_mm=float(rng.uniform(150.0, 650.0)),
                          angle_rad=float(rng.uniform(-np.pi, np.pi)), height_mm=float(rng.uniform(6.0, 12.0)),
                          has_battery=bool(rng.random() < battery_share)))
    return out


def _accounted(rig: Rig, battery_devices: list[int]) -> None:
    """Every job the controller received ended in exactly one ledger entry."""
    ids = [e.device_id for e in rig.machine.ledger]
    assert len(ids) == len(set(ids))
    assert sorted(ids) == sorted(battery_devices)


def test_one_device_is_picked_and_dropped_in_the_bin() -> None:
    rig = Rig([Device(1, x_mm=-200.0, y_mm=400.0)])
    assert rig.run_until(lambda: rig.state == "idle", 3.0), rig.machine.fault_reason
    assert rig.run_until(lambda: rig.plant.devices[0].where is Where.IN_BIN, 10.0), rig.states_seen
    assert rig.picked() == [1]
    for state in ("approach", "track", "grip", "lift", "place", "release"):
        assert state in rig.states_seen


@pytest.mark.parametrize(("hover_mm", "lift_mm"), [(40.0, 60.0), (30.0, 0.0)])
def test_a_pick_works_with_a_separate_descent_or_without_a_straight_lift(hover_mm: float, lift_mm: float) -> None:
    base = CellConfig()
    cfg = dataclasses.replace(base, pick=dataclasses.replace(base.pick, hover_mm=hover_mm, lift_mm=lift_mm))
    rig = Rig([Device(1, x_mm=-200.0, y_mm=400.0)], cfg)
    assert rig.run_until(lambda: rig.plant.devices[0].where is Where.IN_BIN, 12.0), rig.states_seen
    assert rig.picked() == [1]


def test_a_steady_stream_at_0_35_m_s_picks_every_battery_device_within_2_mm() -> None:
    devices = _stream(16, spacing_mm=600.0)
    rig = Rig(devices)
    last = devices[-1]
    assert rig.run_until(lambda: last.where is not Where.UPSTREAM and last.x_mm > 2700.0, 60.0, step_s=0.05)
    battery = [d.device_id for d in devices if d.has_battery]
    assert len(battery) >= 8
    assert {d.device_id for d in devices if d.where is Where.IN_BIN} == set(battery)
    assert all(d.where in (Where.ON_BELT, Where.PASSED) for d in devices if not d.has_battery)
    _accounted(rig, battery)
    errors = [e.grip_error_mm for e in rig.machine.ledger if e.grip_error_mm is not None]
    assert len(errors) == len(battery)
    assert float(np.sqrt(np.mean(np.square(errors)))) <= 2.0
    assert rig.executive.stats.task_errors == 0


def test_a_burst_of_close_devices_records_the_ones_it_cannot_pick() -> None:
    devices = [Device(i + 1, x_mm=-200.0 - 120.0 * i, y_mm=400.0 + (-1) ** i * 120.0) for i in range(10)]
    rig = Rig(devices)
    assert rig.run_until(lambda: all(d.where is not Where.UPSTREAM for d in devices) and
                         all(d.where is not Where.ON_BELT or d.x_mm > 2600.0 for d in devices)
                         and rig.machine.active is None, 30.0, step_s=0.05)
    picked, missed = rig.picked(), rig.missed()
    assert picked and missed
    assert set(missed.values()) <= {MissReason.TOO_CLOSE.value, MissReason.ALREADY_PAST.value}
    _accounted(rig, [d.device_id for d in devices])
    assert all(d.where is Where.IN_BIN for d in devices if d.device_id in picked)


def test_on_a_fast_belt_devices_left_too_late_are_recorded_so_not_as_out_of_reach() -> None:
    devices = [Device(i + 1, x_mm=-200.0 - 150.0 * i, y_mm=400.0 + (-1) ** i * 280.0) for i in range(10)]
    rig = Rig(devices, belt_speed_mm_s=700.0)
    assert rig.run_until(lambda: len(rig.machine.ledger) == len(devices), 20.0, step_s=0.05)
    picked, missed = rig.picked(), rig.missed()
    assert picked and missed
    assert set(missed.values()) <= {MissReason.TOO_CLOSE.value, MissReason.ALREADY_PAST.value}, missed


@pytest.mark.parametrize("gap_mm", [80.0, 150.0, 300.0])
def test_a_thin_device_that_seals_only_on_the_retry_at_the_reach_s_end_is_a_recorded_miss_not_a_fault(
        gap_mm: float) -> None:
    # At 0.7 m/s the second device is gripped late in the window, at the belt's far lane; 4 mm tall, it seals only
    # when the retry presses deeper. Following it that long would end the lift where no place move leaves from.
    devices = [Device(1, x_mm=-200.0, y_mm=400.0), Device(2, x_mm=-200.0 - gap_mm, y_mm=680.0, height_mm=4.0)]
    rig = Rig(devices, belt_speed_mm_s=700.0)
    assert rig.run_until(lambda: len(rig.machine.ledger) == 2 and rig.state == "idle", 10.0, step_s=0.05), \
        rig.machine.fault_reason
    assert "fault" not in rig.states_seen
    outcome = {e.device_id: (e.outcome, e.reason) for e in rig.machine.ledger}
    assert outcome[1] == (Outcome.PICKED, None)
    # Picked when the retry's seal still leaves a place move, else missed with that reason and left on the belt.
    assert outcome[2] in ((Outcome.PICKED, None), (Outcome.MISSED, MissReason.SEAL_OUT_OF_REACH))
    assert (devices[1].where is Where.IN_BIN) == (outcome[2][0] is Outcome.PICKED)
    if gap_mm == 80.0:  # (150 mm before #19 shortened the pick: the retry's seal then came too late too)
        assert outcome[2][1] is MissReason.SEAL_OUT_OF_REACH
    if gap_mm == 300.0:
        assert outcome[2][0] is Outcome.PICKED


def test_the_belt_stops_while_the_grip_tracks_it_and_restarts() -> None:
    rig = Rig([Device(1, x_mm=-200.0, y_mm=400.0)])
    assert rig.run_until(lambda: rig.state == "grip", 12.0)
    rig.plant.set_belt_speed(0.0)
    rig.run(1.0)
    dev = rig.plant.devices[0]
    assert rig.state in ("grip", "lift", "place", "release", "idle")  # tracking followed the stopped belt
    rig.plant.set_belt_speed(350.0)
    assert rig.run_until(lambda: dev.where is Where.IN_BIN, 5.0), rig.states_seen
    entry = rig.machine.ledger[0]
    assert entry.outcome is Outcome.PICKED and entry.grip_error_mm is not None and entry.grip_error_mm < 2.0


def test_a_vacuum_that_never_seals_is_retried_once_then_abandoned_with_reason() -> None:
    rig = Rig([Device(1, x_mm=-200.0, y_mm=400.0, sealable=False)])
    assert rig.run_until(lambda: len(rig.machine.ledger) == 1, 15.0)
    assert rig.machine.active is None
    assert rig.missed() == {1: MissReason.VACUUM_NEVER_SEALED.value}
    events = rig.machine.events
    t_grip = next(t for t, s in events if s == "grip")
    t_lift = next(t for t, s in events if s == "lift")
    timeout_ns = rig.cfg.pick.vacuum_timeout_ms * 1e6
    search_ns = rig.cfg.pick.search_mm / rig.cfg.pick.search_speed_mm_s * 1e9
    # the search down to the grip height, the first wait there and one deeper retry
    assert t_lift - t_grip == pytest.approx(search_ns + 2 * timeout_ns, abs=2e6)
    assert rig.run_until(lambda: rig.state == "idle", 2.0)
    assert rig.plant.devices[0].where in (Where.ON_BELT, Where.PASSED)


def test_a_drive_fault_mid_move_faults_then_a_reset_resumes_picking() -> None:
    devices = [Device(1, x_mm=-200.0, y_mm=400.0), Device(2, x_mm=-1800.0, y_mm=400.0)]
    rig = Rig(devices)
    assert rig.run_until(lambda: rig.state == "approach", 12.0)
    rig.run(0.05)
    rig.bus.raise_drive_error(2, ERR_OVERCURRENT)
    assert rig.run_until(lambda: rig.state == "fault", 0.5)
    assert "0x2310" in rig.machine.fault_reason
    assert rig.missed() == {1: MissReason.FAULT.value}
    rig.run(0.2)
    assert all(not d.enabled for d in rig.io.drives)  # quick-stopped
    rig.machine.request_reset()
    assert rig.run_until(lambda: rig.state == "idle", 3.0), (rig.states_seen, rig.machine.fault_reason)
    assert rig.run_until(lambda: devices[1].where is Where.IN_BIN, 12.0), rig.states_seen
    assert rig.picked() == [2]


@pytest.mark.parametrize("state", STATES)
def test_e_stop_is_reached_from_every_state(state: str) -> None:
    rig = Rig([Device(1, x_mm=-200.0, y_mm=400.0)])
    if state == "paused":
        assert rig.run_until(lambda: rig.state == "idle", 3.0)
        rig.machine.request_pause()
    if state == "fault":
        assert rig.run_until(lambda: rig.state == "idle", 3.0)
        rig.bus.raise_drive_error(1, ERR_OVERCURRENT)
    if state == "estop":
        rig.machine.request_estop()
    reached = rig.run_until(lambda: rig.state == state, 15.0, step_s=0.001)
    assert reached, (state, rig.states_seen)
    rig.machine.request_estop()
    rig.run(0.002)
    assert rig.state == "estop"
    rig.run(0.3)
    assert all(not d.enabled for d in rig.io.drives)
    rig.machine.request_reset()
    assert rig.run_until(lambda: rig.state == "idle", 3.0)


def test_a_job_for_an_unreachable_position_is_skipped_with_reason() -> None:
    rig = Rig([])
    assert rig.run_until(lambda: rig.state == "idle", 3.0)
    count = rig.plant.encoder_count
    rig.queue.push(Job(7, 70, (0.0, -350.0), (140.0, 70.0), 0.0, count, 0, 0))  # far off the belt's edge
    rig.run(0.1)
    assert rig.missed() == {70: MissReason.OUT_OF_REACH.value}
    assert rig.state == "idle"


def test_an_overflowing_job_queue_is_counted_and_every_device_is_accounted_for() -> None:
    # Five devices side by side cross the scan line in the same cycle: five jobs between two pops.
    devices = [Device(i + 1, x_mm=-300.0, y_mm=100.0 + 150.0 * i, width_mm=60.0, length_mm=100.0) for i in range(5)]
    rig = Rig(devices, queue_capacity=2)
    assert rig.run_until(lambda: all(d.scanned for d in devices), 5.0)
    rig.run(8.0)
    overflow = rig.queue.overflows
    assert overflow >= 1
    seen = {e.device_id for e in rig.machine.ledger}
    lost = {j.device_id for j in rig.queue.rejected}
    assert seen | lost == {d.device_id for d in devices} and not seen & lost
    assert rig.machine.counters.jobs_seen + overflow == len(devices)


def test_pause_holds_at_idle_and_resume_goes_on() -> None:
    rig = Rig([Device(1, x_mm=-900.0, y_mm=400.0)])
    assert rig.run_until(lambda: rig.state == "idle", 3.0)
    rig.machine.request_pause()
    rig.run(0.01)
    assert rig.state == "paused"
    rig.run(1.0)
    assert rig.state == "paused"
    rig.machine.request_resume()
    assert rig.run_until(lambda: rig.plant.devices[0].where is Where.IN_BIN, 12.0)


def test_a_setpoint_outside_the_workspace_faults_the_cell_instead_of_reaching_the_drives() -> None:
    rig = Rig([])
    assert rig.run_until(lambda: rig.state == "idle", 3.0)
    held = [d.actual_rad for d in rig.io.drives]
    rig.machine._last_setpoint = (0.0, 0.0, -2000.0)  # what a broken plan would ask for
    rig.run(0.01)
    assert rig.state == "fault" and "outside the workspace" in rig.machine.fault_reason
    assert rig.controller.setpoint_faults >= 1
    assert [d.actual_rad for d in rig.io.drives] == pytest.approx(held, abs=1e-3)


def test_after_an_e_stop_while_holding_a_device_the_reset_takes_it_to_the_bin() -> None:
    rig = Rig([Device(1, x_mm=-200.0, y_mm=400.0)])
    assert rig.run_until(lambda: rig.state == "place", 12.0)
    rig.run(0.05)
    assert rig.plant.devices[0].where is Where.HELD
    rig.machine.request_estop()
    rig.run(0.5)
    assert rig.state == "estop" and rig.plant.devices[0].where is Where.HELD  # not dropped on the belt
    rig.machine.request_reset()
    assert rig.run_until(lambda: rig.state == "idle", 5.0), (rig.states_seen, rig.machine.fault_reason)
    assert rig.plant.devices[0].where is Where.IN_BIN
    assert rig.missed() == {1: MissReason.ESTOP.value}


def test_devices_on_a_belt_at_twice_the_papers_speed_are_picked() -> None:
    devices = [Device(1, x_mm=-200.0, y_mm=400.0), Device(2, x_mm=-900.0, y_mm=300.0)]
    rig = Rig(devices, belt_speed_mm_s=700.0)
    assert rig.run_until(lambda: len(rig.machine.ledger) == 2, 10.0)
    assert rig.picked() == [1, 2], rig.missed()
    assert all(d.where is Where.IN_BIN for d in devices)


class _LatePlanner:
    """The inline planner, with the answers to requests made while ``late()`` holds back ``late_polls``
    polls: a planner process on a loaded host."""

    def __init__(self, cfg: CellConfig, late_polls: int, late: Callable[[], bool]) -> None:
        from cell.states.planner import InlinePlanner

        self.inner = InlinePlanner(cfg)
        self.late_polls = late_polls
        self.late = late
        self._waits: dict[int, int] = {}

    def submit(self, request: object) -> int:
        ticket = self.inner.submit(request)  # type: ignore[arg-type]
        if self.late():
            self._waits[ticket] = self.late_polls
        return ticket

    def poll(self, ticket: int) -> object:
        left = self._waits.get(ticket, 0)
        if left > 0:
            self._waits[ticket] = left - 1
            return None
        self._waits.pop(ticket, None)
        return self.inner.poll(ticket)

    def close(self) -> None:
        self.inner.close()


def test_a_place_move_that_comes_late_holds_the_cup_at_the_reach_s_end_instead_of_faulting() -> None:
    """Waiting for its place move, the cup follows the belt only to the pick window's end: the wall-clock cell
    on a loaded 2-core host once followed it out of the workspace at 0.7 m/s (a setpoint fault)."""
    cfg = CellConfig()
    devices = [Device(1, x_mm=-200.0, y_mm=400.0), Device(2, x_mm=-500.0, y_mm=300.0)]  # the 2nd gripped late
    rigs: list[Rig] = []
    late = _LatePlanner(cfg, 450, lambda: bool(rigs) and rigs[0].state == "lift")  # the place move of a lift
    rig = Rig(devices, belt_speed_mm_s=700.0, planner=late)  # type: ignore[arg-type]
    rigs.append(rig)
    assert rig.run_until(lambda: len(rig.machine.ledger) == 2, 12.0), (rig.states_seen, rig.machine.fault_reason)
    assert "fault" not in rig.states_seen, rig.machine.fault_reason
    assert rig.controller.setpoint_faults == 0
    assert rig.picked() == [1, 2], rig.missed()
    assert all(d.where is Where.IN_BIN for d in devices)
    # the report's account of the robot's time shows the waits (each lift's place move 450 polls late)
    assert 2 * 440 <= rig.machine.place_wait_cycles <= 2 * 460
    assert rig.machine.cycles_in[State.LIFT] >= rig.machine.place_wait_cycles


def _first_submit_only() -> Callable[[], bool]:
    """A ``late`` predicate for :class:`_LatePlanner`: true for the first request only (the first approach)."""
    submits = [0]

    def first() -> bool:
        submits[0] += 1
        return submits[0] == 1

    return first


def test_a_planner_late_for_one_admission_misses_that_job_and_the_robot_goes_on() -> None:
    """On a loaded host the planner once answered an admission after 0.5 s and the robot faulted (a second
    of a line's robot lost, and an operator's reset in a plant). A late answer now costs its job only
    ("planner late", passed on along a line); three in a row are a fault."""
    cfg = CellConfig()
    devices = [Device(1, x_mm=-200.0, y_mm=400.0), Device(2, x_mm=-900.0, y_mm=300.0)]
    rig = Rig(devices, planner=_LatePlanner(cfg, 100_000, _first_submit_only()))  # type: ignore[arg-type]
    assert rig.run_until(lambda: len(rig.machine.ledger) == 2, 12.0), (rig.states_seen, rig.machine.fault_reason)
    assert "fault" not in rig.states_seen, rig.machine.fault_reason
    assert rig.picked() == [2]
    assert rig.missed() == {1: MissReason.PLANNER_LATE.value}, rig.missed()


def test_a_planner_that_stays_silent_faults_the_robot_after_three_admissions() -> None:
    cfg = CellConfig()
    devices = [Device(k, x_mm=-200.0 - 400.0 * k, y_mm=400.0) for k in range(1, 5)]
    rig = Rig(devices, planner=_LatePlanner(cfg, 100_000, lambda: True))  # type: ignore[arg-type]
    assert rig.run_until(lambda: rig.state == "fault", 12.0), rig.states_seen
    assert "3 times in a row" in rig.machine.fault_reason
    assert list(rig.missed().values())[:2] == [MissReason.PLANNER_LATE.value] * 2, rig.missed()


def test_an_approach_planned_late_bends_to_meet_the_device_and_never_jumps_when_tracking_begins() -> None:
    """The plan's time 0 is its request; the approach begins when the answer comes. The belt's travel in
    between was missing from where the approach ended, and the setpoint jumped that far (28–260 mm at
    0.7 m/s, up to 35 m/s) when tracking began: the wall-clock arm then lagged and gripped off centre."""
    cfg = CellConfig()
    devices = [Device(1, x_mm=-300.0, y_mm=400.0)]
    rig = Rig(devices, belt_speed_mm_s=700.0, planner=_LatePlanner(cfg, 80, _first_submit_only()))  # type: ignore[arg-type]
    steps: list[float] = []
    last: tuple[float, float, float] | None = None
    for _ in range(4000):
        rig.run(0.001)
        p = rig.machine.out.setpoint_mm
        if p is not None and last is not None:
            steps.append(float(np.linalg.norm(np.subtract(p, last))))
        last = p
        if rig.machine.ledger:
            break
    assert rig.picked() == [1], (rig.missed(), rig.machine.fault_reason)
    assert max(steps) < 8.0, max(steps)  # mm in one 1 ms cycle: the moves' own peak is about 4.6
    entry = rig.machine.ledger[0]
    assert entry.grip_error_mm is not None and entry.grip_error_mm < 2.0


def test_an_approach_answered_too_late_to_bend_that_far_is_asked_for_again() -> None:
    cfg = CellConfig()
    devices = [Device(1, x_mm=-300.0, y_mm=400.0)]
    rig = Rig(devices, belt_speed_mm_s=700.0, planner=_LatePlanner(cfg, 150, _first_submit_only()))  # type: ignore[arg-type]
    assert rig.run_until(lambda: bool(rig.machine.ledger), 6.0)
    assert rig.machine.scheduler.replanned == 1  # 150 ms at 0.7 m/s: 105 mm, more than 60 mm to bend
    assert rig.picked() == [1], rig.missed()


def test_the_next_job_is_admitted_during_the_place_move_and_begins_as_soon_as_the_robot_is_free() -> None:
    """On the wall clock robot 1 of a line waited 1.6–2.6 s a run at the bin for its next admission's two
    plans (a loaded host answers in tens of milliseconds). The next job is now chosen, from the bin, as the
    place move ends, so only a robot with nothing to do waits for the planner."""
    cfg = CellConfig()
    devices = [Device(1, x_mm=-200.0, y_mm=400.0), Device(2, x_mm=-700.0, y_mm=300.0),
               Device(3, x_mm=-1200.0, y_mm=500.0)]
    rig = Rig(devices, belt_speed_mm_s=700.0, planner=_LatePlanner(cfg, 30, lambda: True))  # type: ignore[arg-type]
    idle_after_release: list[int] = []
    prev = rig.state
    for _ in range(12000):
        rig.run(0.001)
        if prev == "release" and rig.state == "idle":
            idle_after_release.append(0)
        if rig.state == "idle" and idle_after_release and prev == "idle":
            idle_after_release[-1] += 1
        prev = rig.state
        if len(rig.machine.ledger) == 3:
            break
    assert rig.picked() == [1, 2, 3], (rig.missed(), rig.machine.fault_reason)
    assert idle_after_release[:2] == [0, 0]  # devices 2 and 3: straight from the bin to their approach
    assert rig.machine.admission_wait_cycles <= 2 * 31 + 5  # device 1 waited for its two answers, no other


def test_a_pause_asked_for_during_the_place_move_returns_the_next_job_and_resume_picks_it() -> None:
    devices = [Device(1, x_mm=-200.0, y_mm=400.0), Device(2, x_mm=-450.0, y_mm=300.0)]
    rig = Rig(devices)
    assert rig.run_until(lambda: rig.state == "release", 12.0, step_s=0.001)
    assert rig.machine.scheduler.admitted is not None  # device 2, asked for ahead
    rig.machine.request_pause()
    assert rig.run_until(lambda: rig.state == "paused", 2.0), rig.states_seen
    assert rig.machine.scheduler.admitted is None and [j.device_id for j in rig.machine.scheduler.pending] == [2]
    rig.machine.request_resume()
    assert rig.run_until(lambda: len(rig.machine.ledger) == 2, 12.0)
    assert rig.picked() == [1, 2], rig.missed()


def test_an_e_stop_during_the_place_move_misses_the_job_admitted_ahead_once() -> None:
    devices = [Device(1, x_mm=-200.0, y_mm=400.0), Device(2, x_mm=-450.0, y_mm=300.0)]
    rig = Rig(devices)
    assert rig.run_until(lambda: rig.machine.scheduler.admitted is not None, 12.0, step_s=0.001)
    assert rig.state in ("place", "release")
    rig.machine.request_estop()
    rig.run(0.2)
    assert rig.state == "estop"
    assert rig.missed()[2] == MissReason.ESTOP.value and rig.machine.scheduler.admitted is None
    _accounted(rig, [1, 2])


def _displace_arm_beyond_its_range(rig: Rig, arm: int, beyond_deg: float) -> float:
    """With the drives off, arm ``arm`` (0-based) is carried ``beyond_deg`` past the low end of its joint
    range, as a quick stop from a fast move can carry it; the angle it now stands at (rad)."""
    from cell.io.ethercat.cia402 import PositionScaling

    cfg = rig.cfg
    lo = cfg.robot.limits.position_min_rad
    angle = lo - np.radians(beyond_deg)
    scaling = PositionScaling.for_arms(cfg.robot.drive)[arm]
    rig.bus.displace_drive(arm + 1, scaling.to_counts(angle))
    return float(angle)


def test_a_reset_brings_an_arm_that_a_stop_carried_past_its_range_back_and_picking_goes_on() -> None:
    """A wall-clock run (host stalls, watchdog trips) left an arm 8.5° past its range after a quick stop; the
    homing move was refused (joint limit) at every reset, and the robot stood for the rest of the belt."""
    devices = [Device(1, x_mm=-1500.0, y_mm=300.0)]
    rig = Rig(devices)
    assert rig.run_until(lambda: rig.state == "idle", 3.0)
    rig.machine.request_estop()
    rig.run(0.3)
    assert all(not d.enabled for d in rig.io.drives)
    angle = _displace_arm_beyond_its_range(rig, 2, 8.5)
    rig.run(0.05)
    rig.machine.request_reset()
    assert rig.run_until(lambda: rig.state == "idle", 5.0), (rig.states_seen, rig.machine.fault_reason)
    lo = CellConfig().robot.limits.position_min_rad
    assert angle < lo and all(d.actual_rad >= lo - 1e-3 for d in rig.io.drives)
    assert rig.run_until(lambda: devices[0].where is Where.IN_BIN, 12.0), rig.states_seen
    assert rig.picked() == [1]


def test_an_arm_far_past_its_range_is_not_moved_and_the_fault_says_why() -> None:
    rig = Rig([])
    assert rig.run_until(lambda: rig.state == "idle", 3.0)
    rig.machine.request_estop()
    rig.run(0.3)
    _displace_arm_beyond_its_range(rig, 2, 25.0)
    rig.run(0.05)
    rig.machine.request_reset()
    assert rig.run_until(lambda: rig.state == "fault", 3.0), rig.states_seen
    assert "cannot plan the homing move" in rig.machine.fault_reason
    assert "joint" in rig.machine.fault_reason


def test_a_device_held_where_the_pi_move_to_the_bin_would_leave_a_joints_range_still_reaches_the_bin() -> None:
    """Stopped high in a place move's lift, holding a device: the Pi move to the bin would take a joint past
    its range (its lift), so the homing takes the straight line to the bin and the device is not lost."""
    from cell.io.ethercat.cia402 import PositionScaling
    from cell.motion import MotionSettings
    from cell.motion.kinematics import inverse_kinematics

    rig = Rig([Device(1, x_mm=-200.0, y_mm=400.0)])
    assert rig.run_until(lambda: rig.state == "place", 12.0)
    rig.run(0.05)
    rig.machine.request_estop()
    rig.run(0.5)
    assert rig.plant.devices[0].where is Where.HELD
    s = MotionSettings.from_config(rig.cfg)
    theta = inverse_kinematics(s.geometry, np.array([[-132.0, -74.0, -705.0]])).theta_rad[0]
    for arm, (scaling, angle) in enumerate(zip(PositionScaling.for_arms(rig.cfg.robot.drive), theta,
                                                strict=True)):
        rig.bus.displace_drive(arm + 1, scaling.to_counts(float(angle)))
    rig.run(0.05)
    rig.machine.request_reset()
    assert rig.run_until(lambda: rig.state == "idle", 5.0), (rig.states_seen, rig.machine.fault_reason)
    assert rig.plant.devices[0].where is Where.IN_BIN

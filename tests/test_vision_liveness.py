"""The controller knows whether the vision worker is alive, and the operator sees it."""

from __future__ import annotations

import dataclasses
import time
import uuid
from pathlib import Path

from cell.config.schema import CellConfig
from cell.io.links.jobqueue import JobConsumer, JobProducer
from cell.io.links.status import VisionStatus
from cell.run.assemble import vision_liveness
from cell.run.lockstep import LockstepCell
from cell.states.alarms import AlarmCode, Alarms, Conditions
from hmi_cli.app import render_state


def test_a_worker_that_beats_is_alive_and_one_that_went_quiet_is_lost() -> None:
    base = CellConfig()
    cfg = dataclasses.replace(base, vision=dataclasses.replace(base.vision, silence_alarm_ms=500.0))
    name = f"cell-test-{uuid.uuid4().hex[:8]}"
    with JobConsumer.create(name, capacity=8) as ring:
        status = vision_liveness(cfg, ring, lambda: 2)
        assert status() == {"alive": False, "silent_s": None, "restarts": 2, "flat_age_h": None,
                            "lines_lost": 0}  # it never beat
        with JobProducer.attach(name) as worker:
            worker.beat(time.monotonic_ns())
            now = status()
            assert now["alive"] and now["silent_s"] is not None and now["silent_s"] < 0.5
            worker.beat(time.monotonic_ns() - 3_000_000_000)  # its last beat, 3 s ago
            quiet = status()
            assert not quiet["alive"] and 2.9 <= quiet["silent_s"] < 4.0


def test_the_status_snapshot_carries_the_vision_state() -> None:
    cell = LockstepCell([])
    assert cell.controller.snapshot().vision is None  # nothing to say without a worker
    cell.controller.vision = lambda: {"alive": False, "silent_s": 3.2, "restarts": 0, "flat_age_h": 2.5,
                                      "lines_lost": 7}
    assert cell.controller.snapshot().vision == VisionStatus(alive=False, silent_s=3.2, restarts=0, flat_age_h=2.5,
                                                             lines_lost=7)


def test_the_state_bar_says_plainly_when_the_vision_is_lost() -> None:
    base = dataclasses.replace(LockstepCell([]).controller.snapshot(), state="idle", vision=None)
    lost = render_state(dataclasses.replace(base, vision=VisionStatus(False, 3.2, 0, None, 0))).plain
    assert "vision LOST" in lost and "no heartbeat for 3.2 s" in lost and "no decision" in lost
    assert "vision ok" in render_state(dataclasses.replace(base, vision=VisionStatus(True, 0.1, 0, None, 0))).plain
    assert "vision ok (flat field 3.5 h old)" in render_state(
        dataclasses.replace(base, vision=VisionStatus(True, 0.1, 0, 3.5, 0))).plain
    assert "vision" not in render_state(base).plain


def test_a_flat_field_older_than_configured_raises_the_calibration_alarm_until_a_fresh_one_comes() -> None:
    alarms = Alarms(flat_max_age_h=24.0)
    alarms.update(Conditions(flat_age_h=23.9), 1)
    alarms.update(Conditions(flat_age_h=None), 2)  # a worker that does not say: no alarm
    assert not alarms.listed
    alarms.update(Conditions(flat_age_h=30.0), 3)
    alarms.update(Conditions(flat_age_h=31.0), 4)  # still stale: raised once
    stale = alarms.listed[AlarmCode.CALIBRATION_STALE]
    assert stale.active and "over 24 h old" in stale.detail
    assert [e.event for e in alarms.events] == ["raised"]
    alarms.update(Conditions(flat_age_h=0.1), 5)  # dark and flat taken again, the worker restarted on them
    assert not stale.active and [e.event for e in alarms.events] == ["raised", "cleared"]
    never = Alarms(flat_max_age_h=0.0)  # [vision] flat_max_age_h = 0: never
    never.update(Conditions(flat_age_h=1e4), 1)
    assert not never.listed


def test_the_worker_tells_the_controller_how_old_its_flat_field_is_and_the_controller_raises_the_alarm(
        tmp_path: Path) -> None:
    """`cell vision` on a calibration file whose flat is 30 h old writes when it was taken into the job ring;
    the controller reads the age from the ring and, past [vision] flat_max_age_h, lists the alarm."""
    from cell.run.vision import record_twin, twin_calibration, worker_main

    base = CellConfig()
    cfg = dataclasses.replace(base, detector=dataclasses.replace(base.detector, flat_field_age_h=30.0))
    cal = tmp_path / "cal.npz"
    twin_calibration(cfg, 3).save(cal)  # the twin's flat: recorded as taken 30 h before now
    lines = tmp_path / "belt.lines"
    record_twin(CellConfig(), str(lines), 2, 3, 1.0)
    name = f"cell-test-{uuid.uuid4().hex[:8]}"
    with JobConsumer.create(name, capacity=16) as ring:
        worker_main(CellConfig(), lines=str(lines), jobs=name, calibration=str(cal))
        status = vision_liveness(CellConfig(), ring)()
        assert status["flat_age_h"] is not None and 29.9 < status["flat_age_h"] < 30.2
        cell = LockstepCell([])
        cell.controller.vision = lambda: status
        cell.run(0.2)
        snap = cell.controller.snapshot()
        assert snap.vision is not None and snap.vision.flat_age_h == status["flat_age_h"]
        assert [a.code for a in snap.alarms] == ["calibration stale"]


def test_scanner_lines_the_worker_lost_raise_an_alarm_for_each_new_loss_until_acknowledged() -> None:
    alarms = Alarms()
    alarms.update(Conditions(lines_lost=0), 1)
    assert not alarms.listed
    alarms.update(Conditions(lines_lost=2800), 2)
    lost = alarms.listed[AlarmCode.LINES_LOST]
    assert not lost.active and not lost.acked  # momentary: raised, cleared, waiting for an operator
    assert "never got 2800 scanner lines (2800 in all): a device in them gets no job" in lost.detail
    alarms.update(Conditions(lines_lost=2800), 3)  # nothing more lost: nothing new
    assert [e.event for e in alarms.events] == ["raised", "cleared"]
    alarms.update(Conditions(lines_lost=2900), 4)
    assert "never got 100 scanner lines (2900 in all)" in alarms.listed[AlarmCode.LINES_LOST].detail
    assert alarms.acknowledge("lines lost", "operator", 5) == (True, "")
    assert AlarmCode.LINES_LOST not in alarms.listed


def test_the_state_bar_says_how_many_scanner_lines_the_vision_lost() -> None:
    base = dataclasses.replace(LockstepCell([]).controller.snapshot(), state="idle", vision=None)
    bar = render_state(dataclasses.replace(base, vision=VisionStatus(True, 0.1, 0, None, 2800))).plain
    assert "vision ok" in bar and "2800 scanner lines lost" in bar
    assert "lines lost" not in render_state(dataclasses.replace(base, vision=VisionStatus(True, 0.1, 0, None, 0))).plain

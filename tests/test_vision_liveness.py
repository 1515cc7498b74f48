"""The controller knows whether the vision worker is alive, and the operator sees it."""

from __future__ import annotations

import dataclasses
import time
import uuid

from cell.config.schema import CellConfig
from cell.io.links.jobqueue import JobConsumer, JobProducer
from cell.io.links.status import VisionStatus
from cell.run.assemble import vision_liveness
from cell.run.lockstep import LockstepCell
from hmi_cli.app import render_state


def test_a_worker_that_beats_is_alive_and_one_that_went_quiet_is_lost() -> None:
    base = CellConfig()
    cfg = dataclasses.replace(base, vision=dataclasses.replace(base.vision, silence_alarm_ms=500.0))
    name = f"cell-test-{uuid.uuid4().hex[:8]}"
    with JobConsumer.create(name, capacity=8) as ring:
        status = vision_liveness(cfg, ring, lambda: 2)
        assert status() == {"alive": False, "silent_s": None, "restarts": 2}  # it never beat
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
    cell.controller.vision = lambda: {"alive": False, "silent_s": 3.2, "restarts": 0}
    assert cell.controller.snapshot().vision == VisionStatus(alive=False, silent_s=3.2, restarts=0)


def test_the_state_bar_says_plainly_when_the_vision_is_lost() -> None:
    base = dataclasses.replace(LockstepCell([]).controller.snapshot(), state="idle", vision=None)
    lost = render_state(dataclasses.replace(base, vision=VisionStatus(False, 3.2, 0))).plain
    assert "vision LOST" in lost and "no heartbeat for 3.2 s" in lost and "no decision" in lost
    assert "vision ok" in render_state(dataclasses.replace(base, vision=VisionStatus(True, 0.1, 0))).plain
    assert "vision" not in render_state(base).plain

"""The planner's worker process: ready before the first job, and a robot's waiting request before refinements."""

from __future__ import annotations

import os
import signal
import time

from cell.config.schema import CellConfig
from cell.states.planner import PlanRequest, ProcessPlanner


def test_the_process_planner_is_ready_before_it_is_handed_out_and_answers_a_waiting_request_first() -> None:
    cfg = CellConfig()
    planner = ProcessPlanner.started(cfg, timeout_s=60.0)
    try:
        assert planner.ready
        home = cfg.layout.home_robot_mm
        place = (100.0, 0.0, -835.0)
        # The worker stopped while the requests go in, so that all of them wait together (on a loaded host the
        # test process was once descheduled between two submits, and the worker took two refinements first)
        pid = planner._proc.pid
        assert pid is not None
        os.kill(pid, signal.SIGSTOP)
        try:
            background = [planner.submit(PlanRequest("place", place, home, 350.0, background=True))
                          for _ in range(5)]
            waiting = planner.submit(PlanRequest("place", place, home, 350.0))
        finally:
            os.kill(pid, signal.SIGCONT)
        end = time.monotonic() + 30.0
        while len(planner._done) < 6 and time.monotonic() < end:
            planner.poll(0)  # ticket 0 is never given: the answers that arrived are kept, in arrival order
            time.sleep(0.0005)
        order = list(planner._done)
        assert sorted(order) == sorted([*background, waiting])
        assert order[0] == waiting, order
    finally:
        planner.close()

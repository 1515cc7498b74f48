"""The planner's worker process: ready before the first job, and a robot's waiting request before refinements."""

from __future__ import annotations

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
        background = [planner.submit(PlanRequest("place", place, home, 350.0, background=True)) for _ in range(5)]
        waiting = planner.submit(PlanRequest("place", place, home, 350.0))
        order: list[int] = []
        end = time.monotonic() + 30.0
        while len(order) < 6 and time.monotonic() < end:
            for t in [*background, waiting]:
                if t not in order and planner.poll(t) is not None:
                    order.append(t)
            time.sleep(0.0005)
        assert sorted(order) == sorted([*background, waiting])
        # the worker may have begun the first refinement before the waiting request arrived, never more
        assert order.index(waiting) <= 1, order
    finally:
        planner.close()

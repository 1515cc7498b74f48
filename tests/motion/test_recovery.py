"""Planning back from a pose past the joint range: the range widened only as far as the robot stands."""

from __future__ import annotations

import math

import numpy as np

from cell.config.schema import CellConfig
from cell.motion import MotionSettings, forward_kinematics, plan_line_move, settings_reaching


def _at(s: MotionSettings, theta: tuple[float, float, float]) -> np.ndarray:
    fk = forward_kinematics(s.geometry, np.asarray(theta))
    assert bool(fk.reachable)
    return np.asarray(fk.position_mm)


def test_the_settings_reaching_a_start_past_the_joint_range_widen_it_only_that_far() -> None:
    s = MotionSettings.from_config(CellConfig())
    lo, hi = s.position_limits_rad
    assert settings_reaching(s, _at(s, (0.3, 0.3, 0.3))) is s
    past = lo - math.radians(8.0)
    wide = settings_reaching(s, _at(s, (0.3, 0.4, past)))
    assert wide is not None and wide.position_limits_rad[1] == hi
    assert past - 1e-3 < wide.position_limits_rad[0] < past
    assert settings_reaching(s, _at(s, (0.3, 0.4, lo - math.radians(20.0)))) is None
    assert settings_reaching(s, np.array([0.0, 0.0, 5000.0])) is None  # not reachable at all


def test_a_move_home_from_past_the_range_is_refused_with_the_range_and_planned_with_the_widened_one() -> None:
    cfg = CellConfig()
    s = MotionSettings.from_config(cfg)
    start = _at(s, (0.3, 0.4, s.position_limits_rad[0] - math.radians(8.0)))
    home = np.asarray(cfg.layout.home_robot_mm)
    assert plan_line_move(s, start, home).status.value == "beyond a joint's range"
    wide = settings_reaching(s, start)
    assert wide is not None
    move = plan_line_move(wide, start, home)
    assert move.ok and move.profile is not None
    q = move.profile.q_rad
    assert q.min() >= wide.position_limits_rad[0]  # no joint farther out than it stood
    assert np.allclose(move.profile.position_mm[-1], home, atol=1e-6)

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


def test_where_a_stop_leaves_the_arm_the_pi_move_to_the_bin_leaves_the_range_and_the_line_does_not() -> None:
    """Stopped high in a place move's lift, the arm is where the Pi move to the bin (its lift) takes a joint
    past its range; the homing after the reset takes the straight line there instead (the state machine)."""
    from cell.motion import plan_pi_move
    from cell.states.scheduler import PickModel

    cfg = CellConfig()
    s = MotionSettings.from_config(cfg)
    pm = PickModel.from_config(cfg, s)
    start = (-132.0, -74.0, -705.0)
    assert settings_reaching(s, start) is s  # the arm itself is inside the range
    assert plan_pi_move(s, start, pm.drop_mm).status.value == "beyond a joint's range"
    line = plan_line_move(s, start, pm.drop_mm)
    assert line.ok and line.profile is not None
    lo, hi = s.position_limits_rad
    assert line.profile.q_rad.min() >= lo and line.profile.q_rad.max() <= hi

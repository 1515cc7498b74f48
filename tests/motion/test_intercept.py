"""The belt intercept: approach and place moves that meet or leave a moving device."""

from __future__ import annotations

from cell.config.schema import CellConfig
from cell.motion import JointLimits, MotionSettings, PlannedMove, PlanStatus, plan_approach

BIN = (0.0, -500.0, -780.0)


def _approach(x_mm: float, y_mm: float, speed_mm_s: float) -> PlannedMove:
    """The approach the cell's planner would plan, at the configured limits."""
    cfg = CellConfig()
    lim = cfg.robot.limits
    full = JointLimits.uniform(lim.velocity_rad_s, lim.acceleration_rad_s2, lim.jerk_rad_s3)
    return plan_approach(MotionSettings.from_config(cfg), full, BIN, (x_mm, y_mm, -824.0), speed_mm_s,
                         cfg.pick.speed_match_min_s)


def test_an_approach_asked_while_the_device_is_still_beyond_reach_meets_it_downstream() -> None:
    # At 0.7 m/s a device near the belt's edge is still outside the workspace when its approach must be
    # planned; a slower approach meets it once it has come into reach, instead of giving it up.
    x_now, speed = -545.0, 700.0
    plan = _approach(x_now, -349.5, speed)
    assert plan.status is PlanStatus.OK, plan.detail
    t = plan.samples * plan.period_s
    end = plan.position_mm[-1]
    assert abs(end[0] - (x_now + speed * t)) < 1.0  # over where the device is by then
    v_end = (plan.position_mm[-1] - plan.position_mm[-2]) / plan.period_s
    assert abs(v_end[0] - speed) < 0.05 * speed and abs(v_end[1]) < 5.0


def test_a_device_that_never_comes_into_reach_is_still_out_of_reach() -> None:
    plan = _approach(-545.0, -900.0, 700.0)  # far beyond the belt's edge
    assert plan.status in (PlanStatus.UNREACHABLE, PlanStatus.JOINT_LIMIT, PlanStatus.NEAR_SINGULARITY)

"""Planning pick moves: paths timed to the joint limits, sampled at the cycle period and checked.

Every planner here returns a :class:`~cell.motion.result.PlannedMove` with a
:class:`~cell.motion.result.PlanStatus`, the result type of every planner in :mod:`cell.motion`; nothing raises
for a target the robot cannot serve, so the state machine can record the reason and go on. A move that is
``OK`` has a joint profile whose every sample is reachable, within the joint range, away from
singularities and within the velocity, acceleration and jerk limits (scaled by the configured margin,
which leaves headroom for the belt-tracking offset the cycle adds).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from cell.config.schema import CellConfig
from cell.motion.kinematics import (
    DeltaGeometry,
    WorkspaceStatus,
    check_workspace,
    inverse_kinematics,
    jacobian_condition,
    joint_velocity,
)
from cell.motion.profile import ProfileReport, SampleStatus, check_profile, sample_path
from cell.motion.result import PlannedMove, PlanStatus
from cell.motion.trajectory import (
    FloatArray,
    JointLimits,
    PathKind,
    RuckigPath,
    SplinePath,
    line_path,
    ruckig_optimum,
    spline_pi_path,
)

_MAX_FIT_ROUNDS = 6
_MIN_STRETCH = 1.002
_SAFETY = 1.001  # re-timing aims this much past the exact factor, so one round nearly always passes
_ESTIMATE_SAMPLES = 256  # the first timing estimate samples the path this finely, whatever its duration
_CONDITION_STRIDE = 10  # check the Jacobian's condition on every tenth sample


@dataclass(frozen=True)
class MotionSettings:
    """What planning needs from the configuration, in the units the planners use."""

    geometry: DeltaGeometry
    limits: JointLimits
    position_limits_rad: tuple[float, float]
    max_condition: float
    period_s: float
    lift_mm: float
    alpha: float
    kind: PathKind
    contain: bool
    nominal_duration_s: float
    knot_exponent: float = 1.0 / 3.0
    max_duration_s: float = 10.0
    moving_limit_share: float = 0.0  # re-time belt-matched moves to this share of the full limits (0: off)

    @classmethod
    def from_config(cls, cfg: CellConfig) -> MotionSettings:
        """Settings for the configured robot, limits (times the margin), trajectory and cycle."""
        lim = cfg.robot.limits
        t = cfg.trajectory
        return cls(
            geometry=DeltaGeometry.from_config(cfg.robot.geometry),
            limits=JointLimits.uniform(lim.velocity_rad_s, lim.acceleration_rad_s2, lim.jerk_rad_s3,
                                       t.limit_margin),
            position_limits_rad=(lim.position_min_rad, lim.position_max_rad),
            max_condition=cfg.robot.geometry.max_jacobian_condition,
            period_s=cfg.cycle.period_s,
            lift_mm=t.lift_mm,
            alpha=t.alpha,
            kind=PathKind(t.profile),
            contain=t.contain_lift,
            moving_limit_share=t.moving_limit_share,
            nominal_duration_s=t.duration_s,
            knot_exponent=t.knot_time_exponent,
        )


def _endpoint_status(settings: MotionSettings, points: FloatArray) -> tuple[PlanStatus, str]:
    ws = check_workspace(settings.geometry, points, settings.position_limits_rad, settings.max_condition)
    for k, code in enumerate(ws.status):
        if code:
            p = np.array2string(points[k], precision=1)
            detail = f"point {p} mm: {WorkspaceStatus.describe(int(code))}"
            if code & WorkspaceStatus.UNREACHABLE:
                return PlanStatus.UNREACHABLE, detail
            if code & WorkspaceStatus.JOINT_LIMIT:
                return PlanStatus.JOINT_LIMIT, detail
            return PlanStatus.NEAR_SINGULARITY, detail
    return PlanStatus.OK, ""


def _evaluate(settings: MotionSettings, path: SplinePath | RuckigPath, top_z: float | None,
              ruckig_duration_s: float | None = None, *, check_condition: bool = True) -> PlannedMove:
    status, profile = sample_path(path, settings.geometry, settings.period_s, top_z)
    if status is not SampleStatus.OK or profile is None:
        return PlannedMove(PlanStatus.UNREACHABLE, path, None, None, "a sample of the path is unreachable")
    report = check_profile(profile, settings.limits, position_limits_rad=settings.position_limits_rad,
                           ruckig_duration_s=ruckig_duration_s)
    cond = (jacobian_condition(settings.geometry, profile.q_rad[::_CONDITION_STRIDE],
                               profile.position_mm[::_CONDITION_STRIDE]) if check_condition else np.zeros(1))
    if np.max(cond) > settings.max_condition:
        k = int(np.argmax(cond)) * _CONDITION_STRIDE
        return PlannedMove(PlanStatus.NEAR_SINGULARITY, path, profile, report,
                           f"condition {np.max(cond):.1f} at t = {k * settings.period_s:.3f} s")
    if any(v.quantity.value == "position" for v in report.violations):
        return PlannedMove(PlanStatus.JOINT_LIMIT, path, profile, report,
                           "; ".join(str(v) for v in report.violations))
    if not report.ok:
        return PlannedMove(PlanStatus.LIMITS, path, profile, report,
                           "; ".join(str(v) for v in report.violations))
    return PlannedMove(PlanStatus.OK, path, profile, report)


def fit_to_limits(settings: MotionSettings, path: SplinePath, top_z: float | None, *,
                  fastest: bool = True) -> PlannedMove:
    """The path re-timed so that it passes the limit check.

    With ``fastest`` the duration is set by the tightest limit (shorter or longer than the path's);
    otherwise the path is only ever stretched. Under a time stretch each derivative scales by a known
    power of the factor, so one re-timing nearly always suffices; a few small stretches absorb what
    sampling at the period adds.
    """
    # Time scaling is exact for the continuous derivatives; sampling the path as finely (relative to
    # its duration) as the final profile will be makes the estimate good to a fraction of a percent.
    coarse = dataclasses.replace(settings, period_s=path.duration_s / _ESTIMATE_SAMPLES)
    move = _evaluate(coarse, path, top_z, check_condition=False)
    if move.status not in (PlanStatus.OK, PlanStatus.LIMITS) or move.report is None:
        return move
    k = move.report.time_scale_needed(coarse.period_s, allow_shrink=fastest) * _SAFETY
    for _ in range(_MAX_FIT_ROUNDS):
        if not math.isfinite(k) or k <= 0.0:
            return PlannedMove(PlanStatus.LIMITS, path, move.profile, move.report, "no finite time scale")
        if path.duration_s * k > settings.max_duration_s:
            return PlannedMove(PlanStatus.LIMITS, path, move.profile, move.report,
                               f"would need {path.duration_s * k:.2f} s, more than the "
                               f"{settings.max_duration_s:.2f} s allowed")
        if abs(k - 1.0) > 1e-4:
            path = path.with_duration(path.duration_s * k)
        move = _evaluate(settings, path, top_z)
        if move.status is not PlanStatus.LIMITS or move.report is None:
            return move
        k = max(move.report.time_scale_needed(settings.period_s) * _SAFETY, _MIN_STRETCH)
    return move


def stretch_until_ok(settings: MotionSettings, path: SplinePath, top_z: float | None = None) -> PlannedMove:
    """The path slowed down (never sped up) until its sampled profile passes the check."""
    return fit_to_limits(settings, path, top_z, fastest=False)


def _pi_top(start: FloatArray, target: FloatArray, lift_mm: float) -> float:
    return float(max(start[2], target[2]) + lift_mm)


def plan_pi_move(settings: MotionSettings, start_mm: ArrayLike, target_mm: ArrayLike, *,
                 kind: PathKind | None = None, duration_s: float | None = None,
                 lift_mm: float | None = None, with_ruckig_ratio: bool = False) -> PlannedMove:
    """A Pi move from ``start_mm`` to ``target_mm`` (robot frame), checked against the limits.

    With ``duration_s`` the move keeps that duration and is only checked (the paper's fixed t_n);
    without it, a spline is timed as fast as the limits allow. ``with_ruckig_ratio`` also computes
    ruckig's optimum through the same points, for :attr:`ProfileReport.duration_ratio`.
    """
    kind = settings.kind if kind is None else kind
    lift = settings.lift_mm if lift_mm is None else lift_mm
    start = np.asarray(start_mm, dtype=np.float64).reshape(3)
    target = np.asarray(target_mm, dtype=np.float64).reshape(3)
    top = _pi_top(start, target, lift)
    spline_kind = PathKind.QUINTIC if kind is PathKind.RUCKIG else kind
    spline = spline_pi_path(spline_kind, start, target, lift, settings.alpha,
                            settings.nominal_duration_s if duration_s is None else duration_s,
                            contain=settings.contain, knot_exponent=settings.knot_exponent)
    status, detail = _endpoint_status(settings, spline.waypoints_mm)
    if status is not PlanStatus.OK:
        return PlannedMove(status, spline, detail=detail)
    if kind is PathKind.RUCKIG or with_ruckig_ratio:
        r_status, rpath = ruckig_through(settings, spline)
        if rpath is None:
            return PlannedMove(PlanStatus.RUCKIG_FAILED, spline, detail=r_status)
        if kind is PathKind.RUCKIG:
            return _evaluate(settings, rpath, top, rpath.duration_s)
        ruckig_duration: float | None = rpath.duration_s
    else:
        ruckig_duration = None
    move = _evaluate(settings, spline, top) if duration_s is not None else fit_to_limits(settings, spline, top)
    if ruckig_duration is not None and move.report is not None:
        move = _with_ratio(move, ruckig_duration)
    return move


def _with_ratio(move: PlannedMove, ruckig_duration_s: float) -> PlannedMove:
    assert move.report is not None
    r = move.report
    report = ProfileReport(r.peak_velocity, r.peak_acceleration, r.peak_jerk, r.end_acceleration_jump,
                           r.lift_overshoot_mm, r.duration_s, r.violations, ruckig_duration_s, r.limits)
    return PlannedMove(move.status, move.path, move.profile, report, move.detail)


def ruckig_through(settings: MotionSettings, spline: SplinePath) -> tuple[str, RuckigPath | None]:
    """Ruckig's time-optimal chain through the spline's knots, in joint space, within the limits.

    The knots are passed along the direction the spline passes them (its joint velocity there), at the
    speed that makes the whole chain fastest (:func:`cell.motion.trajectory.ruckig_optimum`).
    """
    wp = spline.waypoints_mm
    ik = inverse_kinematics(settings.geometry, wp)
    if not np.all(ik.reachable):
        return "a knot is unreachable", None
    vel = spline.at(spline.knot_times_s).velocity
    dirs = joint_velocity(settings.geometry, ik.theta_rad, wp, vel)
    dirs = np.nan_to_num(dirs)
    status, path = ruckig_optimum(ik.theta_rad, dirs, settings.limits)
    return status.value, path


RECOVERY_BEYOND_RANGE_RAD = math.radians(15.0)
"""How far beyond the configured joint range a robot may stand and still be brought back by a planned move
(:func:`settings_reaching`): a quick stop from a fast move carries a joint past its soft limit by a few
degrees; farther than this, a drive's position or the geometry is wrong, and nothing is planned."""


def settings_reaching(settings: MotionSettings, start_mm: ArrayLike,
                      beyond_rad: float = RECOVERY_BEYOND_RANGE_RAD) -> MotionSettings | None:
    """``settings`` with the joint range widened just enough to hold the joint angles at ``start_mm``, where
    the start is reachable and lies beyond the configured range by at most ``beyond_rad``: a move planned
    with them from the start may take no joint farther out than it already is, so it can only bring the
    robot back. ``settings`` itself where the start is inside the range; None where it is unreachable or
    farther out. Pure."""
    ik = inverse_kinematics(settings.geometry, np.asarray(start_mm, dtype=np.float64).reshape(1, 3))
    if not bool(ik.reachable[0]):
        return None
    theta = ik.theta_rad[0]
    lo, hi = settings.position_limits_rad
    low, high = float(theta.min()), float(theta.max())
    if low >= lo and high <= hi:
        return settings
    if low < lo - beyond_rad or high > hi + beyond_rad:
        return None
    margin = 1e-6  # the start itself passes the check
    return dataclasses.replace(settings, position_limits_rad=(min(lo, low - margin), max(hi, high + margin)))


def plan_line_move(settings: MotionSettings, start_mm: ArrayLike, target_mm: ArrayLike, *,
                   duration_s: float | None = None) -> PlannedMove:
    """A straight rest-to-rest move (descend, lift), as fast as the limits allow unless timed."""
    start = np.asarray(start_mm, dtype=np.float64).reshape(3)
    target = np.asarray(target_mm, dtype=np.float64).reshape(3)
    dist = float(np.linalg.norm(target - start))
    if dist == 0.0:
        return PlannedMove(PlanStatus.LIMITS, detail="start and target coincide")
    path = line_path(start, target, duration_s if duration_s is not None else 0.25)
    status, detail = _endpoint_status(settings, np.stack([start, target]))
    if status is not PlanStatus.OK:
        return PlannedMove(status, path, detail=detail)
    if duration_s is not None:
        return _evaluate(settings, path, None)
    return fit_to_limits(settings, path, None)


@dataclass(frozen=True)
class PickPlan:
    """The moves of one pick in the robot frame, before any belt offset is added by the cycle.

    approach: Pi move from the rest point to the hover point above the grip point; descend: hover to
    grip; lift: grip straight up by the lift height; place: Pi move from there to the bin's drop point.
    """

    approach: PlannedMove
    descend: PlannedMove
    lift: PlannedMove
    place: PlannedMove

    @property
    def moves(self) -> tuple[PlannedMove, PlannedMove, PlannedMove, PlannedMove]:
        """The four moves in order."""
        return (self.approach, self.descend, self.lift, self.place)

    @property
    def ok(self) -> bool:
        """True when every move may be run."""
        return all(m.ok for m in self.moves)

    @property
    def first_failure(self) -> tuple[str, PlannedMove] | None:
        """The name and move of the first move that cannot be run, if any."""
        for name, m in zip(("approach", "descend", "lift", "place"), self.moves, strict=True):
            if not m.ok:
                return name, m
        return None

    @property
    def duration_s(self) -> float:
        """Time of all four moves end to end."""
        return sum(m.duration_s for m in self.moves)


def plan_pick(settings: MotionSettings, rest_mm: ArrayLike, grip_mm: ArrayLike, bin_mm: ArrayLike, *,
              hover_mm: float = 30.0) -> PickPlan:
    """Plan approach, descend, lift and place for a grip at ``grip_mm`` (robot frame)."""
    grip = np.asarray(grip_mm, dtype=np.float64).reshape(3)
    hover = grip + np.array([0.0, 0.0, hover_mm])
    lifted = grip + np.array([0.0, 0.0, settings.lift_mm])
    approach = plan_pi_move(settings, rest_mm, hover)
    descend = plan_line_move(settings, hover, grip)
    lift = plan_line_move(settings, grip, lifted)
    place = plan_pi_move(settings, lifted, bin_mm)
    return PickPlan(approach, descend, lift, place)


def default_pick_target(cfg: CellConfig, device_height_mm: float = 10.0) -> FloatArray:
    """The grip point of the default pick move: a flat device on the belt's centre line, under the robot."""
    return np.array([0.0, 0.0, cfg.layout.belt_z_robot_mm + device_height_mm])

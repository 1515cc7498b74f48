"""Moves that meet or leave the moving belt: the Pi profile plus a speed-matching offset.

An approach must end at rest *relative to the belt*, i.e. moving at the belt's speed; a place starts
that way. Both are a Pi profile (rest to rest, DESIGN.md §6) plus an offset along the belt whose speed
ramps smoothly from 0 to v (approach) or from v to 0 (place): offset speed v·σ(t/T) with the quintic
smoothstep σ, so position, velocity and acceleration stay continuous and the offset's displacement is
v·T/2. The combined Cartesian samples are checked against the full joint limits before use; the result is
the motion core's one :class:`~cell.motion.result.PlannedMove` (its ``profile`` holds the combined samples,
its ``path`` is None: no single path has them). All pure.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cell.motion.kinematics import inverse_kinematics
from cell.motion.pick import MotionSettings, plan_line_move, plan_pi_move
from cell.motion.profile import JointProfile, ProfileReport, check_profile
from cell.motion.result import PlannedMove, PlanStatus
from cell.motion.trajectory import JointLimits

FloatArray = NDArray[np.float64]
_MAX_ROUNDS = 6
_STRETCH = 1.12  # a longer try after an unreachable sample (a fast belt's device still upstream of the reach)
_MIN_STRETCH = 1.005  # a move over a limit is stretched by what its check says is needed, at least this much


def smoothstep_integral(u: FloatArray) -> FloatArray:
    """∫₀ᵘ σ for the quintic smoothstep σ(u) = 10u³ − 15u⁴ + 6u⁵ (u clipped to [0, 1])."""
    u = np.clip(u, 0.0, 1.0)
    return 2.5 * u**4 - 3.0 * u**5 + u**6


def speed_match_offset(samples: int, period_s: float, speed_mm_s: float, *, ramp_up: bool) -> FloatArray:
    """Offsets along the belt (mm) per sample: speed 0 → v (``ramp_up``) or v → 0; total v·T/2."""
    if samples < 2:
        return np.zeros(samples)
    t_total = (samples - 1) * period_s
    u = np.arange(samples) / (samples - 1)
    s = smoothstep_integral(u)
    out: FloatArray = speed_mm_s * t_total * (s if ramp_up else (u - s))
    return out


def smoothstep(u: float) -> float:
    """σ(u), clipped."""
    u = 0.0 if u < 0.0 else (1.0 if u > 1.0 else u)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def _check(settings: MotionSettings, full: JointLimits, p: FloatArray, *,
           approach: bool) -> tuple[PlanStatus, str, JointProfile | None, ProfileReport | None]:
    """The samples ``p`` against the workspace and the full joint limits: status, why not, profile, report."""
    ik = inverse_kinematics(settings.geometry, p)
    if not np.all(ik.reachable):
        return PlanStatus.UNREACHABLE, "a sample of the moving path is outside the workspace", None, None
    profile = JointProfile(settings.period_s, ik.theta_rad, p, (len(p) - 1) * settings.period_s)
    report = check_profile(profile, full, position_limits_rad=settings.position_limits_rad,
                           max_lift_overshoot_mm=None, start_moving=not approach, end_moving=approach)
    if report.ok:
        return PlanStatus.OK, "", profile, report
    position = any(v.quantity.value == "position" for v in report.violations)
    status = PlanStatus.JOINT_LIMIT if position else PlanStatus.LIMITS
    return status, "; ".join(str(v) for v in report.violations), profile, report


_REACH = (PlanStatus.UNREACHABLE, PlanStatus.JOINT_LIMIT, PlanStatus.NEAR_SINGULARITY)


def _moving(settings: MotionSettings, full: JointLimits, start: FloatArray, end_now: FloatArray,
            speed_mm_s: float, *, approach: bool, min_match_s: float) -> PlannedMove:
    """The approach (end moves with the belt) or place (start moves with it) as checked samples."""
    dx = np.array([1.0, 0.0, 0.0])
    # A first duration from a static move; for an approach, to where the device will be after a typical
    # move (where it is now may still be upstream of the robot's reach on a fast belt).
    move = plan_pi_move(settings, start, end_now)
    if approach:
        for t_guess in (0.3, 0.45, 0.6, 0.8):
            if move.ok and move.profile is not None:
                break
            move = plan_pi_move(settings, start, end_now + speed_mm_s * t_guess * dx)
    if not move.ok or move.profile is None:
        return PlannedMove(move.status, detail=move.detail)
    duration = max(move.duration_s, min_match_s)
    last: tuple[PlanStatus, str] = (PlanStatus.LIMITS, "")
    for _ in range(_MAX_ROUNDS):
        shift = 0.5 * speed_mm_s * duration * dx
        # approach: the static Pi ends where the device will be, minus the offset's displacement (and
        # the device moves on by v·T meanwhile); place: the Pi starts at the moving start point.
        target = end_now + shift if approach else end_now - shift
        move = plan_pi_move(settings, start, target, duration_s=duration)
        if move.profile is None or move.status in _REACH:
            # A longer move also ends further downstream: on a fast belt the device may still be upstream
            # of the reach when the approach is asked for, and a slower approach meets it inside.
            if move.status is PlanStatus.LIMITS or (approach and speed_mm_s > 0.0 and move.status in _REACH):
                last = (move.status, move.detail)
                duration *= _STRETCH
                continue
            return PlannedMove(move.status, detail=move.detail)
        status, detail, profile, report = _with_offset(settings, full, move, speed_mm_s, approach=approach)
        if status is PlanStatus.OK and report is not None:
            return _tightened(settings, full, start, end_now, speed_mm_s, duration,
                              PlannedMove(PlanStatus.OK, profile=profile, report=report),
                              approach=approach, min_match_s=min_match_s)
        if status is not PlanStatus.LIMITS and not (approach and speed_mm_s > 0.0 and status in _REACH):
            return PlannedMove(status, profile=profile, report=report, detail=detail)
        last = (status, detail)
        if status is PlanStatus.LIMITS and report is not None and settings.moving_limit_share > 0.0:
            duration *= max(report.time_scale_needed(settings.period_s, share=settings.moving_limit_share),
                            _MIN_STRETCH)
        else:
            duration *= _STRETCH
    if last[0] is not PlanStatus.LIMITS:
        return PlannedMove(last[0], detail=f"{last[1]} (up to {duration:.2f} s)")
    return PlannedMove(PlanStatus.LIMITS,
                       detail=f"no duration up to {duration:.2f} s meets the limits with the belt's speed")


def _with_offset(settings: MotionSettings, full: JointLimits, move: PlannedMove, speed_mm_s: float, *,
                 approach: bool) -> tuple[PlanStatus, str, JointProfile | None, ProfileReport | None]:
    """The static Pi ``move`` plus the speed-matching offset, checked against the full limits."""
    assert move.profile is not None
    p = move.profile.position_mm.copy()
    p[:, 0] += speed_match_offset(len(p), settings.period_s, speed_mm_s, ramp_up=approach)
    return _check(settings, full, p, approach=approach)


def _tightened(settings: MotionSettings, full: JointLimits, start: FloatArray, end_now: FloatArray,
               speed_mm_s: float, duration: float, ok: PlannedMove, *, approach: bool,
               min_match_s: float) -> PlannedMove:
    """``ok`` (a checked moving move of ``duration``) re-timed shorter where its peaks leave room: until its
    tightest peak reaches ``moving_limit_share`` of the full limit (headroom for the cycle's belt-tracking
    correction), at most two tries; the fastest move that passes. Unchanged when the share is 0."""
    share = settings.moving_limit_share
    if share <= 0.0:
        return ok
    dx = np.array([1.0, 0.0, 0.0])
    at_full = dataclasses.replace(settings, limits=full)
    best = ok
    for _ in range(2):
        assert best.report is not None
        k = best.report.time_scale_needed(settings.period_s, allow_shrink=True, share=share)
        shorter = max(duration * k, min_match_s)
        if shorter > duration * 0.99:
            break
        shift = 0.5 * speed_mm_s * shorter * dx
        target = end_now + shift if approach else end_now - shift
        move = plan_pi_move(at_full, start, target, duration_s=shorter)
        if move.profile is None or not move.ok:
            break
        status, _detail, profile, report = _with_offset(settings, full, move, speed_mm_s, approach=approach)
        if status is not PlanStatus.OK or report is None:
            break
        best, duration = PlannedMove(PlanStatus.OK, profile=profile, report=report), shorter
    return best


def plan_approach(settings: MotionSettings, full_limits: JointLimits, start_mm: ArrayLike, hover_now_mm: ArrayLike,
                  belt_speed_mm_s: float, min_match_s: float = 0.1) -> PlannedMove:
    """From rest at ``start_mm`` to the hover point over the device, arriving at the belt's speed.

    ``hover_now_mm`` is the hover point over the device *now* (robot frame); the device moves on at
    ``belt_speed_mm_s`` along +x, so the last sample is ``hover_now_mm`` + v·T along x, T the move's
    duration: the Pi covers v·T/2 of that and the speed-matching offset the other half.
    """
    start = np.asarray(start_mm, dtype=np.float64).reshape(3)
    hover = np.asarray(hover_now_mm, dtype=np.float64).reshape(3)
    return _moving(settings, full_limits, start, hover, belt_speed_mm_s, approach=True, min_match_s=min_match_s)


def plan_place(settings: MotionSettings, full_limits: JointLimits, start_mm: ArrayLike, drop_mm: ArrayLike,
               belt_speed_mm_s: float, min_match_s: float = 0.1) -> PlannedMove:
    """From ``start_mm``, moving with the belt, to rest at the bin's drop point."""
    start = np.asarray(start_mm, dtype=np.float64).reshape(3)
    drop = np.asarray(drop_mm, dtype=np.float64).reshape(3)
    return _moving(settings, full_limits, start, drop, belt_speed_mm_s, approach=False, min_match_s=min_match_s)


def vertical_profile(settings: MotionSettings, at_mm: ArrayLike, distance_mm: float) -> FloatArray:
    """z offsets (mm) of a rest-to-rest vertical move by ``distance_mm``, timed to the limits at ``at_mm``.

    Used for descend (negative) and lift (positive) while tracking the belt; computed once, outside the cycle
    (it raises ``ValueError`` for a move the limits do not allow: a configuration error).
    """
    at = np.asarray(at_mm, dtype=np.float64).reshape(3)
    top = at + np.array([0.0, 0.0, max(0.0, distance_mm)])
    bottom = at + np.array([0.0, 0.0, min(0.0, distance_mm)])
    start, end = (top, bottom) if distance_mm < 0 else (bottom, top)
    move = plan_line_move(dataclasses.replace(settings), start, end)
    if not move.ok or move.profile is None:
        raise ValueError(f"cannot plan a vertical move of {distance_mm} mm at {at}: {move.detail}")
    z: FloatArray = move.profile.position_mm[:, 2] - start[2]
    return z

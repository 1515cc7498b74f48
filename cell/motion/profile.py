"""Sampled joint profiles and their check against the drive limits.

A profile is what the cycle will send: joint positions at every cycle period, from rest to rest. The
check differentiates the samples exactly as a drive in cyclic synchronous position mode sees them
(finite differences at the period, with the arm at rest before the first and after the last sample),
so an acceleration that jumps at an end shows up as the jerk spike it is.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from cell.motion.kinematics import DeltaGeometry, forward_kinematics, inverse_kinematics
from cell.motion.trajectory import JointLimits, RuckigPath, SplinePath

FloatArray = NDArray[np.float64]

_REST_PAD = 3  # samples of rest added before and after, so the end jumps appear in the differences
_REL_TOL = 1e-6  # a peak within this fraction of its limit is at the limit, not over it


class SampleStatus(enum.Enum):
    """Outcome of sampling a path into a joint profile."""

    OK = "ok"
    UNREACHABLE = "a sample of the path is outside the workspace"


@dataclass(frozen=True)
class JointProfile:
    """Joint positions (rad) and platform positions (mm) at ``k·period_s``, k = 0 … n−1.

    The last sample is the path's end; it is reached at ``(n−1)·period_s`` ≥ the path's duration.
    ``lift_top_z_mm`` is the height the path must not rise above (None: no such bound).
    """

    period_s: float
    q_rad: FloatArray
    position_mm: FloatArray
    path_duration_s: float
    lift_top_z_mm: float | None = None

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample."""
        return (len(self.q_rad) - 1) * self.period_s

    @property
    def times_s(self) -> FloatArray:
        """The sample times."""
        return np.arange(len(self.q_rad), dtype=np.float64) * self.period_s


def sample_times(duration_s: float, period_s: float) -> FloatArray:
    """k·period for k = 0 … ceil(duration/period), the last one clamped to the duration."""
    n = math.ceil(duration_s / period_s - 1e-9) + 1
    return np.minimum(np.arange(n, dtype=np.float64) * period_s, duration_s)


def sample_path(path: SplinePath | RuckigPath, geometry: DeltaGeometry, period_s: float,
                lift_top_z_mm: float | None = None) -> tuple[SampleStatus, JointProfile | None]:
    """The path sampled at the cycle period in both joint and Cartesian space."""
    t = sample_times(path.duration_s, period_s)
    if isinstance(path, SplinePath):
        p = path.positions(t)
        ik = inverse_kinematics(geometry, p)
        if not np.all(ik.reachable):
            return SampleStatus.UNREACHABLE, None
        q = ik.theta_rad
    else:
        q = path.at(t).position
        fk = forward_kinematics(geometry, q)
        if not np.all(fk.reachable):
            return SampleStatus.UNREACHABLE, None
        p = fk.position_mm
    return SampleStatus.OK, JointProfile(period_s, q, p, path.duration_s, lift_top_z_mm)


class Quantity(enum.Enum):
    """What a violation is about."""

    POSITION = "position"
    VELOCITY = "velocity"
    ACCELERATION = "acceleration"
    JERK = "jerk"
    END_ACCELERATION_JUMP = "end acceleration jump"
    LIFT_OVERSHOOT = "lift overshoot"


_UNITS = {Quantity.POSITION: "rad", Quantity.VELOCITY: "rad/s", Quantity.ACCELERATION: "rad/s²",
          Quantity.JERK: "rad/s³", Quantity.END_ACCELERATION_JUMP: "rad/s²", Quantity.LIFT_OVERSHOOT: "mm"}


@dataclass(frozen=True)
class Violation:
    """One broken limit: which joint (None for the platform), which quantity, when, and by how much."""

    joint: int | None
    quantity: Quantity
    time_s: float
    value: float
    limit: float

    @property
    def excess(self) -> float:
        """How far past the limit, as a fraction of it (0.25 = 25 % over)."""
        return abs(self.value - self.limit) / abs(self.limit) if self.limit != 0 else math.inf

    def __str__(self) -> str:
        who = "platform" if self.joint is None else f"joint {self.joint + 1}"
        unit = _UNITS[self.quantity]
        if self.quantity is Quantity.POSITION:
            return (f"{who}: position {self.value:.4g} {unit} at t = {self.time_s:.3f} s is beyond the "
                    f"limit {self.limit:.4g} {unit} by {abs(self.value - self.limit):.4g} {unit}")
        return (f"{who}: {self.quantity.value} {abs(self.value):.4g} {unit} at t = {self.time_s:.3f} s "
                f"exceeds {self.limit:.4g} {unit} by {100.0 * self.excess:.1f} %")


@dataclass(frozen=True)
class ProfileReport:
    """Peaks of a sampled profile against its limits, and every violation found."""

    peak_velocity: FloatArray
    peak_acceleration: FloatArray
    peak_jerk: FloatArray
    end_acceleration_jump: FloatArray  # shape (2, 3): at the start and at the end
    lift_overshoot_mm: float
    duration_s: float
    violations: tuple[Violation, ...]
    ruckig_duration_s: float | None = None
    limits: JointLimits | None = field(default=None, compare=False)

    @property
    def ok(self) -> bool:
        """True when nothing is violated."""
        return not self.violations

    @property
    def duration_ratio(self) -> float | None:
        """This profile's duration over ruckig's time-optimal duration for the same segments."""
        if self.ruckig_duration_s is None or self.ruckig_duration_s <= 0:
            return None
        return self.duration_s / self.ruckig_duration_s

    def time_scale_needed(self, period_s: float, *, allow_shrink: bool = False, share: float = 1.0) -> float:
        """The factor by which stretching the profile in time brings every peak to ``share`` of its limit.

        Under a time stretch by k, velocity scales by 1/k, acceleration by 1/k², jerk by 1/k³, and an
        end jump of acceleration (seen as jerk = jump/period) by 1/k². The factor is at least 1 unless
        ``allow_shrink``, in which case a profile with room to spare gets the factor (< 1) that makes
        it as fast as its tightest limit allows.
        """
        if self.limits is None:
            return 1.0
        lim = self.limits if share == 1.0 else self.limits.scaled(share)
        k = 0.0 if allow_shrink else 1.0
        k = max(k, float(np.max(self.peak_velocity / np.asarray(lim.max_velocity))))
        k = max(k, float(np.sqrt(np.max(self.peak_acceleration / np.asarray(lim.max_acceleration)))))
        k = max(k, float(np.cbrt(np.max(self.peak_jerk / np.asarray(lim.max_jerk)))))
        jump_limit = np.asarray(lim.max_jerk) * period_s
        k = max(k, float(np.sqrt(np.max(self.end_acceleration_jump / jump_limit[None, :]))))
        return k

    def binding(self, period_s: float) -> tuple[int, Quantity, float]:
        """What bounds the profile's duration: the joint and quantity (velocity, acceleration, jerk, or the end
        jump of acceleration) whose peak sets :meth:`time_scale_needed`, and that peak as a fraction of its
        limit (1.0: the move is as fast as that limit allows)."""
        lim = self.limits
        if lim is None:
            return 0, Quantity.VELOCITY, 0.0
        jump = np.max(self.end_acceleration_jump, axis=0) / (np.asarray(lim.max_jerk) * period_s)
        # each quantity's time-scale factor (a stretch by k scales velocity by 1/k, acceleration and the end
        # jump by 1/k², jerk by 1/k³) and its peak's share of the limit
        rows = [(Quantity.VELOCITY, self.peak_velocity / np.asarray(lim.max_velocity), 1.0),
                (Quantity.ACCELERATION, self.peak_acceleration / np.asarray(lim.max_acceleration), 0.5),
                (Quantity.JERK, self.peak_jerk / np.asarray(lim.max_jerk), 1.0 / 3.0),
                (Quantity.END_ACCELERATION_JUMP, jump, 0.5)]
        best = max(((float(share[j]) ** power, q, j, float(share[j])) for q, share, power in rows
                    for j in range(len(share))), key=lambda r: r[0])
        return best[2], best[1], best[3]

    def summary(self) -> str:
        """A few lines for a log or a terminal."""
        lines = [f"duration {self.duration_s:.3f} s"
                 + (f", {self.duration_ratio:.2f}x ruckig's {self.ruckig_duration_s:.3f} s"
                    if self.duration_ratio is not None and self.ruckig_duration_s is not None else "")]
        for name, peak in (("velocity", self.peak_velocity), ("acceleration", self.peak_acceleration),
                           ("jerk", self.peak_jerk)):
            lines.append(f"peak {name}: " + ", ".join(f"{x:.4g}" for x in peak))
        lines.append(f"lift overshoot {self.lift_overshoot_mm:.3f} mm")
        lines.extend(str(v) for v in self.violations)
        return "\n".join(lines)


def _peak(x: FloatArray, t: NDArray[np.floating]) -> tuple[FloatArray, FloatArray]:
    idx = np.argmax(np.abs(x), axis=0)
    cols = np.arange(x.shape[1])
    return np.abs(x[idx, cols]), t[idx]


def check_profile(profile: JointProfile, limits: JointLimits, *,
                  position_limits_rad: tuple[float, float] | None = None,
                  max_lift_overshoot_mm: float | None = 1.0,
                  ruckig_duration_s: float | None = None,
                  start_moving: bool = False, end_moving: bool = False) -> ProfileReport:
    """Every peak of the sampled profile against the limits; each violation with joint, time, amount.

    Interior jerk is checked against ``max_jerk``; the acceleration the drive must take on at the first
    sample (and give up at the last) is checked as an end jump against ``max_jerk · period``, since a
    change of acceleration within one period is what the drive sees as jerk there.

    A profile that starts or ends in motion (meeting or leaving the moving belt: ``start_moving``,
    ``end_moving``) is continued at its end velocity on that side instead of at rest.
    """
    dt = profile.period_s
    q = profile.q_rad
    pad = _REST_PAD
    steps = np.arange(1, pad + 1)[:, None]
    moving_head = start_moving and len(q) > 1
    moving_tail = end_moving and len(q) > 1
    head = q[:1] - steps[::-1] * (q[1:2] - q[:1]) if moving_head else np.repeat(q[:1], pad, axis=0)
    tail = q[-1:] + steps * (q[-1:] - q[-2:-1]) if moving_tail else np.repeat(q[-1:], pad, axis=0)
    qp = np.concatenate([head, q, tail])
    v = np.diff(qp, axis=0) / dt  # at (k + 0.5)·dt, k from −pad
    a = np.diff(v, axis=0) / dt  # at k·dt
    j = np.diff(a, axis=0) / dt  # at (k + 0.5)·dt
    tv = (np.arange(len(v)) - pad + 0.5) * dt
    ta = (np.arange(len(a)) - pad + 1.0) * dt
    tj = (np.arange(len(j)) - pad + 1.5) * dt
    n = len(q)
    # Acceleration at the first sample and the last: what the drive takes on from rest at once.
    a_start = a[pad - 1]
    a_end = a[pad - 1 + n - 1]
    jumps = np.abs(np.stack([a_start, a_end]))
    # Interior jerk: leave out the differences that straddle the rest/motion boundary.
    interior = (tj > 1.5 * dt) & (tj < (n - 1) * dt - 1.5 * dt)
    j_int = j[interior] if np.any(interior) else np.zeros((1, 3))
    tj_int = tj[interior] if np.any(interior) else np.zeros(1)

    pv, tpv = _peak(v, tv)
    pa, tpa = _peak(a, ta)
    pj, tpj = _peak(j_int, tj_int)
    violations: list[Violation] = []
    vmax, amax, jmax = (np.asarray(x) for x in (limits.max_velocity, limits.max_acceleration,
                                                limits.max_jerk))
    over = 1.0 + _REL_TOL
    for i in range(3):
        if pv[i] > vmax[i] * over:
            violations.append(Violation(i, Quantity.VELOCITY, float(tpv[i]), float(pv[i]), float(vmax[i])))
        if pa[i] > amax[i] * over:
            violations.append(Violation(i, Quantity.ACCELERATION, float(tpa[i]), float(pa[i]),
                                        float(amax[i])))
        if pj[i] > jmax[i] * over:
            violations.append(Violation(i, Quantity.JERK, float(tpj[i]), float(pj[i]), float(jmax[i])))
        for end, when in ((0, 0.0), (1, profile.duration_s)):
            if jumps[end, i] > jmax[i] * dt * over:
                violations.append(Violation(i, Quantity.END_ACCELERATION_JUMP, when, float(jumps[end, i]),
                                            float(jmax[i] * dt)))
    if position_limits_rad is not None:
        lo, hi = position_limits_rad
        for i in range(3):
            bad = np.flatnonzero((q[:, i] < lo) | (q[:, i] > hi))
            if bad.size:
                k = int(bad[np.argmax(np.abs(q[bad, i] - 0.5 * (lo + hi)))])
                violations.append(Violation(i, Quantity.POSITION, k * dt, float(q[k, i]),
                                            hi if q[k, i] > hi else lo))
    overshoot = 0.0
    if profile.lift_top_z_mm is not None:
        k = int(np.argmax(profile.position_mm[:, 2]))
        overshoot = max(0.0, float(profile.position_mm[k, 2] - profile.lift_top_z_mm))
        if max_lift_overshoot_mm is not None and overshoot > max_lift_overshoot_mm:
            violations.append(Violation(None, Quantity.LIFT_OVERSHOOT, k * dt, overshoot,
                                        max_lift_overshoot_mm))
    return ProfileReport(pv, pa, pj, jumps, overshoot, profile.duration_s, tuple(violations),
                         ruckig_duration_s, limits)

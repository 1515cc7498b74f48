"""The Pi-shaped pick path of the paper's Fig. 4, and three ways to run along it.

Waypoints (:func:`pi_waypoints`): start P0, P1 = P0 lifted by h, P2 = target lifted by h, target P3.
The curvature factor α pulls the two intermediate points horizontally toward their median M:
P1' = M + α(P1 − M), P2' = M + α(P2 − M); α = 1 is the sharp Pi, smaller α rounds the corners more.

Knot times (the paper leaves them open): segment k gets a share of t_n proportional to dₖ^e, dₖ
being its chord length. e = 1 is the classic chord-length rule; the default e = 1/3 follows how the
time of a jerk-limited rest-to-rest move grows with distance (t ∝ (d/j)^(1/3)), so the short lift
and descent segments get the time they need and the long traverse does not idle
(docs/decisions/0003-pick-trajectory.md has the measurements).

Variants, each giving position, velocity and acceleration at any time:

* :class:`SplinePath` ``cubic`` — the paper's cubic spline: C² (the intended second condition of its
  Eqs. (5)/(6) is continuity of acceleration, DESIGN.md §6), v0 = vn = 0 and nothing else imposed at the
  ends, so acceleration jumps from zero at both ends. The intermediate velocities are the ones that make
  acceleration continuous (the clamped cubic spline, solved as one tridiagonal system by scipy).
* :class:`SplinePath` ``quintic`` — a C⁴ quintic B-spline through the same points with v = a = 0 at
  both ends: the variant with zero end acceleration, bounded jerk everywhere.
* :class:`RuckigPath` — jerk-limited, time-optimal state-to-state segments (ruckig community edition)
  chained in joint space through the inverse kinematics of the same points.

With ``contain=True`` the intermediate knots are lowered (never raised) by the least amount that keeps
the whole path at or below the top of the Pi, max(z0, z3) + h: an interpolating spline through two
knots at height h otherwise bulges above them. All functions here are pure.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import ruckig
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import BSpline, CubicSpline, make_interp_spline

FloatArray = NDArray[np.float64]

_CONTAIN_GRID = 801  # samples over the path used to find how far the intermediate knots must come down


class Motion(NamedTuple):
    """Position, velocity and acceleration at one or many times (shape (..., 3))."""

    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray


class PathKind(enum.Enum):
    """Which variant a path is."""

    CUBIC = "cubic"
    QUINTIC = "quintic"
    RUCKIG = "ruckig"


def pi_waypoints(start_mm: ArrayLike, target_mm: ArrayLike, lift_mm: float, alpha: float) -> FloatArray:
    """The four knots of the Pi path (shape (4, 3)): start, lifted start, lifted target, target.

    The two lifted points are pulled toward their median by the curvature factor α (0 < α ≤ 1).
    """
    if not 0.0 < alpha <= 1.0:
        raise ValueError(f"alpha must be in (0, 1], got {alpha}")
    if lift_mm < 0.0:
        raise ValueError(f"lift must not be negative, got {lift_mm}")
    p0 = np.asarray(start_mm, dtype=np.float64).reshape(3)
    p3 = np.asarray(target_mm, dtype=np.float64).reshape(3)
    up = np.array([0.0, 0.0, lift_mm])
    p1, p2 = p0 + up, p3 + up
    m = 0.5 * (p1 + p2)
    p1a = m + alpha * (p1 - m)
    p2a = m + alpha * (p2 - m)
    # Only the horizontal position is blended; both knots keep their lifted heights.
    p1a[2], p2a[2] = p1[2], p2[2]
    return np.stack([p0, p1a, p2a, p3])


def chord_knot_times(waypoints: FloatArray, duration_s: float, exponent: float = 1.0 / 3.0) -> FloatArray:
    """Knot times from 0 to ``duration_s``; segment k's share grows as its chord length ** exponent."""
    if duration_s <= 0.0:
        raise ValueError(f"duration must be positive, got {duration_s}")
    seg = np.linalg.norm(np.diff(waypoints, axis=0), axis=-1)
    total = float(seg.sum())
    if total <= 0.0:
        raise ValueError("the waypoints coincide: there is no path")
    seg = np.maximum(seg, 1e-6 * total) ** exponent  # a zero-length segment would make knots coincide
    knots: FloatArray = np.concatenate([[0.0], np.cumsum(seg) / seg.sum()]) * duration_s
    return knots


def _fit(kind: PathKind, times: FloatArray, values: FloatArray) -> CubicSpline | BSpline:
    if kind is PathKind.CUBIC:
        return CubicSpline(times, values, bc_type="clamped", axis=0)
    zero = np.zeros(values.shape[1:])
    bc = ([(1, zero), (2, zero)], [(1, zero), (2, zero)])
    return make_interp_spline(times, values, k=5, bc_type=bc, axis=0)


def _time_scaled(spline: CubicSpline | BSpline, k: float) -> CubicSpline | BSpline:
    """s(t / k): the same curve run k times slower, without refitting."""
    if isinstance(spline, BSpline):
        return BSpline(spline.t * k, spline.c, spline.k, extrapolate=spline.extrapolate, axis=spline.axis)
    # A PPoly's coefficient of (t − t_i)^p scales by k^-p.
    order = spline.c.shape[0]
    powers = np.arange(order - 1, -1, -1, dtype=np.float64)
    c = spline.c * (k ** -powers).reshape((order,) + (1,) * (spline.c.ndim - 1))
    out = CubicSpline.construct_fast(c, spline.x * k, extrapolate=spline.extrapolate, axis=spline.axis)
    return out


@dataclass(frozen=True)
class SplinePath:
    """A Cartesian spline through waypoints; the platform is at rest before 0 and after ``duration_s``."""

    kind: PathKind
    waypoints_mm: FloatArray
    knot_times_s: FloatArray
    spline: CubicSpline | BSpline = field(repr=False, compare=False)

    @property
    def duration_s(self) -> float:
        """Total time t_n."""
        return float(self.knot_times_s[-1])

    @property
    def space(self) -> str:
        """The space ``at`` answers in."""
        return "cartesian"

    def at(self, t_s: ArrayLike) -> Motion:
        """Position (mm), velocity (mm/s) and acceleration (mm/s²) at ``t_s`` (clamped to [0, t_n])."""
        t = np.clip(np.asarray(t_s, dtype=np.float64), 0.0, self.duration_s)
        inside = (np.asarray(t_s) >= 0.0) & (np.asarray(t_s) <= self.duration_s)
        v = np.where(inside[..., None], self.spline(t, 1), 0.0)
        a = np.where(inside[..., None], self.spline(t, 2), 0.0)
        return Motion(self.spline(t), v, a)

    def positions(self, t_s: ArrayLike) -> FloatArray:
        """Position (mm) alone at ``t_s`` (clamped to [0, t_n]): what sampling a profile needs."""
        return np.asarray(self.spline(np.clip(np.asarray(t_s, dtype=np.float64), 0.0, self.duration_s)))

    def jerk(self, t_s: ArrayLike) -> FloatArray:
        """Jerk (mm/s³) at ``t_s`` inside the path (the cubic's end jumps are not in it)."""
        t = np.clip(np.asarray(t_s, dtype=np.float64), 0.0, self.duration_s)
        return np.asarray(self.spline(t, 3))

    def with_duration(self, duration_s: float) -> SplinePath:
        """The same geometric path run in ``duration_s`` (every knot time scaled alike)."""
        k = duration_s / self.duration_s
        return SplinePath(self.kind, self.waypoints_mm, self.knot_times_s * k, _time_scaled(self.spline, k))


def _contain(kind: PathKind, waypoints: FloatArray, times: FloatArray, lift_mm: float) -> FloatArray:
    """Waypoints with the two intermediate knots lowered just enough to keep z ≤ max(z0, z3) + h."""
    if lift_mm <= 0.0:
        return waypoints
    z0, z3 = waypoints[0, 2], waypoints[3, 2]
    top = max(z0, z3) + lift_mm
    # z is linear in the knot heights: z(t) = base(t) + λ·h·φ(t), with the knots at z0 + λh and z3 + λh.
    columns = np.array([[z0, 0.0], [z0, lift_mm], [z3, lift_mm], [z3, 0.0]])
    grid = np.linspace(times[0], times[-1], _CONTAIN_GRID)
    zs = np.asarray(_fit(kind, times, columns)(grid))
    base, phi = zs[:, 0], zs[:, 1]
    rising = phi > 1e-12
    if not np.any(rising):
        return waypoints
    lam = float(np.clip(np.min((top - base[rising]) / phi[rising]), 0.0, 1.0))
    out = waypoints.copy()
    out[1, 2] = z0 + lam * lift_mm
    out[2, 2] = z3 + lam * lift_mm
    return out


def spline_pi_path(kind: PathKind, start_mm: ArrayLike, target_mm: ArrayLike, lift_mm: float,
                   alpha: float, duration_s: float, *, contain: bool = True,
                   knot_exponent: float = 1.0 / 3.0) -> SplinePath:
    """The Pi path as a cubic or quintic spline of total time ``duration_s``."""
    if kind is PathKind.RUCKIG:
        raise ValueError("use ruckig_path for the ruckig variant")
    wp = pi_waypoints(start_mm, target_mm, lift_mm, alpha)
    times = chord_knot_times(wp, duration_s, knot_exponent)
    if contain:
        wp = _contain(kind, wp, times, lift_mm)
    return SplinePath(kind, wp, times, _fit(kind, times, wp))


def line_path(start_mm: ArrayLike, target_mm: ArrayLike, duration_s: float) -> SplinePath:
    """A straight rest-to-rest move (a quintic with v = a = 0 at both ends)."""
    p0 = np.asarray(start_mm, dtype=np.float64).reshape(3)
    p1 = np.asarray(target_mm, dtype=np.float64).reshape(3)
    # Three interior knots on the line keep the quintic B-spline well posed and the path straight.
    wp = p0 + np.linspace(0.0, 1.0, 4)[:, None] * (p1 - p0)
    times = np.linspace(0.0, duration_s, 4)
    return SplinePath(PathKind.QUINTIC, wp, times, _fit(PathKind.QUINTIC, times, wp))


@dataclass(frozen=True)
class JointLimits:
    """The ruckig limit vectors, one entry per joint (rad/s, rad/s², rad/s³)."""

    max_velocity: tuple[float, float, float]
    max_acceleration: tuple[float, float, float]
    max_jerk: tuple[float, float, float]

    @classmethod
    def uniform(cls, velocity: float, acceleration: float, jerk: float, margin: float = 1.0) -> JointLimits:
        """The same limits on all three joints, scaled by ``margin``."""
        return cls((velocity * margin,) * 3, (acceleration * margin,) * 3, (jerk * margin,) * 3)

    def scaled(self, share: float) -> JointLimits:
        """Every limit times ``share``."""
        return JointLimits(tuple(v * share for v in self.max_velocity),  # type: ignore[arg-type]
                           tuple(a * share for a in self.max_acceleration),  # type: ignore[arg-type]
                           tuple(j * share for j in self.max_jerk))  # type: ignore[arg-type]

    def apply_to(self, inp: ruckig.InputParameter) -> None:
        """Write these limits into a ruckig input."""
        inp.max_velocity = list(self.max_velocity)
        inp.max_acceleration = list(self.max_acceleration)
        inp.max_jerk = list(self.max_jerk)


class RuckigStatus(enum.Enum):
    """Outcome of building a ruckig chain."""

    OK = "ok"
    INVALID_INPUT = "invalid input"
    CALCULATION_FAILED = "calculation failed"


@dataclass(frozen=True)
class RuckigPath:
    """Jerk-limited time-optimal segments chained in joint space through given states."""

    segments: tuple[ruckig.Trajectory, ...] = field(repr=False, compare=False)
    start_times_s: FloatArray
    knots_rad: FloatArray
    via_velocity_rad_s: FloatArray

    @property
    def kind(self) -> PathKind:
        """Always :attr:`PathKind.RUCKIG`."""
        return PathKind.RUCKIG

    @property
    def space(self) -> str:
        """The space ``at`` answers in."""
        return "joint"

    @property
    def duration_s(self) -> float:
        """Total time of the chain."""
        return float(self.start_times_s[-1])

    def at(self, t_s: ArrayLike) -> Motion:
        """Joint position (rad), velocity (rad/s) and acceleration (rad/s²) at ``t_s``."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        flat = t.reshape(-1)
        pos = np.empty((flat.size, 3))
        vel = np.zeros((flat.size, 3))
        acc = np.zeros((flat.size, 3))
        seg_index = np.clip(np.searchsorted(self.start_times_s, flat, side="right") - 1, 0,
                            len(self.segments) - 1)
        for n, (tt, k) in enumerate(zip(flat, seg_index, strict=True)):
            if tt <= 0.0:
                pos[n] = self.knots_rad[0]
                continue
            if tt >= self.duration_s:
                pos[n] = self.knots_rad[-1]
                continue
            p, v, a = self.segments[k].at_time(tt - self.start_times_s[k])
            pos[n], vel[n], acc[n] = p, v, a
        shape = t.shape if np.ndim(t_s) else ()
        return Motion(pos.reshape(*shape, 3), vel.reshape(*shape, 3), acc.reshape(*shape, 3))


def ruckig_chain(knots_rad: ArrayLike, via_velocity_rad_s: ArrayLike,
                 limits: JointLimits) -> tuple[RuckigStatus, RuckigPath | None]:
    """Time-optimal segments from each knot to the next, passing knot k with the given velocity.

    The first and last velocities should be zero (rest to rest); each knot is passed with zero
    acceleration (community ruckig has no intermediate waypoints, so segments are chained).
    """
    q = np.asarray(knots_rad, dtype=np.float64)
    v = np.asarray(via_velocity_rad_s, dtype=np.float64)
    otg = ruckig.Ruckig(3)
    inp = ruckig.InputParameter(3)
    limits.apply_to(inp)
    segs: list[ruckig.Trajectory] = []
    starts = [0.0]
    for k in range(len(q) - 1):
        inp.current_position = list(q[k])
        inp.current_velocity = list(v[k])
        inp.current_acceleration = [0.0, 0.0, 0.0]
        inp.target_position = list(q[k + 1])
        inp.target_velocity = list(v[k + 1])
        inp.target_acceleration = [0.0, 0.0, 0.0]
        traj = ruckig.Trajectory(3)
        try:
            res = otg.calculate(inp, traj)
        except (RuntimeError, ruckig.RuckigError):  # ruckig validates its input by raising
            return RuckigStatus.INVALID_INPUT, None
        if res not in (ruckig.Result.Working, ruckig.Result.Finished):
            status = (RuckigStatus.INVALID_INPUT if res == ruckig.Result.ErrorInvalidInput
                      else RuckigStatus.CALCULATION_FAILED)
            return status, None
        segs.append(traj)
        starts.append(starts[-1] + traj.duration)
    return RuckigStatus.OK, RuckigPath(tuple(segs), np.asarray(starts), q, v)


def ruckig_optimum(knots_rad: ArrayLike, via_directions: ArrayLike, limits: JointLimits,
                   *, grid: int = 11, sweeps: int = 3) -> tuple[RuckigStatus, RuckigPath | None]:
    """The fastest :func:`ruckig_chain` through the knots over the velocities at the intermediate knots.

    Candidate directions at knot k are ``via_directions[k]`` (e.g. the spline's own joint velocity
    there, shape (K, 3)) and the central chord q[k+1] − q[k−1], which does not depend on any timing.
    Each is scaled so its largest joint component sits at that joint's velocity limit, and knot k is
    passed with λ_k times it, λ_k ∈ [0, 1] found by coordinate search (``sweeps`` passes over a grid of
    ``grid`` values per knot and direction). λ = 0, stopping at every knot, is part of the search, so
    the result is never slower than stop-and-go.
    """
    q = np.asarray(knots_rad, dtype=np.float64)
    vmax = np.asarray(limits.max_velocity)
    chord = np.zeros_like(q)
    chord[1:-1] = q[2:] - q[:-2]
    candidates = [np.asarray(via_directions, dtype=np.float64), chord]
    scaled = []
    for d in candidates:
        peak = np.max(np.abs(d) / vmax, axis=-1, keepdims=True)
        d = np.where(peak > 0.0, d / np.where(peak > 0.0, peak, 1.0), 0.0) * (1.0 - 1e-9)
        d[0] = 0.0
        d[-1] = 0.0
        scaled.append(d)
    values = np.linspace(0.0, 1.0, grid)
    vias = np.zeros_like(q)
    best_status, best = ruckig_chain(q, vias, limits)
    if best is None:
        return best_status, None
    for _ in range(sweeps):
        improved = False
        for k in range(1, len(q) - 1):
            for d in scaled:
                for val in values:
                    trial = vias.copy()
                    trial[k] = val * d[k]
                    _, path = ruckig_chain(q, trial, limits)
                    if path is not None and path.duration_s < best.duration_s - 1e-12:
                        best, vias, improved = path, trial, True
        if not improved:
            break
    return RuckigStatus.OK, best

"""The Pi-shaped pick path and its three variants."""

from __future__ import annotations

import numpy as np
import pytest

from cell.motion.kinematics import DeltaGeometry, inverse_kinematics_checked
from cell.motion.trajectory import (
    JointLimits,
    PathKind,
    chord_knot_times,
    line_path,
    pi_waypoints,
    ruckig_chain,
    ruckig_optimum,
    spline_pi_path,
)

START = np.array([0.0, -500.0, -780.0])
TARGET = np.array([0.0, 0.0, -840.0])
H = 60.0
ALPHA = 0.77
EPS = 1e-7


def _cubic(contain: bool = True) -> object:
    return spline_pi_path(PathKind.CUBIC, START, TARGET, H, ALPHA, 1.0, contain=contain)


def test_pi_waypoints_are_start_lifted_start_lifted_target_target() -> None:
    wp = pi_waypoints(START, TARGET, H, 1.0)
    assert wp == pytest.approx(np.stack([START, START + [0, 0, H], TARGET + [0, 0, H], TARGET]))  # noqa: RUF005 - numpy addition


def test_alpha_pulls_the_intermediate_points_toward_their_median_keeping_their_height() -> None:
    wp = pi_waypoints(START, TARGET, H, ALPHA)
    median_y = 0.5 * (START[1] + TARGET[1])
    assert wp[1, 1] == pytest.approx(median_y + ALPHA * (START[1] - median_y))
    assert wp[2, 1] == pytest.approx(median_y + ALPHA * (TARGET[1] - median_y))
    assert (wp[1, 2], wp[2, 2]) == pytest.approx((START[2] + H, TARGET[2] + H))


def test_pi_waypoints_reject_a_bad_alpha_or_lift() -> None:
    with pytest.raises(ValueError, match="alpha"):
        pi_waypoints(START, TARGET, H, 0.0)
    with pytest.raises(ValueError, match="lift"):
        pi_waypoints(START, TARGET, -1.0, ALPHA)


def test_knot_times_span_the_duration_and_grow_with_chord_length() -> None:
    wp = pi_waypoints(START, TARGET, H, ALPHA)
    for e in (1.0, 0.5, 1.0 / 3.0):
        t = chord_knot_times(wp, 2.0, e)
        assert t[0] == 0.0 and t[-1] == pytest.approx(2.0)
        seg = np.diff(t)
        assert seg[1] == seg.max()  # the traverse is the longest chord
    with pytest.raises(ValueError):
        chord_knot_times(np.zeros((4, 3)), 1.0)


@pytest.mark.parametrize("kind", [PathKind.CUBIC, PathKind.QUINTIC])
def test_spline_passes_through_its_four_points_with_zero_end_velocity(kind: PathKind) -> None:
    path = spline_pi_path(kind, START, TARGET, H, ALPHA, 1.0, contain=False)
    m = path.at(path.knot_times_s)
    assert m.position == pytest.approx(pi_waypoints(START, TARGET, H, ALPHA), abs=1e-9)
    assert m.velocity[0] == pytest.approx(np.zeros(3), abs=1e-9)
    assert m.velocity[-1] == pytest.approx(np.zeros(3), abs=1e-9)


@pytest.mark.parametrize("kind", [PathKind.CUBIC, PathKind.QUINTIC])
def test_velocity_and_acceleration_are_continuous_at_the_knots(kind: PathKind) -> None:
    path = spline_pi_path(kind, START, TARGET, H, ALPHA, 1.0)
    for t in path.knot_times_s[1:-1]:
        before, after = path.at(t - EPS), path.at(t + EPS)
        assert before.velocity == pytest.approx(after.velocity, abs=1e-3)
        assert before.acceleration == pytest.approx(after.acceleration, abs=1e-1)


def test_paper_cubic_jumps_in_acceleration_at_both_ends_and_the_quintic_does_not() -> None:
    cubic = spline_pi_path(PathKind.CUBIC, START, TARGET, H, ALPHA, 1.0)
    quintic = spline_pi_path(PathKind.QUINTIC, START, TARGET, H, ALPHA, 1.0)
    for t in (EPS, 1.0 - EPS):
        assert np.linalg.norm(cubic.at(t).acceleration) > 100.0  # mm/s², from zero at rest
        assert np.linalg.norm(quintic.at(t).acceleration) < 1e-2
    # Before the start and after the end the platform is at rest.
    assert cubic.at(-0.1).acceleration == pytest.approx(np.zeros(3))
    assert cubic.at(1.1).position == pytest.approx(TARGET)


@pytest.mark.parametrize("kind", [PathKind.CUBIC, PathKind.QUINTIC])
def test_contained_path_never_rises_above_the_top_of_the_pi(kind: PathKind) -> None:
    top = max(START[2], TARGET[2]) + H
    loose = spline_pi_path(kind, START, TARGET, H, ALPHA, 1.0, contain=False)
    tight = spline_pi_path(kind, START, TARGET, H, ALPHA, 1.0, contain=True)
    t = np.linspace(0.0, 1.0, 5001)
    assert loose.at(t).position[:, 2].max() > top + 1.0  # an interpolating spline bulges above h
    assert tight.at(t).position[:, 2].max() <= top + 0.05
    assert tight.at(t).position[:, 2].max() >= top - 0.5  # lowered no more than needed


def test_with_duration_runs_the_same_path_in_the_new_time() -> None:
    path = spline_pi_path(PathKind.QUINTIC, START, TARGET, H, ALPHA, 1.0)
    slow = path.with_duration(2.0)
    t = np.linspace(0.0, 1.0, 101)
    a, b = path.at(t), slow.at(2.0 * t)
    assert b.position == pytest.approx(a.position, abs=1e-9)
    assert b.velocity == pytest.approx(a.velocity / 2.0, abs=1e-7)
    assert b.acceleration == pytest.approx(a.acceleration / 4.0, abs=1e-5)
    assert slow.jerk(2.0 * t) == pytest.approx(path.jerk(t) / 8.0, abs=1e-3)
    cubic = _cubic()
    assert cubic.with_duration(0.5).at(0.25).velocity == pytest.approx(2.0 * cubic.at(0.5).velocity)


def test_line_path_is_straight_and_rests_at_both_ends() -> None:
    path = line_path(TARGET + [0, 0, 30.0], TARGET, 0.2)  # noqa: RUF005 - numpy addition
    t = np.linspace(0.0, 0.2, 201)
    p = path.at(t).position
    assert p[:, :2] == pytest.approx(np.tile(TARGET[:2], (201, 1)), abs=1e-9)
    assert np.all(np.diff(p[:, 2]) <= 1e-12)  # monotone down, no overshoot
    assert path.at(0.0).velocity == pytest.approx(np.zeros(3), abs=1e-9)
    assert path.at(0.2).acceleration == pytest.approx(np.zeros(3), abs=1e-6)


def test_ruckig_chain_passes_each_knot_with_its_velocity(geometry: DeltaGeometry) -> None:
    spline = spline_pi_path(PathKind.QUINTIC, START, TARGET, H, ALPHA, 1.0)
    q = inverse_kinematics_checked(geometry, spline.waypoints_mm)
    vias = np.zeros((4, 3))
    vias[1] = [0.5, -0.3, 0.2]
    vias[2] = [-0.4, 0.1, 0.3]
    limits = JointLimits.uniform(10.0, 150.0, 8000.0)
    status, path = ruckig_chain(q, vias, limits)
    assert path is not None, status
    for k, t in enumerate(path.start_times_s):
        m = path.at(min(t, path.duration_s - 1e-12) if k == len(q) - 1 else t)
        assert m.position == pytest.approx(q[k], abs=1e-6)
        if 0 < k < len(q) - 1:
            assert m.velocity == pytest.approx(vias[k], abs=1e-6)
    assert path.at(path.duration_s + 1.0).velocity == pytest.approx(np.zeros(3))


def test_ruckig_optimum_is_never_slower_than_stopping_at_every_knot(geometry: DeltaGeometry) -> None:
    spline = spline_pi_path(PathKind.QUINTIC, START, TARGET, H, ALPHA, 1.0)
    q = inverse_kinematics_checked(geometry, spline.waypoints_mm)
    limits = JointLimits.uniform(10.0, 150.0, 8000.0)
    _, stop_and_go = ruckig_chain(q, np.zeros((4, 3)), limits)
    directions = np.gradient(q, axis=0)
    _, best = ruckig_optimum(q, directions, limits)
    assert stop_and_go is not None and best is not None
    assert best.duration_s < 0.95 * stop_and_go.duration_s
    t = np.linspace(0.0, best.duration_s, 400)
    m = best.at(t)
    assert np.max(np.abs(m.velocity)) <= 10.0 * (1 + 1e-6)
    assert np.max(np.abs(m.acceleration)) <= 150.0 * (1 + 1e-6)


def test_ruckig_chain_reports_a_target_velocity_beyond_the_limit() -> None:
    q = np.array([[0.0, 0.0, 0.0], [0.5, 0.5, 0.5], [1.0, 1.0, 1.0]])
    vias = np.array([[0.0, 0.0, 0.0], [50.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    status, path = ruckig_chain(q, vias, JointLimits.uniform(10.0, 150.0, 8000.0))
    assert path is None and status.value != "ok"

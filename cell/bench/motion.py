"""`cell bench motion`: throughput of the kinematics, cost of planning a pick, and how close the
default pick move comes to ruckig's time optimum.

Figures are measured in one run on whatever machine runs it; compare ratios, not absolute times,
across machines (DESIGN.md §7, the machines are shared and noisy).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from cell.bench import BenchOptions
from cell.config.schema import CellConfig
from cell.motion.kinematics import DeltaGeometry, forward_kinematics, inverse_kinematics
from cell.motion.pick import MotionSettings, default_pick_target, plan_pi_move, plan_pick
from cell.motion.trajectory import PathKind


@dataclass(frozen=True)
class MotionBench:
    """The figures of one run (see :meth:`as_dict` for the JSON keys)."""

    points: int
    ik_points_per_s: float
    fk_points_per_s: float
    plan_check_ms: float
    plan_check_ms_p90: float
    pick_ok: bool
    default_move_s: float
    ruckig_optimum_s: float
    ratio_default: float
    paper_spline_s: float
    paper_spline_ruckig_s: float
    ratio_paper_spline: float
    paper_spline_passes: bool

    def as_dict(self) -> dict[str, float | int | bool]:
        """One flat mapping of every figure."""
        return dict(self.__dict__)


def _best_of(fn: Callable[[], object], repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def run_motion_bench(cfg: CellConfig, points: int = 1_000_000, picks: int = 50,
                     seed: int = 1) -> MotionBench:
    """Measure the figures of :class:`MotionBench` on this machine."""
    geom = DeltaGeometry.from_config(cfg.robot.geometry)
    rng = np.random.default_rng(seed)
    lim = cfg.robot.limits
    theta = rng.uniform(lim.position_min_rad, lim.position_max_rad, size=(points, 3))
    fk = forward_kinematics(geom, theta)
    p = fk.position_mm[fk.reachable]
    # Top up to the requested count with reachable points.
    while len(p) < points:
        extra = forward_kinematics(geom, rng.uniform(lim.position_min_rad, lim.position_max_rad,
                                                     size=(points, 3)))
        p = np.concatenate([p, extra.position_mm[extra.reachable]])
    p = p[:points]
    th = inverse_kinematics(geom, p).theta_rad
    t_ik = _best_of(lambda: inverse_kinematics(geom, p), 3)
    t_fk = _best_of(lambda: forward_kinematics(geom, th), 3)

    settings = MotionSettings.from_config(cfg)
    target = default_pick_target(cfg)
    rest = np.asarray(cfg.layout.home_robot_mm)
    drop = np.asarray(cfg.layout.bin_robot_mm)
    plan_pick(settings, rest, target, drop)  # warm caches and imports
    times = []
    ok = True
    for _ in range(picks):
        t0 = time.perf_counter()
        plan = plan_pick(settings, rest, target, drop)
        times.append(time.perf_counter() - t0)
        ok = ok and plan.ok
    ms = np.asarray(times) * 1e3

    default = plan_pi_move(settings, drop, target, with_ruckig_ratio=True)
    paper = plan_pi_move(settings, drop, target, kind=PathKind.CUBIC,
                         duration_s=cfg.trajectory.duration_s, with_ruckig_ratio=True)
    assert default.report is not None and paper.report is not None
    return MotionBench(
        points=points,
        ik_points_per_s=points / t_ik,
        fk_points_per_s=points / t_fk,
        plan_check_ms=float(np.median(ms)),
        plan_check_ms_p90=float(np.percentile(ms, 90)),
        pick_ok=ok,
        default_move_s=default.duration_s,
        ruckig_optimum_s=float(default.report.ruckig_duration_s or 0.0),
        ratio_default=float(default.report.duration_ratio or 0.0),
        paper_spline_s=paper.duration_s,
        paper_spline_ruckig_s=float(paper.report.ruckig_duration_s or 0.0),
        ratio_paper_spline=float(paper.report.duration_ratio or 0.0),
        paper_spline_passes=paper.ok,
    )


TARGETS = {
    "ik_points_per_s": (">=", 1.0e6),
    "plan_check_ms": ("<=", 5.0),
    "ratio_default": ("<=", 1.5),
}


def figures(cfg: CellConfig, options: BenchOptions) -> dict[str, float | int | bool]:
    """`cell bench motion`: :func:`run_motion_bench` on ``options.points`` points, as one flat mapping."""
    return run_motion_bench(cfg, points=options.points).as_dict()


def format_table(figures: dict[str, Any]) -> str:
    """The figures (:meth:`MotionBench.as_dict`) as a table with the issue's targets beside them."""
    b = MotionBench(**figures)
    rows = [
        ("IK, vectorised", f"{b.ik_points_per_s / 1e6:.2f} M points/s", "ik_points_per_s"),
        ("FK, vectorised", f"{b.fk_points_per_s / 1e6:.2f} M points/s", "fk_points_per_s"),
        ("plan + check one pick (median)", f"{b.plan_check_ms:.2f} ms", "plan_check_ms"),
        ("plan + check one pick (p90)", f"{b.plan_check_ms_p90:.2f} ms", ""),
        ("every pick move passes", "yes" if b.pick_ok else "NO", ""),
        ("default pick move", f"{b.default_move_s:.3f} s", ""),
        ("ruckig optimum, same points", f"{b.ruckig_optimum_s:.3f} s", ""),
        ("ratio, default move", f"{b.ratio_default:.2f}x", "ratio_default"),
        ("paper's cubic spline (t_n)", f"{b.paper_spline_s:.3f} s"
         + ("" if b.paper_spline_passes else " (fails the check)"), ""),
        ("ratio, paper's spline", f"{b.ratio_paper_spline:.2f}x", ""),
    ]
    width = max(len(r[0]) for r in rows)
    out = [f"motion benchmark ({b.points:,} points)", ""]
    for name, value, key in rows:
        target = ""
        if key in TARGETS:
            op, lim = TARGETS[key]
            val = getattr(b, key)
            met = val >= lim if op == ">=" else val <= lim
            shown = f"{lim / 1e6:g} M points/s" if key == "ik_points_per_s" else f"{lim:g}"
            target = f"target {op} {shown}: {'met' if met else 'NOT MET'}"
        out.append(f"{name:<{width}}  {value:<22} {target}")
    return "\n".join(out)

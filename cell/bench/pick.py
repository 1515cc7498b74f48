"""`cell bench pick`: how long each phase of a pick takes, what bounds it, before and after #19's changes.

The rig is the cell's own lockstep wiring (:class:`cell.run.lockstep.LockstepCell`: the pick cycle, the
controller, the fake bus with the drive models, a kinematic belt); no MuJoCo and no vision, so the figures
are the controller's and the motion limits', the same on any machine (simulated clock).

What bounds each phase: the approach and the place are timed to the joint limits, so for each move run the
bench names the joint and the limit (velocity, acceleration, jerk, the jump of acceleration at an end) whose
peak sets its duration, and that peak's share of the limit; the grip's search runs at ``[pick]
search_speed_mm_s`` (the vacuum switch's delay times that speed must fit in the cup's compliance) and waits
for the switch; the straight lift is ``[pick] lift_mm`` at the limits. "Before" is the pick as it was before
issue #19 (a 10 mm straight lift before the place move, moving moves not re-timed), measured in the same run.
"""

from __future__ import annotations

from dataclasses import replace
from itertools import pairwise
from typing import Any

import numpy as np

from cell.bench import BenchOptions
from cell.config.schema import CellConfig

PICK_STATES = ("approach", "track", "grip", "lift", "place", "release")


def pick_phases(cfg: CellConfig, belt_speed_mm_s: float, *, devices: int = 24, pitch_mm: float = 600.0,
                seed: int = 1) -> dict[str, Any]:
    """Run ``devices`` battery devices ``pitch_mm`` apart past the robot; the mean time in each pick state.

    Returns ``belt_speed_m_s``, ``devices``, ``picked``, ``missed`` (reason → count), ``phase_ms`` (state →
    mean milliseconds per pick) and ``cycle_ms`` (their sum: one pick from the approach's start to the
    release's end, without waiting in idle).
    """
    from cell.run.lockstep import LockstepCell
    from cell.sim.lockstep import Device

    rng = np.random.default_rng(seed)
    belt = [Device(i + 1, x_mm=-200.0 - pitch_mm * i, y_mm=float(rng.uniform(150.0, 650.0)),
                   angle_rad=float(rng.uniform(-np.pi, np.pi)), height_mm=float(rng.uniform(6.0, 12.0)))
            for i in range(devices)]
    cell = LockstepCell(belt, cfg, belt_speed_mm_s=belt_speed_mm_s)
    events: list[tuple[int, str]] = []
    moves: dict[int, Any] = {}  # the moves run: every pick's approach and place, by the object that ran them
    seconds = 10.0 + (devices * pitch_mm + 3000.0) / max(belt_speed_mm_s, 1.0)
    t, step = 0.0, 0.01
    while t < seconds and len(cell.machine.ledger) < devices:
        cell.run(step)
        t += step
        a = cell.machine.active
        if a is not None:
            moves[id(a.approach)] = ("approach", a.approach)
            if a.place is not None:
                moves[id(a.place)] = ("place", a.place)
        fresh = cell.machine.events
        if fresh:
            events.extend(fresh)
            fresh.clear()  # the machine trims its own log; keep every entry here
    durations: dict[str, list[float]] = {s: [] for s in PICK_STATES}
    for (t0, state), (t1, _) in pairwise(events):
        if state in durations:
            durations[state].append((t1 - t0) * 1e-6)
    phase_ms = {s: float(np.mean(v)) if v else 0.0 for s, v in durations.items()}
    missed: dict[str, int] = {}
    for e in cell.machine.ledger:
        if e.reason is not None:
            missed[e.reason.value] = missed.get(e.reason.value, 0) + 1
    picked = sum(1 for e in cell.machine.ledger if e.reason is None)
    return {"belt_speed_m_s": belt_speed_mm_s / 1000.0, "devices": devices, "pitch_mm": pitch_mm,
            "picked": picked, "missed": missed, "phase_ms": phase_ms, "cycle_ms": float(sum(phase_ms.values())),
            "bounds": move_bounds(list(moves.values()), cfg.cycle.period_s)}


def move_bounds(moves: list[tuple[str, Any]], period_s: float) -> dict[str, dict[str, Any]]:
    """For the approach and the place: how many moves each (joint, limit) bound, and the mean share of that
    limit their peaks reached (1.0: as fast as the limit allows)."""
    out: dict[str, dict[str, Any]] = {}
    for phase in ("approach", "place"):
        tally: dict[str, list[float]] = {}
        for kind, move in moves:
            if kind != phase or move.report is None:
                continue
            joint, quantity, share = move.report.binding(period_s)
            tally.setdefault(f"joint {joint + 1} {quantity.value}", []).append(share)
        if tally:
            key = max(tally, key=lambda k: len(tally[k]))
            out[phase] = {"bound": key, "moves": sum(len(v) for v in tally.values()), "of_them": len(tally[key]),
                          "share_of_limit": float(np.mean(tally[key])),
                          "all": {k: len(v) for k, v in sorted(tally.items())}}
    return out


BEFORE_LIFT_MM = 10.0
"""The straight lift of the pick before issue #19 blended it into the place move (the "before" row, whose moves
are not re-timed either: ``[trajectory] moving_limit_share`` 0)."""


def bench_pick(cfg: CellConfig, speeds_mm_s: tuple[float, ...] = (350.0, 700.0)) -> dict[str, Any]:
    """`cell bench pick`: :func:`pick_phases` at each belt speed, and at the first speed the pick as it was
    before #19 (``before``); ``cycle_ms`` is the paper's speed's."""
    runs = [pick_phases(cfg, v) for v in speeds_mm_s]
    before = pick_phases(replace(cfg, pick=replace(cfg.pick, lift_mm=BEFORE_LIFT_MM),
                                 trajectory=replace(cfg.trajectory, moving_limit_share=0.0)), speeds_mm_s[0])
    return {"cycle_ms": runs[0]["cycle_ms"], "picks_per_minute_max": 60_000.0 / runs[0]["cycle_ms"],
            "before_cycle_ms": before["cycle_ms"], "runs": runs, "before": before}


def figures(cfg: CellConfig, options: BenchOptions) -> dict[str, Any]:
    """`cell bench pick`: :func:`bench_pick` at its belt speeds (it takes no options)."""
    return bench_pick(cfg)


def format_table(figures: dict[str, Any]) -> str:
    """The table `cell bench pick` prints: the phases now and before, then what bounds each phase."""
    lines = ["pick phases on the kinematic lockstep rig (mean ms per pick, simulated clock)", ""]
    head = "         belt m/s  picked  " + "  ".join(f"{s:>8s}" for s in PICK_STATES) + "     cycle"
    lines.append(head)
    rows = [("now", r) for r in figures["runs"]] + [("before", figures["before"])]
    for label, r in rows:
        cells = "  ".join(f"{r['phase_ms'][s]:8.1f}" for s in PICK_STATES)
        lines.append(f"{label:<8} {r['belt_speed_m_s']:8.2f}  {r['picked']:3d}/{r['devices']:<3d} {cells}  "
                     f"{r['cycle_ms']:8.1f}")
    lines.append("")
    first = figures["runs"][0]
    for phase, b in first["bounds"].items():
        lines.append(f"{phase:<8} bound by {b['bound']} in {b['of_them']} of {b['moves']} moves, at "
                     f"{100.0 * b['share_of_limit']:.0f} % of the limit (all: "
                     + ", ".join(f"{k} {n}" for k, n in b["all"].items()) + ")")
    lines.append("grip     the search at [pick] search_speed_mm_s, then the vacuum switch's delay")
    lines.append("")
    lines.append(f"one robot: at most {figures['picks_per_minute_max']:.1f} picks a minute at "
                 f"{first['belt_speed_m_s']:.2f} m/s (before: {60_000.0 / figures['before_cycle_ms']:.1f})")
    return "\n".join(lines)

"""`cell bench pick`: how long each phase of a pick takes, on the kinematic lockstep rig.

The rig is the cell's own lockstep wiring (:class:`cell.run.lockstep.LockstepCell`: the pick cycle, the
controller, the fake bus with the drive models, a kinematic belt); no MuJoCo and no vision, so the figures
are the controller's and the motion limits', the same on any machine.
"""

from __future__ import annotations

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
    seconds = 10.0 + (devices * pitch_mm + 3000.0) / max(belt_speed_mm_s, 1.0)
    t, step = 0.0, 0.05
    while t < seconds and len(cell.machine.ledger) < devices:
        cell.run(step)
        t += step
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
            "picked": picked, "missed": missed, "phase_ms": phase_ms, "cycle_ms": float(sum(phase_ms.values()))}


def bench_pick(cfg: CellConfig, speeds_mm_s: tuple[float, ...] = (350.0, 700.0)) -> dict[str, Any]:
    """`cell bench pick`: :func:`pick_phases` at each belt speed; ``cycle_ms`` is the paper's speed's."""
    runs = [pick_phases(cfg, v) for v in speeds_mm_s]
    return {"cycle_ms": runs[0]["cycle_ms"], "picks_per_minute_max": 60_000.0 / runs[0]["cycle_ms"],
            "runs": runs}


def figures(cfg: CellConfig, options: BenchOptions) -> dict[str, Any]:
    """`cell bench pick`: :func:`bench_pick` at its belt speeds (it takes no options)."""
    return bench_pick(cfg)


def format_table(figures: dict[str, Any]) -> str:
    """The table `cell bench pick` prints."""
    lines = ["pick phases on the kinematic lockstep rig (mean ms per pick)", ""]
    head = "belt m/s  picked  " + "  ".join(f"{s:>8s}" for s in PICK_STATES) + "     cycle"
    lines.append(head)
    for r in figures["runs"]:
        cells = "  ".join(f"{r['phase_ms'][s]:8.1f}" for s in PICK_STATES)
        lines.append(f"{r['belt_speed_m_s']:8.2f}  {r['picked']:3d}/{r['devices']:<3d} {cells}  {r['cycle_ms']:8.1f}")
    lines.append("")
    lines.append(f"one robot: at most {figures['picks_per_minute_max']:.1f} picks a minute at "
                 f"{figures['runs'][0]['belt_speed_m_s']:.2f} m/s")
    return "\n".join(lines)

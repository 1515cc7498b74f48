"""`cell bench e2e`: the simulated cell end to end in lockstep, at rising belt speeds and falling spacings;
the limits at which every battery device is still removed."""

from __future__ import annotations

import sys
from typing import Any

from cell.bench import BenchOptions
from cell.config.schema import CellConfig
from cell.run.sim import run_sim
from cell.run.twin import SimOptions

DEVICES = 20  # devices per run unless --devices says otherwise


def bench_e2e(cfg: CellConfig, *, devices: int = 20, seed: int = 5,
              speeds_m_s: tuple[float, ...] = (0.35, 0.42, 0.5, 0.6, 0.7),
              spacings_mm: tuple[float, ...] = (300.0, 270.0, 240.0, 210.0, 180.0, 150.0, 120.0),
              out: str = "runs/bench-e2e",
              log: Any = sys.stderr) -> dict[str, Any]:
    """`cell bench e2e`: lockstep runs of ``devices`` devices; the largest belt speed (at a fixed 300 mm pitch,
    so the feed grows with the speed) and the smallest spacing (at the paper's 0.35 m/s) at which every
    battery device is still removed."""
    rows = []

    def one(speed: float, spacing: float) -> dict[str, Any]:
        opts = SimOptions(devices=devices, seed=seed, belt_speed_m_s=speed, spacing_mm=spacing, lockstep=True,
                          out=f"{out}/v{speed:.2f}-s{spacing:.0f}", progress=False, hmi=False)
        r = run_sim(cfg, opts, log=log)
        row = {"belt_speed_m_s": speed, "spacing_mm": spacing, "battery_devices": r["battery_devices"],
               "removed": r["removed"], "false_picks": r["false_picks"], "picks_per_minute": r["picks_per_minute"]}
        print(f"belt {speed:.2f} m/s, spacing {spacing:.0f} mm: removed {r['removed']}/{r['battery_devices']}, "
              f"false picks {r['false_picks']}", file=log)
        rows.append(row)
        return row

    best_speed = None
    for v in speeds_m_s:
        row = one(v, spacings_mm[0])
        if row["removed"] < row["battery_devices"]:
            break
        best_speed = v
    best_spacing = None
    for s in spacings_mm:
        done = [r for r in rows if r["belt_speed_m_s"] == speeds_m_s[0] and r["spacing_mm"] == s]
        row = done[0] if done else one(speeds_m_s[0], s)
        if row["removed"] < row["battery_devices"]:
            break
        best_spacing = s
    return {"max_belt_speed_m_s": best_speed, "min_spacing_mm": best_spacing, "devices": devices, "runs": rows}


def figures(cfg: CellConfig, options: BenchOptions) -> dict[str, Any]:
    """`cell bench e2e`: :func:`bench_e2e` on ``options.devices`` (default :data:`DEVICES`) devices a run."""
    return bench_e2e(cfg, devices=DEVICES if options.devices is None else options.devices)


def format_table(e2e: dict[str, Any]) -> str:
    """The table `cell bench e2e` prints: one row a run, then the two limits."""
    lines = ["", "end to end, lockstep (removal must stay at 100 %)"]
    for row in e2e["runs"]:
        lines.append(f"  belt {row['belt_speed_m_s']:.2f} m/s  spacing {row['spacing_mm']:5.0f} mm  removed "
                     f"{row['removed']}/{row['battery_devices']}  false picks {row['false_picks']}")
    lines.append(f"largest belt speed at 100 %: {e2e['max_belt_speed_m_s']} m/s; smallest spacing at 0.35 m/s: "
                 f"{e2e['min_spacing_mm']} mm ({e2e['devices']} devices per run)")
    return "\n".join(lines)

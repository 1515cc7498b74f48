"""`cell bench e2e`: the simulated cell end to end in lockstep, at rising belt speeds and falling spacings;
the limits at which every battery device is still removed, per number of robots on the line (``--robots``).

Every figure is on the simulated clock (lockstep): what the cell removes when every process keeps up, the
same on any machine. With several robot counts the bench also draws ``e2e.png`` (the limits against the
number of robots) in its output folder.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from cell.bench import BenchOptions
from cell.config.line import with_robots
from cell.config.schema import CellConfig
from cell.run.sim import run_sim
from cell.run.twin import SimOptions

DEVICES = 20  # devices per run unless --devices says otherwise
SPEEDS_M_S = (0.35, 0.42, 0.5, 0.6, 0.7, 0.85, 1.0, 1.2, 1.4)
SPACINGS_MM = (300.0, 270.0, 240.0, 210.0, 180.0, 150.0, 120.0, 100.0, 80.0)


def bench_e2e(cfg: CellConfig, *, devices: int = 20, seed: int = 5,
              speeds_m_s: tuple[float, ...] = SPEEDS_M_S, spacings_mm: tuple[float, ...] = SPACINGS_MM,
              out: str = "runs/bench-e2e", robots: int = 1, log: Any = sys.stderr) -> dict[str, Any]:
    """`cell bench e2e` for one line of ``robots`` robots (:func:`~cell.config.line.with_robots`): lockstep runs
    of ``devices`` devices; the largest belt speed (at a fixed 300 mm pitch, so the feed grows with the speed)
    and the smallest spacing (at the paper's 0.35 m/s) at which every battery device is still removed, each
    sweep stopping at its first run that misses one."""
    rows = []
    line = with_robots(cfg, robots) if robots != cfg.robot_count else cfg

    def one(speed: float, spacing: float) -> dict[str, Any]:
        opts = SimOptions(devices=devices, seed=seed, belt_speed_m_s=speed, spacing_mm=spacing, lockstep=True,
                          out=f"{out}/r{robots}-v{speed:.2f}-s{spacing:.0f}", progress=False, hmi=False)
        r = run_sim(line, opts, log=log)
        row = {"robots": robots, "belt_speed_m_s": speed, "spacing_mm": spacing,
               "battery_devices": r["battery_devices"], "removed": r["removed"], "false_picks": r["false_picks"],
               "picks_per_minute": r["picks_per_minute"]}
        print(f"{robots} robot(s), belt {speed:.2f} m/s, spacing {spacing:.0f} mm: removed "
              f"{r['removed']}/{r['battery_devices']}, false picks {r['false_picks']}", file=log)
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
    return {"robots": robots, "max_belt_speed_m_s": best_speed, "min_spacing_mm": best_spacing, "devices": devices,
            "runs": rows}


def figures(cfg: CellConfig, options: BenchOptions) -> dict[str, Any]:
    """`cell bench e2e`: :func:`bench_e2e` on ``options.devices`` (default :data:`DEVICES`) devices a run, for
    each robot count of ``options.robots``; with one count its figures, with several ``lines`` (one each)
    and the plot."""
    devices = DEVICES if options.devices is None else options.devices
    counts = options.robots or (cfg.robot_count,)
    lines = [bench_e2e(cfg, devices=devices, robots=n) for n in counts]
    if len(lines) == 1:
        return lines[0]
    return {"lines": lines, "devices": devices, "plot": plot_lines(lines, Path("runs/bench-e2e") / "e2e.png")}


def plot_lines(lines: list[dict[str, Any]], path: Path) -> str:
    """The limits against the number of robots (two panels), as a PNG at ``path``; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [f["robots"] for f in lines]
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.6))
    speed = [f["max_belt_speed_m_s"] or 0.0 for f in lines]
    spacing = [f["min_spacing_mm"] or 0.0 for f in lines]
    a.plot(n, speed, "o-")
    a.set(xlabel="robots on the line", ylabel="largest belt speed, m/s", title="at a 300 mm pitch",
          xticks=n)
    b.plot(n, spacing, "o-", color="tab:orange")
    b.set(xlabel="robots on the line", ylabel="smallest spacing, mm",
          title=f"at 0.35 m/s (the sweep ends at {SPACINGS_MM[-1]:.0f} mm)", xticks=n)
    for ax in (a, b):
        ax.grid(alpha=0.3)
    fig.suptitle(f"every battery device removed (lockstep, {lines[0]['devices']} devices a run)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def _one_table(e2e: dict[str, Any]) -> list[str]:
    lines = []
    for row in e2e["runs"]:
        lines.append(f"  belt {row['belt_speed_m_s']:.2f} m/s  spacing {row['spacing_mm']:5.0f} mm  removed "
                     f"{row['removed']}/{row['battery_devices']}  false picks {row['false_picks']}")
    lines.append(f"largest belt speed at 100 %: {e2e['max_belt_speed_m_s']} m/s; smallest spacing at 0.35 m/s: "
                 f"{e2e['min_spacing_mm']} mm ({e2e['devices']} devices per run)")
    return lines


def format_table(e2e: dict[str, Any]) -> str:
    """The table `cell bench e2e` prints: one row a run, then the two limits; with several robot counts a
    block each, then the limits per count and the plot."""
    lines = ["", "end to end, lockstep (removal must stay at 100 %)"]
    if "lines" not in e2e:
        return "\n".join(lines + _one_table(e2e))
    for f in e2e["lines"]:
        lines.append(f"{f['robots']} robot(s):")
        lines += _one_table(f)
    lines += ["", "robots  largest belt speed (300 mm pitch)  smallest spacing (0.35 m/s)"]
    for f in e2e["lines"]:
        lines.append(f"{f['robots']:>6}  {str(f['max_belt_speed_m_s']) + ' m/s':>34}  "
                     f"{str(f['min_spacing_mm']) + ' mm':>27}")
    lines.append(f"plot: {e2e['plot']}")
    return "\n".join(lines)

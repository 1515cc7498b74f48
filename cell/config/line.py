"""A line of several robots on one belt: the chain they need, a line built at a pitch, and the start-up check
that refuses a layout where two robots could meet (docs/decisions/0029-robot-line.md).

A robot's *working volume* here is the rectangle (belt frame, x along the belt, y across) that holds
everything of it that moves: the circle its upper arms sweep about the base (radius R + l) and the path of its
cup — the pick window over the belt, its home and its bin — widened by ``[line] clearance_mm`` for the platform
and the device it carries. Two robots whose rectangles meet could collide (or one could drop into the other's
bin); the check says which and by how much.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from cell.config.schema import CellConfig, LineConfig, RobotPlacement

ROBOT_SLAVES = ("el7_drive", "el7_drive", "el7_drive", "dio")
"""One robot's slaves, in chain order: three drives (arms 1, 2, 3) and its I/O terminal (valve, vacuum)."""

DEFAULT_PITCH_MM = 1000.0
"""Base-to-base distance along the belt of a line made by :func:`with_robots` (the default robot's working
volume is 900 mm long: arms 820 mm, cup path 600 mm and the clearance)."""


def line_chain(robots: int) -> tuple[str, ...]:
    """The EtherCAT chain of ``robots`` robots and the belt encoder: each robot's slaves, upstream robot
    first, then the encoder interface."""
    return ROBOT_SLAVES * robots + ("encoder",)


def with_robots(cfg: CellConfig, robots: int, pitch_mm: float = DEFAULT_PITCH_MM) -> CellConfig:
    """``cfg`` with ``robots`` robots ``pitch_mm`` apart along the belt, the first where ``cfg`` puts its first,
    each with the first one's bin side; the chain grows to match when it was the one-robot chain, and the belt
    runs at least 1 m past the last robot. ``robots`` 1 gives the one robot of ``[layout]``."""
    if robots < 1:
        raise ValueError(f"a line needs at least one robot, not {robots}")
    first = cfg.placements()[0]
    if robots == 1:
        line = LineConfig((), cfg.line.clearance_mm)
        lay = replace(cfg.layout, robot_x_mm=first.x_mm, robot_y_mm=first.y_mm, bin_robot_mm=first.bin_robot_mm)
        chain = line_chain(1) if cfg.ethercat.chain == line_chain(cfg.robot_count) else cfg.ethercat.chain
        return replace(cfg, line=line, layout=lay, ethercat=replace(cfg.ethercat, chain=chain))
    placements = tuple(RobotPlacement(first.x_mm + k * pitch_mm, first.y_mm, first.bin_robot_mm)
                       for k in range(robots))
    chain = cfg.ethercat.chain
    if chain == line_chain(cfg.robot_count):
        chain = line_chain(robots)
    belt = cfg.belt
    length = max(belt.length_mm, placements[-1].x_mm + 1000.0)
    return replace(cfg, line=replace(cfg.line, robots=placements), ethercat=replace(cfg.ethercat, chain=chain),
                   belt=replace(belt, length_mm=length))


@dataclass(frozen=True)
class Volume:
    """A robot's working volume seen from above: a rectangle in the belt frame (mm)."""

    x0_mm: float
    x1_mm: float
    y0_mm: float
    y1_mm: float

    def overlap_mm(self, other: Volume) -> float:
        """How far the two rectangles overlap along the belt (0 when they do not meet at all)."""
        if self.y1_mm <= other.y0_mm or other.y1_mm <= self.y0_mm:
            return 0.0
        return max(0.0, min(self.x1_mm, other.x1_mm) - max(self.x0_mm, other.x0_mm))


def working_volume(cfg: CellConfig, k: int) -> Volume:
    """Robot ``k``'s working volume (see the module docstring)."""
    p = cfg.placements()[k]
    g = cfg.robot.geometry
    lay = cfg.layout
    c = cfg.line.clearance_mm
    arms = g.base_radius_mm + g.arm_length_mm
    xs = [lay.pick_window_x_mm[0], lay.pick_window_x_mm[1], lay.home_robot_mm[0], p.bin_robot_mm[0]]
    # the cup reaches over the belt wherever the window is, and to home and bin
    ys = [-p.y_mm, cfg.belt.width_mm - p.y_mm, lay.home_robot_mm[1], p.bin_robot_mm[1]]
    return Volume(p.x_mm + min(min(xs) - c, -arms), p.x_mm + max(max(xs) + c, arms),
                  p.y_mm + min(min(ys) - c, -arms), p.y_mm + max(max(ys) + c, arms))


def line_problems(cfg: CellConfig, *, chain: bool = True) -> list[tuple[str, str]]:
    """What is wrong with the line's layout and wiring, as (setting, message) pairs; empty when it is sound.

    Robots must be listed upstream first, each robot's slaves must be in the chain (3 drives and an I/O
    terminal per robot, one encoder; not checked without ``chain``), no two working volumes may meet, and every
    robot's pick window must lie on the belt.
    """
    out: list[tuple[str, str]] = []
    n = cfg.robot_count
    kinds = cfg.ethercat.chain
    drives, dios, encoders = kinds.count("el7_drive"), kinds.count("dio"), kinds.count("encoder")
    if chain and (drives != 3 * n or dios != n or encoders != 1):
        out.append(("ethercat.chain", f"{n} robot(s) need {3 * n} drives, {n} I/O terminal(s) and one encoder; "
                                      f"the chain holds {drives}, {dios} and {encoders}"))
    places = cfg.placements()
    for k in range(1, n):
        if places[k].x_mm <= places[k - 1].x_mm:
            out.append((f"line.robots[{k}].x_mm", "robots are listed upstream first: x must grow"))
    vols = [working_volume(cfg, k) for k in range(n)]
    for i in range(n):
        for j in range(i + 1, n):
            o = vols[i].overlap_mm(vols[j])
            if o > 0.0:
                out.append((f"line.robots[{j}].x_mm",
                            f"robot {j + 1}'s working volume meets robot {i + 1}'s by {o:.0f} mm along the belt "
                            f"(robot {i + 1}: x {vols[i].x0_mm:.0f}..{vols[i].x1_mm:.0f} mm, robot {j + 1}: "
                            f"{vols[j].x0_mm:.0f}..{vols[j].x1_mm:.0f} mm; arms, cup path and bin with "
                            f"{cfg.line.clearance_mm:g} mm clearance)"))
    for k in range(n):
        end = places[k].x_mm + cfg.layout.pick_window_x_mm[1]
        if end > cfg.belt.length_mm:
            key = f"line.robots[{k}].x_mm" if cfg.line.robots else "layout.robot_x_mm"
            out.append((key, f"robot {k + 1}'s pick window ends at {end:.0f} mm, past the belt's end "
                             f"({cfg.belt.length_mm:g} mm)"))
    return out

"""`cell plant …`: the plant twin's processes, each a function of the configuration and its typed options
(a composition root: it joins the twin in :mod:`cell.sim` with the emulator and the links).

- :func:`twin_process` — `cell plant twin`: robot, belt and X-ray at the far end of a plant link;
- :func:`emulator_process` — `cell plant ethercat`: the EtherCAT slave emulator (with ``link``: the slaves
  of the twin in another process);
- :func:`plant_sim_process` — `cell plant sim`: the whole twin inside the emulator (lockstep runs);
- :func:`belt_command`, :func:`report_command` — `cell plant belt|report`: a running twin's conveyor switch
  and its progress and truth.

The simulated cell (:mod:`cell.run.sim`) starts the same functions in their own processes
(:mod:`cell.run.launch`, decision 0017) that a plant engineer starts by hand with the README's commands.
"""

from __future__ import annotations

import json
import sys
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

from cell.config.schema import CellConfig
from cell.run.twin import SimOptions


@dataclass(frozen=True)
class TwinOptions:
    """`cell plant twin`: its plant link, line ring and control socket, and the belt it carries."""

    link: str = "cell-plnk"
    lines: str = "cell-lines"
    control: str = "/tmp/cell-plant.sock"
    create: bool = False  # make the link and the ring (and remove them at the end): the twin started first
    calibration: str | None = None  # write the twin detector's calibration here
    scene: SimOptions = field(default_factory=SimOptions)


def twin_process(cfg: CellConfig, opts: TwinOptions) -> int:
    """`cell plant twin`: the twin until SIGTERM (:func:`cell.run.twin.twin_main`), with ``create`` the owner
    of the link and the ring; 2 when they exist already, the seed is reserved for the blind evaluation or
    the touching and overlap shares are none (said on stderr)."""
    from cell.run.twin import scene_refusal, twin_main

    why = scene_refusal(opts.scene, "cell plant twin")
    if why:
        print(why, file=sys.stderr)
        return 2

    with ExitStack() as owned:
        if opts.create:
            # started by hand: the twin owns the plant link and the line ring (removed when it ends)
            from cell.io.links.linering import LineRingWriter
            from cell.sim.plantlink import PlantLink

            pixels = cfg.detector.binned_pixels
            try:
                owned.enter_context(PlantLink.create(opts.link, robots=cfg.robot_count))
                owned.enter_context(LineRingWriter.create(opts.lines, pixels, cfg.vision.line_slots))
            except FileExistsError as exc:
                print(f"cell plant twin: {exc.filename or exc} exists already (another twin, or a leftover in "
                      "/dev/shm)", file=sys.stderr)
                return 2
        if opts.calibration:
            from cell.run.vision import twin_calibration

            twin_calibration(cfg, opts.scene.seed).save(opts.calibration)
            print(f"plant twin: detector calibration written to {opts.calibration}", flush=True)
        return twin_main(cfg, opts.link, opts.lines, opts.control, opts.scene)


@dataclass(frozen=True)
class EmulatorOptions:
    """`cell plant ethercat`: where it answers frames and commands."""

    iface: str
    control: str | None = None
    cpu: int | None = None
    belt_moving: bool = False  # no link: the belt starts at its nominal speed
    link: str | None = None  # a plant link to the twin in another process


def emulator_process(cfg: CellConfig, opts: EmulatorOptions) -> int:
    """`cell plant ethercat`: serve the configured chain on ``opts.iface`` until SIGTERM."""
    from cell.sim.ethercat.emulator import Ticker, build_chain, serve

    ticker = None
    if opts.link:
        from cell.run.assemble import home_counts
        from cell.run.twin import link_slaves
        from cell.sim.plantlink import PlantLink

        chain = build_chain(cfg, home_counts(cfg), 0.0)
        link = PlantLink.attach(opts.link)
        ticker = Ticker(chain, on_tick=link_slaves(cfg, [s.model for s in chain.slaves], link))
    else:
        chain = build_chain(cfg, belt_speed_mm_s=cfg.belt.speed_mm_s if opts.belt_moving else 0.0)
    print(f"emulating {len(chain.slaves)} slaves on {opts.iface}: "
          + ", ".join(s.spec.name for s in chain.slaves), flush=True)
    serve(chain, opts.iface, opts.control, cpu=opts.cpu, log=sys.stdout, ticker=ticker)
    return 0


@dataclass(frozen=True)
class PlantSimOptions:
    """`cell plant sim`: the emulator's interface, its control socket, the line ring and the belt."""

    iface: str
    control: str
    lines: str
    cpu: int | None = None
    scene: SimOptions = field(default_factory=SimOptions)


def plant_sim_process(cfg: CellConfig, opts: PlantSimOptions) -> int:
    """`cell plant sim`: :func:`cell.run.twin.plant_main` until SIGTERM."""
    from cell.run.twin import plant_main

    return plant_main(cfg, opts.iface, opts.control, opts.lines, opts.scene, opts.cpu)


def belt_command(control: str, speed_m_s: float) -> int:
    """`cell plant belt`: set the running twin's belt speed; 2 when it does not answer (said on stderr)."""
    from cell.sim.ethercat.netns import EmulatorControl

    ctl = EmulatorControl(control, timeout_s=5.0)
    try:
        ctl.send(cmd="belt_speed", speed_mm_s=speed_m_s * 1000.0)
    except (OSError, RuntimeError) as exc:
        print(f"cell plant belt: the plant twin at {control} does not answer: {exc}", file=sys.stderr)
        return 2
    finally:
        ctl.close()
    print(f"belt at {speed_m_s:g} m/s")
    return 0


def report_command(control: str, out: str | None) -> int:
    """`cell plant report`: the running twin's progress as one JSON line, and with ``out`` its truth file
    written there; 2 when it does not answer (said on stderr)."""
    from cell.sim.ethercat.netns import EmulatorControl

    ctl = EmulatorControl(control, timeout_s=30.0)
    try:
        progress = ctl.send(cmd="progress")
        if out:
            ctl.send(cmd="report", path=str(Path(out).resolve()))
    except (OSError, RuntimeError) as exc:
        print(f"cell plant report: the plant twin at {control} does not answer: {exc}", file=sys.stderr)
        return 2
    finally:
        ctl.close()
    print(json.dumps({k: v for k, v in progress.items() if k != "ok"}))
    return 0

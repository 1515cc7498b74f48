"""The plant twin's processes: the belt scene, the simulated plant behind the EtherCAT slaves, and the main
loops of `cell plant twin` (:func:`twin_main`) and `cell plant sim` (:func:`plant_main`).

The composition root of the twin's side: :mod:`cell.run.plant` starts these as processes and
:mod:`cell.run.sim` orchestrates them with the controller and the vision worker. Nothing here imports either.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from cell.config import CellConfig
from cell.io.ethercat.cia402 import PositionScaling
from cell.run.assemble import home_counts

FEED_PITCH_MM = 300.0  # the default feed: a device every 0.86 s (70 a minute), 300 mm apart at 0.35 m/s
FEED_BELT_SPEED_M_S = 0.35
TWIN_RT_PRIORITY = 20  # SCHED_FIFO of `cell plant twin` (emulator 40, controller 50)
TWIN_STEP_NS = 2_000_000
"""How often the wall-clock plant twin takes the emulator's wires and steps (its physics still in 1 ms steps):
every second period halves its wake-ups and link work, the CPU a 2-core host's vision worker needs, for at
most 1 ms more delay between a drive's position and the arm (decision 0033)."""
PRERENDER_LIMIT_BYTES = 3 << 30  # X-ray lines of a belt up to this size are rendered before it starts


@dataclass(frozen=True)
class SimOptions:
    """What `cell run --sim` runs (the paper's experiment by default)."""

    devices: int = 120
    battery_share: float = 0.7
    touching_share: float = 0.0  # share of devices laid against the previous one (touching it)
    overlap_share: float = 0.0  # share of devices laid partly on top of the previous one
    variety: bool = False  # the harder belt: Variety.harder() (further families, loose cells, upside down, ...)
    belt_speed_m_s: float = 0.35
    spacing_mm: float | None = None  # mean pitch between device starts (mm); drawn from 0.5–1.5 × this
    # None: the paper's feed, FEED_PITCH_MM at FEED_BELT_SPEED_M_S, at any belt speed (decision 0012)
    seed: int = 1
    lockstep: bool = False
    out: str = "runs/sim"
    backend: str | None = None
    max_belt_s: float | None = None
    progress: bool = True
    hmi: bool = True
    network: bool = True  # False: the fake bus even where a network namespace could be made
    auto_reset: bool = True  # real time: a simulated operator resets a fault after 1 s (counted in the report)
    config_path: str | None = None  # the configuration file every process of the run is started with

    @property
    def pitch_mm(self) -> float:
        """The mean pitch between device starts: ``spacing_mm``, or the feed's pitch at this belt speed."""
        if self.spacing_mm is not None:
            return self.spacing_mm
        return FEED_PITCH_MM * self.belt_speed_m_s / FEED_BELT_SPEED_M_S


def scene_refusal(opts: SimOptions, what: str) -> str | None:
    """Why ``what`` cannot make the belt ``opts`` asks for (its seed reserved for the blind evaluation,
    decision 0019; touching and overlap shares that are no shares summing to at most 1), as the line a
    command says on stderr before it exits 2; None where it can."""
    from cell.vision_worker.blind import refusal

    why = refusal(opts.seed, what)
    if why is None and not (opts.touching_share >= 0.0 and opts.overlap_share >= 0.0
                            and opts.touching_share + opts.overlap_share <= 1.0):
        why = (f"{what}: --touching {opts.touching_share} and --overlap {opts.overlap_share} are not shares "
               "between 0 and 1 that sum to at most 1")
    return why


def make_scene(opts: SimOptions) -> Any:
    """The belt of devices the run uses (the plant and the report build the same one from the options);
    ReservedSeedError for a seed reserved for the blind evaluation (decision 0019)."""
    from cell.sim.xray.scene import Layout, random_scene
    from cell.vision_worker.blind import refuse_reserved

    refuse_reserved(opts.seed, "a twin belt")

    lo, hi = 0.5 * opts.pitch_mm, 1.5 * opts.pitch_mm
    from cell.sim.xray.devices import Variety

    layout = Layout(pitch_mm=(lo, hi), touching_probability=opts.touching_share,
                    overlap_probability=opts.overlap_share)
    return random_scene(opts.seed, opts.devices, layout, battery_fraction=opts.battery_share,
                        variety=Variety.harder() if opts.variety else None)


LINE_HANDOVER_MM = 250.0
"""On a line, a robot's twin hands a device to the next one's once its footprint is this far before the next
robot's pick window, at the latest (half the longest device the next robot can then still meet in its twin)."""


def live_zone_x_mm(cfg: CellConfig, upstream_mm: float = 400.0, downstream_mm: float = 300.0,
                   robot: int = 0) -> tuple[float, float]:
    """Belt-frame x range in which the plant's devices are MuJoCo bodies of ``robot``'s twin: its pick window
    with margins (the cup touches nothing outside the window; a device rides the belt exactly elsewhere). On
    a line the zone ends :data:`LINE_HANDOVER_MM` before the next robot's window, if that comes sooner."""
    lo, hi = cfg.layout.pick_window_x_mm
    places = cfg.placements()
    x = places[robot].x_mm
    end = x + hi + downstream_mm
    if robot + 1 < len(places):
        end = min(end, places[robot + 1].x_mm + lo - LINE_HANDOVER_MM)
    return x + lo - upstream_mm, end


def stacked_heights_mm(devices: Sequence[Any]) -> dict[int, float]:
    """The height of each device's box in the robot twin, by id: its own height, and for a device laid
    partly on top of others (``lies_on``, the scene's overlap) theirs below it too, so that its top face
    stands where it lies and a cup that comes down where it covers the device beneath seals on it first (the
    twin's boxes do not collide with each other, so a box laid on another would sink through it). The top
    is taken level: its tilt where it overhangs is left out."""
    by_id = {d.device_id: d for d in devices}
    out = {}
    for d in devices:
        height, seen, below = d.height_mm, {d.device_id}, d.lies_on
        while below is not None and below in by_id and below not in seen:
            seen.add(below)
            height += by_id[below].height_mm
            below = by_id[below].lies_on
        out[d.device_id] = float(height)
    return out


def build_plant(cfg: CellConfig, models: Any, opts: SimOptions, line_sink: Any) -> Any:
    """The plant twin behind ``models`` (the slave models, or the ports of those at the far end of a plant
    link), with the MuJoCo robot and the X-ray line stream."""
    from cell.sim.plant import SimPlant, devices_from_scene
    from cell.sim.robot.mjcf import DeviceBody
    from cell.sim.robot.twin import RobotTwin
    from cell.sim.xray.stream import make_stream

    scene = make_scene(opts)
    stream = make_stream(scene, cfg, opts.seed)
    lines = math.ceil(end_travel_mm(cfg, scene) / stream.pitch_mm)
    if lines * stream.n_pixels * 4 <= PRERENDER_LIMIT_BYTES:
        # the lines do not depend on the robot: compute them all before the belt starts (before MuJoCo, so
        # the forked workers copy little), and the running plant only copies them out
        seconds = stream.prerender(lines, workers=os.cpu_count() or 1)
        print(f"plant: {lines} X-ray lines rendered ahead in {seconds:.1f} s", flush=True)
    else:
        print(f"plant: {lines} X-ray lines are more than {PRERENDER_LIMIT_BYTES >> 20} MiB; rendered as the belt "
              "runs", flush=True)
    devices = devices_from_scene(scene)
    heights = stacked_heights_mm(devices)
    bodies = [DeviceBody(d.device_id, d.length_mm, d.width_mm, heights[d.device_id], d.mass_kg, d.start_x_mm,
                         d.y_mm, d.angle_rad, surface=d.surface) for d in devices]
    home = np.array([sc.to_rad(c) for sc, c in zip(PositionScaling.for_arms(cfg.robot.drive), home_counts(cfg)[:3],
                                                   strict=True)])
    robots = []
    for k in range(cfg.robot_count):  # one twin per robot; the first has the devices, the next get them from it
        robot = RobotTwin(cfg.for_robot(k), bodies, live_zone_x_mm=live_zone_x_mm(cfg, robot=k), arriving=k > 0)
        robot.step(0.5, home, 0.0)  # the arm settles where the drives stand before anything else moves
        robots.append(robot)
    plant = SimPlant(cfg, models, devices, robots, lines=stream, line_sink=line_sink, belt_speed_mm_s=0.0)
    return plant


def plant_commands(plant: Any, msg: dict[str, Any]) -> dict[str, Any] | None:
    """The plant's control commands (None: not one of them)."""
    cmd = msg.get("cmd")
    if cmd == "belt_speed":
        plant.set_belt_speed(float(msg["speed_mm_s"]))
        return {"ok": True}
    if cmd == "progress":
        return {"ok": True, **progress_of(plant)}
    if cmd == "report":
        write_plant_report(plant, msg["path"])
        return {"ok": True}
    return None


def progress_of(plant: Any) -> dict[str, Any]:
    """Belt travel, lines and device outcomes so far."""
    plant.finish()
    counts: dict[str, int] = {}
    for d in plant.devices.values():
        counts[d.outcome] = counts.get(d.outcome, 0) + 1
    return {"time_s": plant.time_s, "travel_mm": plant.travel_mm, "lines": plant.lines_made, "outcomes": counts}


def write_plant_report(plant: Any, path: str | Path) -> None:
    """The plant's truth (JSON) and its tracking log (``.npz`` beside it)."""
    path = Path(path)
    summary = plant.summary()
    summary["device_list"] = [{f.name: getattr(d, f.name) for f in fields(d) if f.name != "surface"}
                              for d in plant.devices.values()]  # the surface is the twin's grid, not truth
    path.write_text(json.dumps(summary, default=float))
    t = plant.tracking
    np.savez_compressed(path.with_suffix(".npz"), t_s=np.asarray(t.t_s), reference_mm=np.asarray(t.reference_mm),
                        actual_mm=np.asarray(t.actual_mm))


def plant_main(cfg: CellConfig, iface: str, control: str, lines: str, opts: SimOptions, cpu: int | None) -> int:
    """`cell plant sim`: serve the twin on ``iface`` (see the module docstring)."""
    from cell.io.links.linering import LineRingWriter
    from cell.sim.ethercat.emulator import Ticker, build_chain, serve

    chain = build_chain(cfg, home_counts(cfg), 0.0)
    ring = LineRingWriter.attach(lines)
    plant = build_plant(cfg, [s.model for s in chain.slaves], opts, ring.write)
    ticker = Ticker(chain, commands=lambda msg: plant_commands(plant, msg))

    def on_tick(dt_s: float, t_ns: int) -> None:
        # lockstep: the plant moves only on the controller's ticks; the bring-up before them must not wait
        # for the physics (SOEM reads the slaves' EEPROMs with short timeouts)
        if ticker.lockstep or not opts.lockstep:
            plant.step(dt_s, t_ns)

    ticker.on_tick = on_tick
    if not opts.lockstep:
        sys.setswitchinterval(0.0002)  # the frame loop gets the interpreter back quickly from the scanner
        plant.start_scanner_thread()
    print(f"plant: {len(chain.slaves)} slaves on {iface}, {len(plant.devices)} devices, lines to {lines}",
          flush=True)
    import gc

    gc.collect()
    gc.freeze()  # the scene and the model are long-lived: keep the collector's pauses short
    try:
        serve(chain, iface, control, cpu=cpu, log=sys.stdout, ticker=ticker, rt_priority=None if opts.lockstep else 40)
    finally:
        plant.stop_scanner_thread()
        ring.close()
    return 0


def link_slaves(cfg: CellConfig, models: Any, link: Any) -> Any:
    """The emulator's side of a plant link: a per-period hook that puts every robot's wires (its drives'
    positions, its valve) and the encoder's count on the link and takes the plant's answers (each robot's
    vacuum switch, the belt speed) back."""
    from cell.io.ethercat.fake.slave_models import DioSlave, DriveSlave, EncoderSlave

    drives = [m for m in models if isinstance(m, DriveSlave)]
    dios = [m for m in models if isinstance(m, DioSlave)]
    enc = next(m for m in models if isinstance(m, EncoderSlave))
    if link.robots != len(dios) or len(drives) != 3 * len(dios):
        raise ValueError(f"the plant link carries {link.robots} robot(s); the chain has {len(drives)} drives and "
                         f"{len(dios)} I/O terminal(s)")
    bits = [1 << dio.wiring.valve_bit for dio in dios]
    actual = [0] * len(drives)
    target = [0] * len(drives)
    valves = [False] * len(dios)

    def on_tick(_dt_s: float, t_ns: int) -> None:
        for k, d in enumerate(drives):
            actual[k] = d.drive.position_actual
            target[k] = d.drive.target
        for k, dio in enumerate(dios):
            valves[k] = bool(dio.outputs & bits[k])
        link.publish(t_ns, actual, target, valves, enc.position_counts)
        sealed, speed, _ = link.plant_inputs()
        for k, dio in enumerate(dios):
            dio.wiring.item_sealed = sealed[k]
        enc.speed_mm_s = speed

    return on_tick


def twin_main(cfg: CellConfig, link_name: str, lines: str, control: str, opts: SimOptions) -> int:
    """`cell plant twin`: the plant (robot, belt, X-ray) at the far end of a plant link, following the
    emulator's clock; commands on ``control`` (see :func:`plant_commands`)."""
    import select
    import socket

    from cell.io.links.linering import LineRingWriter
    from cell.sim.plantlink import LinkedSlaves, PlantLink

    link = PlantLink.attach(link_name)
    if link.robots != cfg.robot_count:
        print(f"plant twin: the link carries {link.robots} robot(s), the configuration names {cfg.robot_count}",
              file=sys.stderr, flush=True)
        link.close()
        return 2
    slaves = LinkedSlaves(link, cfg.ethercat.valve_output_bit)
    ring = LineRingWriter.attach(lines)
    plant = build_plant(cfg, slaves.views() if cfg.robot_count > 1 else slaves, opts, ring.write)
    Path(control).unlink(missing_ok=True)
    ctrl = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    ctrl.bind(control)
    ctrl.setblocking(False)
    running = [True]
    signal.signal(signal.SIGTERM, lambda *_: running.__setitem__(0, False))
    signal.signal(signal.SIGINT, lambda *_: running.__setitem__(0, False))
    sys.setswitchinterval(0.0002)
    plant.start_scanner_thread()
    # The plant is the hardware: it keeps time below the emulator (40) and the controller (50) and above the
    # vision worker, the one process that may fall behind (its line ring buffers seconds).
    from cell.cyclic.realtime import setup_realtime

    for warning in setup_realtime(priority=TWIN_RT_PRIORITY, cpus=None, lock_memory=False):
        print(f"plant twin: {warning}; it keeps time less well on a loaded host", flush=True)
    print(f"plant twin: {len(plant.devices)} devices, link {link_name}, lines to {lines}", flush=True)
    last_t: int | None = None
    try:
        while running[0]:
            wait_s = 0.0003  # nothing new yet: look again soon
            if last_t is not None:  # the emulator stamps its periods on this host's monotonic clock
                wait_s = max(0.0002, (last_t + TWIN_STEP_NS - time.monotonic_ns()) * 1e-9 + 0.0001)
            if last_t is None:
                seq, t_ns = slaves.refresh()
                if seq:
                    last_t = t_ns
            else:
                periods = slaves.missed()
                if periods and int(periods[-1][1]) - last_t >= TWIN_STEP_NS:
                    # Through every period missed (a late wake-up on a loaded host), every TWIN_STEP_NS of them:
                    # the arm follows the drives' own path, and a late step is a long one (the belt lost nothing).
                    for k, wires in enumerate(periods):
                        t = int(wires[1])
                        if t - last_t >= TWIN_STEP_NS or k == len(periods) - 1:
                            slaves.take(wires)
                            plant.step((t - last_t) * 1e-9, t)
                            last_t = t
                    slaves.push()
                    # sleep until about the next step (every wake-up of this loop is CPU the vision worker
                    # needs on a 2-core host)
                    wait_s = max(0.0002, (last_t + TWIN_STEP_NS - time.monotonic_ns()) * 1e-9 + 0.0001)
            ready, _, _ = select.select([ctrl], [], [], wait_s)
            if ready:
                _serve_plant_commands(plant, ctrl, running)
    finally:
        plant.stop_scanner_thread()
        ctrl.close()
        Path(control).unlink(missing_ok=True)
        ring.close()
        link.close()
    return 0


def _serve_plant_commands(plant: Any, ctrl: Any, running: list[bool]) -> None:
    while True:
        try:
            data, addr = ctrl.recvfrom(65536)
        except BlockingIOError:
            return
        try:
            msg = json.loads(data)
            if msg.get("cmd") == "quit":
                running[0] = False
                reply: dict[str, Any] | None = {"ok": True}
            else:
                reply = plant_commands(plant, msg) or {"ok": False, "error": f"unknown command {msg.get('cmd')!r}"}
        except (ValueError, KeyError, TypeError) as exc:
            reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
        if addr:
            ctrl.sendto(json.dumps(reply).encode(), addr)


def end_travel_mm(cfg: CellConfig, scene: Any) -> float:
    """Belt travel after which the last device has passed the last robot's reach (and the run can end)."""
    last = max(d.box_mm[2] for d in scene.devices) if scene.devices else 0.0
    return float(last + cfg.placements()[-1].x_mm + 900.0)

"""The plant twin of `cell run --sim`: belt, devices, X-ray line scanner, robot and suction, one step per cycle.

:class:`SimPlant` stands behind the slave models (the same objects the EtherCAT emulator serves and the fake
bus maps), on their :class:`~cell.io.ethercat.fake.ports.PlantPorts`, and after every cycle of the slaves it

- moves the belt by the encoder's travel (one integrator: the robot twin's belt surface moves exactly what the
  encoder counted in the step, however long the step was),
- lets the X-ray twin complete the lines that travel triggers and hands them to ``line_sink`` (the line
  ring the vision worker reads),
- takes the drives' actual positions as the robot twin's joint targets and steps the robot,
- opens or closes the suction as the valve output says and reports on the vacuum switch whether the cup
  holds an item,
- keeps the truth: where every device is, which were gripped and where, the robot's tracking against the
  controller's setpoints (the drives' target positions).

The robot is a :class:`RobotModel` — the MuJoCo twin (:mod:`cell.sim.robot`). On a line of several robots
(``[line]``) each robot has its ports (its drives and I/O terminal), its twin and its bin; a device is in one
twin at a time, handed from a robot's twin to the next one's when it rides out of the first one's zone
(:meth:`~cell.sim.robot.twin.RobotTwin.departures`). The plant never reads the clock: ``now_ns`` is passed in.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from cell.config import CellConfig
from cell.io.ethercat.cia402 import PositionScaling
from cell.io.ethercat.fake.ports import PlantPorts, SlavePorts
from cell.io.ethercat.fake.slave_models import SlaveModel
from cell.io.links.lines import Line
from cell.motion.kinematics import DeltaGeometry, PointKinematics


class RobotModel(Protocol):
    """What the plant needs of the robot twin (belt frame, mm)."""

    def step(self, dt_s: float, joint_targets_rad: NDArray[np.float64], belt_speed_mm_s: float) -> None:
        """Advance ``dt_s`` with the arm following the joint targets and the belt at its speed."""
        ...

    @property
    def joint_angles_rad(self) -> NDArray[np.float64]:
        """The arm joints now."""
        ...

    def cup_position_belt_mm(self) -> tuple[float, float, float]:
        """The suction point now."""
        ...

    def set_valve(self, on: bool) -> None:
        """Open (grip whatever the cup touches) or close (release) the suction."""
        ...

    @property
    def held_device(self) -> int | None:
        """The device the cup holds, if any."""
        ...

    @property
    def vacuum_ok(self) -> bool:
        """What the vacuum switch reads: an item is held."""
        ...

    def device_pose_belt(self, device_id: int) -> tuple[float, float, float, float]:
        """x, y, z (mm) and yaw (rad) of a device."""
        ...

    def in_bin(self, device_id: int) -> bool:
        """Whether a device lies in the bin."""
        ...


@dataclass
class DeviceTruth:
    """A device on the twin's belt and what happened to it."""

    device_id: int
    kind: str
    has_battery: bool
    length_mm: float
    width_mm: float
    height_mm: float
    mass_kg: float
    start_x_mm: float  # belt-frame x at belt travel 0 (upstream: negative)
    y_mm: float
    angle_rad: float  # belt frame
    scene_s_mm: float = 0.0  # the X-ray scene's coordinate of its centre
    lies_on: int | None = None  # the device it was laid partly on top of (the scene's overlap), or None
    surface: Any = field(default=None, repr=False)  # where in its box it has parts (robot twin's Surface)
    scanned: bool = False
    gripped_at_s: float | None = None
    grip_error_mm: float | None = None
    grip_offset_mm: tuple[float, float] | None = None  # the cup less the device at the grip: along, across the belt
    grip_aim_mm: tuple[float, float] | None = None  # the setpoint (FK of the drives' targets) less the device
    grip_drive_mm: tuple[float, float] | None = None  # the drives' actual positions (FK) less the device
    grip_slip_mm: tuple[float, float] | None = None  # the device less where the belt's travel put it
    outcome: str = "upstream"  # upstream, on belt, held, in bin, dropped, passed
    robot: int | None = None  # which robot gripped it last (0: the upstream one)


@dataclass
class TrackingLog:
    """The robot against the controller's setpoints, decimated for plots."""

    every: int = 5
    t_s: list[float] = field(default_factory=list)
    reference_mm: list[tuple[float, float, float]] = field(default_factory=list)
    actual_mm: list[tuple[float, float, float]] = field(default_factory=list)
    error_sq_sum: float = 0.0
    error_n: int = 0
    error_max_mm: float = 0.0


class _Arm:
    """One robot of the plant: its ports, its twin, the joint targets it was given and what it holds."""

    def __init__(self, index: int, ports: PlantPorts, robot: RobotModel) -> None:
        self.index = index
        self.ports = ports
        self.robot = robot
        self.targets = np.zeros(3)
        self.held: int | None = None


class SimPlant:
    """The plant of the module docstring. ``robot`` is the robot twin, or on a line every robot's (upstream
    first; ``slaves`` then the slave models, each robot's ports taken from them); ``ports``, ``robot`` and the
    tracking log are the first robot's."""

    def __init__(self, cfg: CellConfig, slaves: Sequence[SlaveModel] | Sequence[PlantPorts] | PlantPorts,
                 devices: Sequence[DeviceTruth], robot: RobotModel | Sequence[RobotModel], *, lines: Any = None,
                 line_sink: Callable[[Line], None] | None = None, belt_speed_mm_s: float | None = None) -> None:
        """``slaves``: the slave models (the emulator's or the fake bus's), or the ports of slaves elsewhere
        (:class:`cell.sim.plantlink.LinkedSlaves`: one robot's, or every robot's in robot order)."""
        self.cfg = cfg
        robots = list(robot) if isinstance(robot, Sequence) else [robot]
        if len(robots) != cfg.robot_count:
            raise ValueError(f"{len(robots)} robot twin(s) for {cfg.robot_count} configured robot(s)")
        ports: list[PlantPorts]
        if isinstance(slaves, Sequence) and all(isinstance(m, SlaveModel) for m in slaves):
            models = [m for m in slaves if isinstance(m, SlaveModel)]
            ports = [SlavePorts(models, k) for k in range(len(robots))]
        elif isinstance(slaves, Sequence):
            ports = [p for p in slaves if not isinstance(p, SlaveModel)]
        else:
            ports = [slaves]
        if len(ports) != len(robots):
            raise ValueError(f"ports for {len(ports)} robot(s), {len(robots)} robot twin(s)")
        self.arms = [_Arm(k, p, r) for k, (p, r) in enumerate(zip(ports, robots, strict=True))]
        self.ports: PlantPorts = ports[0]
        self.scalings = PositionScaling.for_arms(cfg.robot.drive)
        self.kin = PointKinematics(DeltaGeometry.from_config(cfg.robot.geometry))
        self.robot = robots[0]
        self.devices = {dev.device_id: dev for dev in devices}
        self._owner = dict.fromkeys(self.devices, 0)  # which robot's twin holds each device
        self.stream = lines
        self.line_sink = line_sink
        self.belt_speed_mm_s = cfg.belt.speed_mm_s if belt_speed_mm_s is None else belt_speed_mm_s
        self.ports.set_belt_speed(self.belt_speed_mm_s)
        self.time_s = 0.0
        self.travel_mm = 0.0
        self.lines_made = 0
        self.steps = 0
        self.longest_step_s = 0.0
        self.tracking = TrackingLog()
        self._now_ns = 0
        self._scanner: Any = None
        self._scanning = False

    def set_belt_speed(self, speed_mm_s: float) -> None:
        """Run the belt at ``speed_mm_s`` from now on (the encoder follows). The devices on it take the new
        speed at once: the X-ray twin renders them where the belt's travel puts them, so they must not slip."""
        self.belt_speed_mm_s = float(speed_mm_s)
        self.ports.set_belt_speed(self.belt_speed_mm_s)
        for arm in self.arms:
            carry = getattr(arm.robot, "carry_at_belt_speed", None)
            if carry is not None:
                carry(self.belt_speed_mm_s)

    def joint_targets_rad(self, robot: int = 0) -> NDArray[np.float64]:
        """Where a robot's drives' motors are now (its arm's joint targets)."""
        ports = self.arms[robot].ports
        return np.array([sc.to_rad(ports.actual_counts(k)) for k, sc in enumerate(self.scalings)])

    def setpoints_rad(self, robot: int = 0) -> NDArray[np.float64]:
        """What the controller commands a robot now (its drives' target positions)."""
        ports = self.arms[robot].ports
        return np.array([sc.to_rad(ports.target_counts(k)) for k, sc in enumerate(self.scalings)])

    def step(self, dt_s: float, now_ns: int) -> None:
        """One cycle of the plant, after the slaves ran."""
        self.steps += 1
        self.time_s += dt_s
        self.longest_step_s = max(self.longest_step_s, dt_s)
        travel_now = float(self.ports.belt_counts) / self.cfg.belt.encoder_counts_per_mm
        travel = travel_now - self.travel_mm  # the belt's travel is the encoder's (one integrator)
        self.travel_mm = travel_now
        self._now_ns = now_ns
        if self.stream is not None and self._scanner is None:
            self.stream.advance(travel, now_ns)
            self._emit_lines()
        # One belt: the robot twin's belt surface moves exactly the encoder's travel of this step, whatever
        # the step's length (a late step of a loaded host included), so the devices it carries stay where
        # the encoder, the X-ray lines, the jobs and the controller's tracking put them.
        speed = travel / dt_s if dt_s > 0.0 else self.belt_speed_mm_s
        for arm in self.arms:
            arm.targets[:] = self.joint_targets_rad(arm.index)
            robot = arm.robot
            robot.step(dt_s, arm.targets, speed)
            robot.set_valve(arm.ports.valve_on)
            held = robot.held_device
            arm.ports.set_item_sealed(robot.vacuum_ok)
            if held is not None and held != arm.held:
                self._on_grip(arm, held)
            arm.held = held
        for up, down in zip(self.arms, self.arms[1:], strict=False):
            for device_id, x, y, yaw in up.robot.departures():  # type: ignore[attr-defined]
                down.robot.arrive(device_id, x, y, yaw)  # type: ignore[attr-defined]
                self._owner[device_id] = down.index
        if self.steps % self.tracking.every == 0:
            self._track()
        if self.steps % 50 == 0:
            self._update_outcomes()

    def _emit_lines(self) -> None:
        assert self.stream is not None
        while (line := self.stream.read()) is not None:
            self.lines_made += 1
            if self.line_sink is not None:
                self.line_sink(line)

    def start_scanner_thread(self, poll_s: float = 0.0005) -> None:
        """Run the X-ray line scanner in a thread of its own (real time: a block of lines takes milliseconds
        to render, which the slaves' replies must not wait for). It follows the belt travel the steps leave."""
        import threading
        import time

        if self.stream is None or self._scanner is not None:
            return
        if getattr(self.stream, "lines_ahead", 0) > 0:
            return  # rendered ahead: handing a line out is a copy, done in the step itself
        stream = self.stream

        def scan() -> None:
            while self._scanning:
                travel, t_ns = self.travel_mm, self._now_ns
                delta = travel - stream.travel_mm
                if delta > 0.0:
                    stream.advance(delta, t_ns)
                    self._emit_lines()
                time.sleep(poll_s)

        self._scanning = True
        self._scanner = threading.Thread(target=scan, name="xray-scanner", daemon=True)
        self._scanner.start()

    def stop_scanner_thread(self) -> None:
        """Stop the scanner thread (if it runs)."""
        self._scanning = False
        if self._scanner is not None:
            self._scanner.join(2.0)

    def _on_grip(self, arm: _Arm, device_id: int) -> None:
        dev = self.devices.get(device_id)
        if dev is None:
            return
        cup = arm.robot.cup_position_belt_mm()
        x, y, _z, _yaw = arm.robot.device_pose_belt(device_id)
        dev.gripped_at_s = self.time_s
        dev.grip_error_mm = float(math.hypot(cup[0] - x, cup[1] - y))
        dev.grip_offset_mm = (float(cup[0] - x), float(cup[1] - y))
        dev.grip_slip_mm = (float(x - (dev.start_x_mm + self.travel_mm)), float(y - dev.y_mm))
        # Where the error comes from: the controller's aim, the drives' lag behind it, the arm's behind them.
        lay = self.cfg.for_robot(arm.index).layout
        for name, rad in (("grip_aim_mm", self.setpoints_rad(arm.index)),
                          ("grip_drive_mm", self.joint_targets_rad(arm.index))):
            p = self.kin.forward(*rad)
            if p is not None:
                setattr(dev, name, (float(p[0] + lay.robot_x_mm - x), float(p[1] + lay.robot_y_mm - y)))
        dev.robot = arm.index

    def _track(self) -> None:
        """Every robot's tracking error into the statistics; the first robot's samples into the log."""
        t = self.tracking
        for arm in self.arms:
            ref = self.kin.forward(*self.setpoints_rad(arm.index))
            act = self.kin.forward(*arm.robot.joint_angles_rad)
            if ref is None or act is None:
                continue
            err = float(np.linalg.norm(np.asarray(ref) - np.asarray(act)))
            t.error_sq_sum += err * err
            t.error_n += 1
            t.error_max_mm = max(t.error_max_mm, err)
            if arm.index == 0:
                t.t_s.append(self.time_s)
                t.reference_mm.append((float(ref[0]), float(ref[1]), float(ref[2])))
                t.actual_mm.append((float(act[0]), float(act[1]), float(act[2])))

    def _update_outcomes(self) -> None:
        end = self.cfg.belt.length_mm
        for dev in self.devices.values():
            if dev.outcome in ("in bin", "passed"):
                continue
            robot = self.arms[self._owner[dev.device_id]].robot
            x, _y, z, _ = robot.device_pose_belt(dev.device_id)
            if not dev.scanned and x + dev.length_mm / 2 >= 0.0:
                dev.scanned = True
            if dev.device_id == robot.held_device:
                dev.outcome = "held"
            elif robot.in_bin(dev.device_id):
                dev.outcome = "in bin"
            elif x - dev.length_mm / 2 > end:
                dev.outcome = "passed"
            elif z < -50.0 or (dev.gripped_at_s is not None and abs(z) > dev.height_mm + 20.0):
                dev.outcome = "dropped"
            elif x + dev.length_mm / 2 >= 0.0:
                dev.outcome = "on belt"

    def finish(self) -> None:
        """Bring the outcomes up to date (call at the end of a run)."""
        self._update_outcomes()

    def slip_mm(self) -> float | None:
        """Encoder travel minus the robot twins' belt travel, the largest over the robots (0 when the one belt
        holds; None if the robot model does not count its belt)."""
        slips = []
        for arm in self.arms:
            belt = getattr(arm.robot, "belt_travel_mm", None)
            if belt is None:
                return None
            slips.append(float(self.travel_mm - belt))
        return max(slips, key=abs)

    def tracking_rms_mm(self) -> float:
        """RMS distance between the robot's FK and the controller's setpoint FK over the run."""
        t = self.tracking
        return math.sqrt(t.error_sq_sum / t.error_n) if t.error_n else 0.0

    def summary(self) -> dict[str, Any]:
        """The truth for the run report. The grip error is the battery devices' (cup to device centre at the
        grip): a battery-free device gripped is counted as a false pick, and where its cup met it says
        nothing of the pick's accuracy (a cable is gripped on its plug, a blade's length from its centre)."""
        self.finish()
        devs = list(self.devices.values())
        seen = [d for d in devs if d.scanned]
        bat = [d for d in seen if d.has_battery]
        grips = [d.grip_error_mm for d in devs if d.has_battery and d.grip_error_mm is not None]
        return {
            "devices": len(seen),
            "battery_devices": len(bat),
            "removed": sum(1 for d in bat if d.outcome == "in bin"),
            "false_picks": sum(1 for d in seen if not d.has_battery and d.gripped_at_s is not None),
            "battery_free_in_bin": sum(1 for d in seen if not d.has_battery and d.outcome == "in bin"),
            "outcomes": {o: sum(1 for d in seen if d.outcome == o) for o in sorted({d.outcome for d in seen})},
            "not_removed": [d.device_id for d in bat if d.outcome != "in bin"],
            "grip_error_rms_mm": math.sqrt(float(np.mean(np.square(grips)))) if grips else None,
            "grip_error_max_mm": max(grips) if grips else None,
            "tracking_error_rms_mm": self.tracking_rms_mm(),
            "tracking_error_max_mm": self.tracking.error_max_mm,
            "belt_travel_mm": self.travel_mm,
            "belt_slip_mm": self.slip_mm(),
            "robot_counters": dict(vars(self.robot.counters)) if hasattr(self.robot, "counters") else {},
            "robot_pool_full_bodies": list(getattr(self.robot, "pool_full_bodies", [])),
            **({"removed_by_robot": [sum(1 for d in bat if d.outcome == "in bin" and d.robot == arm.index)
                                     for arm in self.arms],
                "robots_counters": [dict(vars(arm.robot.counters)) if hasattr(arm.robot, "counters") else {}
                                    for arm in self.arms]} if len(self.arms) > 1 else {}),
            "longest_step_ms": self.longest_step_s * 1e3,
            "lines": self.lines_made,
            "time_s": self.time_s,
        }


def devices_from_scene(scene: Any, device_height: Callable[[Any], float] | None = None) -> list[DeviceTruth]:
    """The X-ray scene's devices as plant devices: footprint (the device frame's box), height and mass from
    its parts, placed where the scene puts them (belt x = travel − s; yaw mirrored, as x runs against s), and
    which device each lies partly on top of."""
    out = []
    for placed in scene.devices:
        dev = placed.device
        pts = dev.boundary_mm()
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        length, width = float(hi[0] - lo[0]), float(hi[1] - lo[1])
        height = float(max(p.thickness_mm for p in dev.parts))
        mass = device_mass_kg(dev, lo, hi)
        s, y = placed.centre_mm
        out.append(DeviceTruth(placed.device_id, dev.kind, dev.contains_battery, length, width,
                               max(height, 2.0), mass, -float(s), float(y), -float(placed.angle_rad),
                               scene_s_mm=float(s), lies_on=placed.lies_on, surface=device_surface(dev, lo, hi)))
    return out


def device_surface(device: Any, lo: NDArray[np.float64], hi: NDArray[np.float64], grid_mm: float = 2.0) -> Any:
    """Where a generated device has parts, as the robot twin's :class:`~cell.sim.robot.mjcf.Surface` of its
    box (``lo``/``hi``: the device frame's box corners, centred on the device's origin as the twin's box
    is). The twin's box x runs against the device frame's x (the belt frame's x runs against the scene's
    s), so the grid is mirrored along x."""
    from cell.sim.robot.mjcf import Surface

    xs = np.arange(lo[0] + grid_mm / 2, hi[0], grid_mm)
    ys = np.arange(lo[1] + grid_mm / 2, hi[1], grid_mm)
    if not xs.size or not ys.size:
        return None  # smaller than a cell: the whole box
    on_part = device.inside(xs[:, None], ys[None, :])[::-1]  # box x = −device x
    return Surface(np.ascontiguousarray(on_part), (-float(xs[-1]), float(ys[0])), grid_mm)


def device_mass_kg(device: Any, lo: NDArray[np.float64], hi: NDArray[np.float64], grid_mm: float = 1.0) -> float:
    """Mass of a generated device from its parts' path lengths and densities on a ``grid_mm`` grid."""
    from cell.sim.xray.materials import LIBRARY

    xs = np.arange(lo[0] + grid_mm / 2, hi[0], grid_mm)
    ys = np.arange(lo[1] + grid_mm / 2, hi[1], grid_mm)
    gx, gy = np.meshgrid(xs, ys)
    total = 0.0
    for material, path in device.path_mm(gx, gy).items():
        rho = LIBRARY[material].density_g_cm3 if material in LIBRARY else 1.0
        total += float(path.sum()) * grid_mm * grid_mm * 1e-3 * rho  # mm³ → cm³ → g
    return max(total * 1e-3, 0.005)

"""A kinematic plant for lockstep runs: belt with devices, a scan line that makes jobs, a suction cup.

It is stepped by the fake bus after each exchange (one cycle period at a time) and meets the slave models
on their ports (:class:`~cell.io.ethercat.fake.ports.SlavePorts`): it reads where the arm is (forward
kinematics of the drives' positions) and whether the valve is open, and writes back what the I/O terminal
and the encoder interface report: the belt's encoder counts, and whether an
item seals the cup. A device crossing the scan line yields a job with the encoder count of that moment
(an ideal vision worker, for the controller's tests); the plant keeps the truth of every device.

On a line of several robots (``[line]``) every robot has its cup, its ports (its drives and I/O terminal)
and its bin; a device one robot dropped into its bin is gone for the others.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from cell.config.schema import CellConfig
from cell.io.ethercat.cia402 import PositionScaling
from cell.io.ethercat.fake.fake_bus import FakeBus
from cell.io.ethercat.fake.ports import SlavePorts
from cell.io.links.jobs import FakeJobQueue, Job
from cell.motion.kinematics import DeltaGeometry, PointKinematics


class Where(enum.Enum):
    """Where a device is."""

    UPSTREAM = "upstream"  # not yet at the scan line
    ON_BELT = "on belt"
    HELD = "held"
    IN_BIN = "in bin"
    DROPPED = "dropped"  # released away from the bin
    PASSED = "passed"  # left the belt's end


@dataclass
class Device:
    """A flat device on the belt (belt frame, mm)."""

    device_id: int
    x_mm: float
    y_mm: float
    length_mm: float = 140.0
    width_mm: float = 70.0
    height_mm: float = 8.0
    angle_rad: float = 0.0
    has_battery: bool = True
    sealable: bool = True  # False: a surface the cup cannot seal on (vents, a textured back)
    where: Where = Where.UPSTREAM
    scanned: bool = False
    grip_offset_mm: tuple[float, float] | None = None  # cup centre minus device centre when it was gripped
    robot: int | None = None  # which robot gripped it (0: the upstream one)

    def contains(self, x: float, y: float, margin_mm: float = 0.0) -> bool:
        """True if (x, y) lies on the device's footprint (shrunk by ``margin_mm``)."""
        c, s = math.cos(self.angle_rad), math.sin(self.angle_rad)
        dx, dy = x - self.x_mm, y - self.y_mm
        u, v = c * dx + s * dy, -s * dx + c * dy
        return abs(u) <= self.length_mm / 2 - margin_mm and abs(v) <= self.width_mm / 2 - margin_mm


class _Arm:
    """One robot of the plant: its view of the configuration, its ports, its cup and what it holds."""

    def __init__(self, cfg: CellConfig, bus: FakeBus, robot: int) -> None:
        self.cfg = cfg.for_robot(robot)
        self.robot = robot
        self.ports = SlavePorts(bus.models, robot)
        self.kin = PointKinematics(DeltaGeometry.from_config(cfg.robot.geometry))
        self.scalings = PositionScaling.for_arms(cfg.robot.drive)
        self.held: Device | None = None
        self.cup_mm = np.zeros(3)

    def update_cup(self) -> None:
        """The cup from the drives' actual positions (forward kinematics)."""
        ports, sc = self.ports, self.scalings
        p = self.kin.forward(sc[0].to_rad(ports.actual_counts(0)), sc[1].to_rad(ports.actual_counts(1)),
                             sc[2].to_rad(ports.actual_counts(2)))
        if p is not None:
            self.cup_mm[:] = p

    def cup_in_belt_frame(self) -> tuple[float, float, float]:
        """The cup's centre (platform centre) in the belt frame: x, y, height above the belt."""
        lay = self.cfg.layout
        return (float(self.cup_mm[0] + lay.robot_x_mm), float(self.cup_mm[1] + lay.robot_y_mm),
                float(self.cup_mm[2] - lay.belt_z_robot_mm))


@dataclass
class LockstepPlant:
    """Belt, devices, scan line and every robot's suction, stepped with the fake bus (see the module
    docstring). ``ports``, ``held``, ``cup_mm`` and :meth:`cup_in_belt_frame` are the first robot's."""

    cfg: CellConfig
    bus: FakeBus
    jobs: FakeJobQueue
    devices: list[Device] = field(default_factory=list)
    belt_speed_mm_s: float = 350.0
    cup_compliance_mm: float = 8.0  # the cup seals from touching the top to this far pressed into it
    seal_margin_mm: float = 10.0  # the cup's rim must be this far inside the device's footprint
    time_s: float = 0.0
    next_job_id: int = 1

    def __post_init__(self) -> None:
        self.arms = [_Arm(self.cfg, self.bus, k) for k in range(self.cfg.robot_count)]
        self.ports = self.arms[0].ports
        self.ports.set_belt_speed(self.belt_speed_mm_s)
        self.bus.after_step.append(self.step)

    @property
    def held(self) -> Device | None:
        """What the first robot's cup holds."""
        return self.arms[0].held

    @property
    def cup_mm(self) -> np.ndarray:
        """The first robot's cup, its robot frame."""
        return self.arms[0].cup_mm

    def set_belt_speed(self, speed_mm_s: float) -> None:
        """Change the belt's speed (the encoder follows)."""
        self.belt_speed_mm_s = speed_mm_s
        self.ports.set_belt_speed(speed_mm_s)

    @property
    def encoder_count(self) -> int:
        """What the encoder interface counts now."""
        return self.ports.encoder_counter

    def cup_in_belt_frame(self) -> tuple[float, float, float]:
        """The first robot's cup centre in the belt frame: x, y, height above the belt."""
        return self.arms[0].cup_in_belt_frame()

    def step(self, dt_s: float) -> None:
        """One cycle of the plant, after the slaves ran."""
        self.time_s += dt_s
        for arm in self.arms:
            arm.update_cup()
        travel = self.belt_speed_mm_s * dt_s
        belt_end = self.cfg.belt.length_mm
        for dev in self.devices:
            if dev.where in (Where.UPSTREAM, Where.ON_BELT):
                dev.x_mm += travel
                if dev.where is Where.UPSTREAM and dev.x_mm >= 0.0:
                    dev.where = Where.ON_BELT
                if not dev.scanned and dev.x_mm >= 0.0:
                    dev.scanned = True
                    if dev.has_battery:
                        self._make_job(dev)
                if dev.x_mm - dev.length_mm / 2 > belt_end:
                    dev.where = Where.PASSED
        for arm in self.arms:
            self._suction(arm)

    def _make_job(self, dev: Device) -> None:
        # The device's centre is on the scan line now: x = dev.x_mm (≈ 0) at this encoder count.
        job = Job(self.next_job_id, dev.device_id, (dev.x_mm, dev.y_mm), (dev.length_mm, dev.width_mm),
                  dev.angle_rad, self.ports.encoder_counter, int(self.time_s * 1e9), 0)
        self.next_job_id += 1
        self.jobs.push(job)

    def _suction(self, arm: _Arm) -> None:
        ports = arm.ports
        valve = ports.valve_on
        cx, cy, cz = arm.cup_in_belt_frame()
        if arm.held is not None:
            dev = arm.held
            if valve:
                ox, oy = dev.grip_offset_mm or (0.0, 0.0)
                dev.x_mm, dev.y_mm = cx - ox, cy - oy
                ports.set_item_sealed(True)
                return
            arm.held = None
            ports.set_item_sealed(False)
            drop = np.asarray(arm.cfg.layout.bin_robot_mm)
            near_bin = math.hypot(arm.cup_mm[0] - drop[0], arm.cup_mm[1] - drop[1]) < 60.0
            dev.where = Where.IN_BIN if near_bin else Where.DROPPED
            return
        sealed = None
        if valve:
            for dev in self.devices:
                if dev.where is not Where.ON_BELT:
                    continue
                top = dev.height_mm
                if (dev.sealable and top - self.cup_compliance_mm <= cz <= top + 0.5
                        and dev.contains(cx, cy, self.seal_margin_mm)):
                    sealed = dev
                    break
        ports.set_item_sealed(sealed is not None)
        if sealed is not None and ports.vacuum_delay_elapsed:
            sealed.where = Where.HELD
            sealed.grip_offset_mm = (cx - sealed.x_mm, cy - sealed.y_mm)
            sealed.robot = arm.robot
            arm.held = sealed

    def truth(self) -> dict[str, int]:
        """How many devices are where."""
        out: dict[str, int] = {}
        for d in self.devices:
            out[d.where.value] = out.get(d.where.value, 0) + 1
        return out

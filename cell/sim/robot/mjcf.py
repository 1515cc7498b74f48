"""MJCF of the cell's robot twin, generated from the configuration (issue #8, docs/decisions/0011).

The world frame is the belt frame B in metres: x along travel from the X-ray scan line, y across the
belt from detector pixel 0, z up from the belt surface. The model holds

* the delta robot: a static base at the layout's robot origin, three upper arms on actuated hinges
  (``theta0..2``, position servos ``drive0..2``), two forearm rods per arm on ball joints at the elbows
  (the parallelogram), closed to the travelling platform by ``connect`` equalities at the wrists, and the
  suction cup's suction point (site ``cup``) at the platform centre the kinematics of ``cell.motion``
  refers to; masses and inertias are the paper's Table II (:class:`cell.config.schema.MassConfig`);
* the conveyor belt: a box on a slide joint whose velocity the twin imposes and whose position it holds
  (a kinematic conveyor surface that friction sees moving, see :mod:`cell.sim.robot.twin`);
* the devices as free boxes, each with an inactive ``weld`` to the platform that the valve switches on;
* the bin: an open box beside the belt, its rim at belt height, below the layout's drop point.

Robot geoms are visual only (they collide with nothing); devices collide with the belt, the bin and the
floor, not with each other: a device is a box around its outline, and two devices whose outlines touch on
the belt (the X-ray scene lays them so) have boxes that overlap where the real devices do not, which
MuJoCo would answer by pushing them apart.
"""

from __future__ import annotations

import math
import random
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from cell.config.limits import derive_joint_limits
from cell.config.schema import CellConfig
from cell.motion.kinematics import DeltaGeometry, forward_kinematics

Mat = NDArray[np.float64]
MM = 1e-3  # metres per millimetre

# Names the twin looks up in the compiled model.
BASE = "base"
PLATFORM = "platform"
PLATFORM_JOINT = "platform_free"
CUP_SITE = "cup"
BELT = "belt"
BELT_JOINT = "belt_slide"
BIN = "bin"


def arm_body(i: int) -> str:
    """Name of arm i's upper-arm body."""
    return f"arm{i}"


def arm_joint(i: int) -> str:
    """Name of arm i's actuated hinge."""
    return f"theta{i}"


def drive_actuator(i: int) -> str:
    """Name of arm i's position servo."""
    return f"drive{i}"


def rod_body(i: int, side: str) -> str:
    """Name of one forearm rod of arm i (side 'a' or 'b' of the parallelogram)."""
    return f"rod{i}{side}"


def device_body(device_id: int) -> str:
    """Name of a device's body."""
    return f"device{device_id}"


def grip_weld(device_id: int) -> str:
    """Name of the weld between the platform and a device."""
    return f"grip{device_id}"


SIDES = ("a", "b")

# Contact bits: devices collide with what can carry them (belt, bin, floor), not with each other (their boxes
# overlap where touching outlines do not); belt, bin and floor not with each other.
_DEVICE_TYPE, _ENV_TYPE, _BELT_TYPE = 1, 2, 4


@dataclass(frozen=True, eq=False)
class Surface:
    """Where a device has something under the cup, in its box's frame (x along its length, mm from the box's
    centre): a grid of ``pitch_mm`` cells, the first cell's centre at ``first_mm``; True where a part of the
    device lies under the cell's centre. A cable or an L-shaped device fills little of its box: the cup
    seals only where it comes down on a part."""

    on_part: NDArray[np.bool_]  # (cells along x, cells along y)
    first_mm: tuple[float, float]
    pitch_mm: float

    def covers(self, x_mm: float, y_mm: float) -> bool:
        """Whether a part lies under the box-frame point (x, y), to the grid's cell; False off the grid."""
        i = round((x_mm - self.first_mm[0]) / self.pitch_mm)
        j = round((y_mm - self.first_mm[1]) / self.pitch_mm)
        return bool(0 <= i < self.on_part.shape[0] and 0 <= j < self.on_part.shape[1] and self.on_part[i, j])


@dataclass(frozen=True)
class DeviceBody:
    """A flat device as a box in the belt frame: footprint length (along its own x) × width × height, mm.

    ``x_mm``/``y_mm`` place its centre, ``angle_rad`` turns it about z; it rests on the belt surface.
    ``sealable`` False: a top face the cup cannot seal on (vents, a textured back). ``surface``: where in
    the box the device really is (:class:`Surface`); None, the whole box.
    """

    device_id: int
    length_mm: float
    width_mm: float
    height_mm: float
    mass_kg: float
    x_mm: float
    y_mm: float
    angle_rad: float = 0.0
    sealable: bool = True
    surface: Surface | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class TwinParams:
    """Choices of the twin that the cell's configuration does not hold (docs/decisions/0011-robot-twin.md)."""

    timestep_s: float = 0.001  # MuJoCo step; the twin sub-steps each controller period with it
    servo_bandwidth_hz: float = 40.0  # position loop's natural frequency on the joint's nominal inertia
    servo_damping_ratio: float = 1.0
    parallelogram_width_mm: float = 60.0  # distance between the two rods of a forearm
    constraint_timeconst_s: float = 0.002  # solref of the loop closures and the grip (≥ 2 timesteps)
    belt_thickness_mm: float = 20.0
    belt_upstream_mm: float = 1000.0  # the belt surface extends this far upstream of the scan line
    belt_mass_kg: float = 1000.0  # heavy, so resting devices do not slow it within one step
    belt_friction: float = 0.8  # rubber belt against housings
    floor_below_belt_mm: float = 800.0
    bin_depth_mm: float = 400.0
    bin_along_mm: float = 500.0  # inner size along the belt
    bin_across_mm: float = 360.0  # inner size across, from the belt-side wall outward
    bin_wall_mm: float = 20.0
    bin_floor_mm: float = 50.0  # thick, so a device that falls in fast cannot tunnel through it
    contact_timeconst_s: float = 0.004  # solref of the devices' contacts (stiff: little sinking on impact)
    bin_gap_mm: float = 10.0  # between the belt's edge and the bin's belt-side wall
    cup_radius_mm: float = 20.0


def _f(v: float) -> str:
    return f"{v:.9g}"


def _vec(v: Sequence[float] | Mat) -> str:
    return " ".join(_f(float(x)) for x in v)


def _quat(m: Mat) -> str:
    """Quaternion (w, x, y, z) of a rotation matrix, as MJCF text."""
    q = np.empty(4)
    t = float(np.trace(m))
    if t > 0.0:
        s = math.sqrt(t + 1.0) * 2.0
        q[:] = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k]) * 2.0
        q[0] = (m[k, j] - m[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (m[j, i] + m[i, j]) / s
        q[1 + k] = (m[k, i] + m[i, k]) / s
    return _vec(q / np.linalg.norm(q))


def _rz(a: float) -> Mat:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# The paper's Table II gives the base's and the platform's principal inertias with the near-zero axis second
# (a vertical shaft in its frame): that axis is put along the world's z.
_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def _sub(parent: ET.Element, tag: str, **attrs: str) -> ET.Element:
    return ET.SubElement(parent, tag, {k.rstrip("_"): v for k, v in attrs.items()})


def _inertial(body: ET.Element, mass_kg: float, inertia: Sequence[float], pos: Sequence[float] = (0, 0, 0),
              rot: Mat | None = None) -> None:
    attrs = {"pos": _vec(pos), "mass": _f(mass_kg), "diaginertia": _vec(inertia)}
    if rot is not None:
        attrs["quat"] = _quat(rot)
    _sub(body, "inertial", **attrs)


def _body(parent: ET.Element, name: str, parent_pos: Mat, parent_rot: Mat, pos: Mat, rot: Mat) -> ET.Element:
    """A child body placed at world pose (pos, rot), written relative to its parent's world pose."""
    return _sub(parent, "body", name=name, pos=_vec(parent_rot.T @ (pos - parent_pos)),
                quat=_quat(parent_rot.T @ rot))


@dataclass(frozen=True)
class ServoGains:
    """The arm servos of the twin, arm side of the gearbox (SI units)."""

    kp_nm_rad: float
    kv_nm_s_rad: float
    torque_limit_nm: float
    armature_kg_m2: float
    nominal_inertia_kg_m2: float


def servo_gains(cfg: CellConfig, params: TwinParams = TwinParams()) -> ServoGains:
    """Position-loop gains and the torque limit from the drive data.

    kp = J·ω², kv = 2ζ·J·ω on the joint's nominal inertia J (``derive_joint_limits``: rotor reflected, arm,
    elbows, forearm halves, a third of the loaded plate), ω = 2π·``servo_bandwidth_hz``; the torque limit is
    the motor's peak torque through the gearbox, η·N·T_peak (the ELM2's peak is 3× its rated torque).
    """
    d = cfg.robot.drive
    lim = derive_joint_limits(d, cfg.robot.mass, cfg.robot.geometry)
    w = 2.0 * math.pi * params.servo_bandwidth_hz
    j = lim.inertia_kg_m2
    return ServoGains(kp_nm_rad=j * w * w, kv_nm_s_rad=2.0 * params.servo_damping_ratio * j * w,
                      torque_limit_nm=d.gear_efficiency * d.reduction * d.peak_torque_nm,
                      armature_kg_m2=lim.rotor_reflected_kg_m2, nominal_inertia_kg_m2=j)


@dataclass(frozen=True)
class BinBox:
    """The bin's inner volume in the belt frame, mm: x and y ranges, floor and rim heights."""

    x_mm: tuple[float, float]
    y_mm: tuple[float, float]
    z_mm: tuple[float, float]

    def contains(self, x_mm: float, y_mm: float, z_mm: float) -> bool:
        """True if the point lies inside the bin (below its rim)."""
        return (self.x_mm[0] <= x_mm <= self.x_mm[1] and self.y_mm[0] <= y_mm <= self.y_mm[1]
                and self.z_mm[0] <= z_mm <= self.z_mm[1])


def bin_box(cfg: CellConfig, params: TwinParams = TwinParams()) -> BinBox:
    """Where the bin stands: beside the belt on the side of the layout's drop point, its rim at belt height.

    Raises ValueError if the drop point lies over the belt (nothing could fall into a bin there).
    """
    lay = cfg.layout
    bx = lay.robot_x_mm + lay.bin_robot_mm[0]
    by = lay.robot_y_mm + lay.bin_robot_mm[1]
    w = cfg.belt.width_mm
    half = 0.5 * params.bin_along_mm
    if by < 0.0:
        near = -params.bin_gap_mm - params.bin_wall_mm
        ys = (near - params.bin_across_mm, near)
    elif by > w:
        near = w + params.bin_gap_mm + params.bin_wall_mm
        ys = (near, near + params.bin_across_mm)
    else:
        raise ValueError(f"the bin's drop point (belt y = {by:.0f} mm) lies over the belt (0..{w:.0f} mm)")
    if not ys[0] < by < ys[1]:
        raise ValueError(f"the bin's drop point (belt y = {by:.0f} mm) is further from the belt than the bin reaches")
    return BinBox((bx - half, bx + half), ys, (-params.bin_depth_mm, 0.0))


def _add_robot(world: ET.Element, cfg: CellConfig, params: TwinParams, equality: ET.Element,
               actuators: ET.Element) -> None:
    geo = cfg.robot.geometry
    mass = cfg.robot.mass
    lay = cfg.layout
    R = geo.base_radius_mm * MM
    r = geo.platform_radius_mm * MM
    l = geo.arm_length_mm * MM
    L = geo.forearm_length_mm * MM
    half_w = 0.5 * params.parallelogram_width_mm * MM
    gains = servo_gains(cfg, params)
    lim = cfg.robot.limits
    eye = np.eye(3)
    world_pos = np.zeros(3)

    base_pos = np.array([lay.robot_x_mm, lay.robot_y_mm, -lay.belt_z_robot_mm]) * MM
    base = _body(world, BASE, world_pos, eye, base_pos, eye)
    _inertial(base, mass.base_kg, mass.base_inertia_kg_m2, rot=_Y_UP)
    _sub(base, "geom", type="cylinder", size=_vec((R + 0.03, 0.01)), pos="0 0 0.02", class_="visual",
         rgba="0.5 0.5 0.55 1")

    # The home pose θ = 0 is where the model is written, so every closure holds at qpos0.
    home = forward_kinematics(DeltaGeometry.from_config(geo), np.zeros(3)).position_mm * MM
    plat_pos = base_pos + home
    plat = _sub(world, "body", name=PLATFORM, pos=_vec(plat_pos))
    _sub(plat, "freejoint", name=PLATFORM_JOINT)
    _inertial(plat, mass.end_effector_kg, mass.end_effector_inertia_kg_m2, rot=_Y_UP)
    _sub(plat, "geom", type="cylinder", size=_vec((r + 0.015, 0.006)), pos="0 0 0.03", class_="visual",
         rgba="0.3 0.3 0.35 1")
    _sub(plat, "geom", type="cylinder", size=_vec((params.cup_radius_mm * MM, 0.012)), pos="0 0 0.012",
         class_="visual", rgba="0.15 0.15 0.15 1")
    _sub(plat, "site", name=CUP_SITE, pos="0 0 0", size="0.004", rgba="1 0.2 0.2 1")

    for i, gamma_deg in enumerate(geo.arm_angles_deg):
        g = math.radians(gamma_deg)
        rz = _rz(g)
        u, v, z = rz[:, 0], rz[:, 1], np.array([0.0, 0.0, 1.0])
        # Arm frame: x along the arm, y down, z = v across (the hinge): θ > 0 turns the arm below horizontal.
        arm_rot = np.column_stack([u, -z, v])
        pivot = base_pos + R * u
        arm = _body(base, arm_body(i), base_pos, eye, pivot, arm_rot)
        _sub(arm, "joint", name=arm_joint(i), type="hinge", axis="0 0 1",
             range=_vec((lim.position_min_rad, lim.position_max_rad)), armature=_f(gains.armature_kg_m2))
        _inertial(arm, mass.arm_kg, mass.arm_inertia_kg_m2, pos=(0.5 * l, 0.0, 0.0))
        _sub(arm, "geom", type="capsule", fromto=_vec((0, 0, 0, l, 0, 0)), size="0.015", class_="visual",
             rgba="0.8 0.45 0.1 1")
        elbow_mid = pivot + l * u
        wrist_mid = plat_pos + r * u
        w_dir = (wrist_mid - elbow_mid) / L
        # Rod frame: y along the rod (Table II's long axis), x across the arm.
        rod_rot = np.column_stack([v, w_dir, np.cross(v, w_dir)])
        for side, sgn in zip(SIDES, (1.0, -1.0), strict=True):
            e_pos = elbow_mid + sgn * half_w * v
            elbow = _body(arm, f"elbow{i}{side}", pivot, arm_rot, e_pos, rz)
            _inertial(elbow, mass.elbow_kg, mass.elbow_inertia_kg_m2)
            rod = _body(elbow, rod_body(i, side), e_pos, rz, e_pos, rod_rot)
            _sub(rod, "joint", name=f"ball{i}{side}", type="ball", damping="0.001")
            _inertial(rod, mass.forearm_kg, mass.forearm_inertia_kg_m2, pos=(0.0, 0.5 * L, 0.0))
            _sub(rod, "geom", type="capsule", fromto=_vec((0, 0, 0, 0, L, 0)), size="0.006", class_="visual",
                 rgba="0.7 0.7 0.75 1")
            _sub(rod, "site", name=f"rodend{i}{side}", pos=_vec((0.0, L, 0.0)), size="0.003")
            w_pos = wrist_mid + sgn * half_w * v
            wrist = _body(plat, f"wrist{i}{side}", plat_pos, eye, w_pos, rz)
            _inertial(wrist, mass.elbow_kg, mass.elbow_inertia_kg_m2)
            _sub(wrist, "site", name=f"wrist{i}{side}", size="0.003")
            _sub(equality, "connect", name=f"close{i}{side}", site1=f"rodend{i}{side}", site2=f"wrist{i}{side}",
                 class_="closure")
        _sub(actuators, "position", name=drive_actuator(i), joint=arm_joint(i), kp=_f(gains.kp_nm_rad),
             kv=_f(gains.kv_nm_s_rad), forcerange=_vec((-gains.torque_limit_nm, gains.torque_limit_nm)))


def _add_belt(world: ET.Element, cfg: CellConfig, params: TwinParams, devices: Sequence[DeviceBody]) -> None:
    t = params.belt_thickness_mm * MM
    upstream = max(params.belt_upstream_mm, *(-(d.x_mm - max(d.length_mm, d.width_mm)) for d in devices), 0.0)
    x0, x1 = -upstream * MM, cfg.belt.length_mm * MM
    belt = _sub(world, "body", name=BELT)
    _sub(belt, "joint", name=BELT_JOINT, type="slide", axis="1 0 0")
    _inertial(belt, params.belt_mass_kg, (1.0, 1.0, 1.0))
    w = cfg.belt.width_mm * MM
    _sub(belt, "geom", name="belt_surface", type="box", size=_vec((0.5 * (x1 - x0), 0.5 * w, 0.5 * t)),
         pos=_vec((0.5 * (x0 + x1), 0.5 * w, -0.5 * t)), friction=_vec((params.belt_friction, 0.005, 0.0001)),
         contype=str(_BELT_TYPE), conaffinity="0", rgba="0.12 0.12 0.12 1")


def _add_bin(world: ET.Element, cfg: CellConfig, params: TwinParams) -> None:
    box = bin_box(cfg, params)
    wt = params.bin_wall_mm * MM
    xa, xb = (v * MM for v in box.x_mm)
    ya, yb = (v * MM for v in box.y_mm)
    za, zb = (v * MM for v in box.z_mm)
    cx, cy = 0.5 * (xa + xb), 0.5 * (ya + yb)
    hx, hy, hz = 0.5 * (xb - xa), 0.5 * (yb - ya), 0.5 * (zb - za)
    b = _sub(world, "body", name=BIN, pos=_vec((cx, cy, 0.0)))
    ft = params.bin_floor_mm * MM
    walls = [((0.0, 0.0, za - 0.5 * ft), (hx + wt, hy + wt, 0.5 * ft)),  # floor
             ((-(hx + 0.5 * wt), 0.0, za + hz), (0.5 * wt, hy + wt, hz)),
             ((hx + 0.5 * wt, 0.0, za + hz), (0.5 * wt, hy + wt, hz)),
             ((0.0, -(hy + 0.5 * wt), za + hz), (hx, 0.5 * wt, hz)),
             ((0.0, hy + 0.5 * wt, za + hz), (hx, 0.5 * wt, hz))]
    for k, (pos, size) in enumerate(walls):
        _sub(b, "geom", name=f"bin_wall{k}", type="box", pos=_vec(pos), size=_vec(size), class_="env",
             rgba="0.2 0.45 0.2 1")


def _add_device(world: ET.Element, equality: ET.Element, d: DeviceBody, slot: bool = False) -> None:
    pos = np.array([d.x_mm, d.y_mm, 0.5 * d.height_mm]) * MM
    extra = {"gravcomp": "1"} if slot else {}
    body = _sub(world, "body", name=device_body(d.device_id), pos=_vec(pos), quat=_quat(_rz(d.angle_rad)), **extra)
    _sub(body, "freejoint", name=f"{device_body(d.device_id)}_free")
    _sub(body, "geom", name=f"{device_body(d.device_id)}_box", type="box", class_="device",
         size=_vec(np.array([d.length_mm, d.width_mm, d.height_mm]) * 0.5 * MM), mass=_f(d.mass_kg))
    _sub(equality, "weld", name=grip_weld(d.device_id), body1=PLATFORM, body2=device_body(d.device_id),
         active="false", class_="closure")


def build_mjcf(cfg: CellConfig, devices: Sequence[DeviceBody] = (), params: TwinParams | None = None, *,
               slots: bool = False) -> str:
    """The MJCF text of the cell's twin for this configuration and these devices.

    ``slots`` True: the devices are body slots a pooled twin fills at run time (:class:`cell.sim.robot.twin.
    RobotTwin` with a live zone); their bodies may be gravity-compensated (``gravcomp`` 1), so a slot parked
    out of the way with its contacts off stays where it is.

    Promises: the text compiles with ``mujoco.MjModel.from_xml_string``; the model is written at the home pose
    θ = 0 with every loop closure satisfied; lengths are in metres in the belt frame (module docstring).
    Raises ValueError for device ids that repeat or sizes and masses that are not positive, and when the
    bin cannot stand below the layout's drop point.
    """
    p = params or TwinParams()
    problems = []
    ids = [d.device_id for d in devices]
    if len(set(ids)) != len(ids):
        problems.append("device ids repeat")
    for d in devices:
        if min(d.length_mm, d.width_mm, d.height_mm, d.mass_kg) <= 0.0 or not all(
                math.isfinite(v) for v in (d.length_mm, d.width_mm, d.height_mm, d.mass_kg, d.x_mm, d.y_mm,
                                           d.angle_rad)):
            problems.append(f"device {d.device_id}: sizes and mass must be positive and finite")
    if problems:
        raise ValueError("; ".join(problems))

    root = ET.Element("mujoco", model="cell")
    _sub(root, "compiler", angle="radian", autolimits="true")
    _sub(root, "option", timestep=_f(p.timestep_s), integrator="implicitfast", cone="pyramidal",
         solver="Newton", iterations="50", ls_iterations="20", tolerance="1e-10")
    _sub(root, "size", memory="64M")
    default = _sub(root, "default")
    _sub(default, "geom", solref=_vec((max(p.contact_timeconst_s, 2.0 * p.timestep_s), 1.0)))
    _sub(_sub(default, "default", class_="visual"), "geom", contype="0", conaffinity="0", group="1", mass="0")
    _sub(_sub(default, "default", class_="env"), "geom", contype=str(_ENV_TYPE), conaffinity="0")
    _sub(_sub(default, "default", class_="device"), "geom", contype=str(_DEVICE_TYPE),
         conaffinity=str(_ENV_TYPE | _BELT_TYPE), friction="0.8 0.005 0.0001", condim="3",
         rgba="0.3 0.5 0.8 1")
    closure = _sub(default, "default", class_="closure")
    tc = max(p.constraint_timeconst_s, 2.0 * p.timestep_s)
    _sub(closure, "equality", solref=_vec((tc, 1.0)), solimp="0.95 0.99 0.001 0.5 2")
    _sub(_sub(root, "visual"), "global", offwidth="1280", offheight="960")

    world = _sub(root, "worldbody")
    _sub(world, "light", pos=_vec((cfg.layout.robot_x_mm * MM, 0.4, 3.0)), dir="0 0 -1", directional="true")
    _sub(world, "geom", name="floor", type="plane", size="0 0 0.05",
         pos=_vec((0.0, 0.0, -p.floor_below_belt_mm * MM)), class_="env", rgba="0.6 0.6 0.6 1")
    equality = ET.Element("equality")
    actuators = ET.Element("actuator")
    _add_robot(world, cfg, p, equality, actuators)
    _add_belt(world, cfg, p, devices)
    _add_bin(world, cfg, p)
    for d in devices:
        _add_device(world, equality, d, slot=slots)
    root.append(equality)
    root.append(actuators)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def random_devices(cfg: CellConfig, n: int, seed: int = 0, spacing_mm: float = 250.0) -> list[DeviceBody]:
    """``n`` flat boxes of phone-to-tablet sizes on the belt, one every ``spacing_mm`` from the scan line
    upstream (the first at x = 0), across the belt at random and turned at random; reproducible by ``seed``.
    """
    rng = random.Random(seed)
    out = []
    for k in range(n):
        length = rng.uniform(80.0, 200.0)
        width = rng.uniform(40.0, min(length, 110.0))
        margin = 0.5 * length + 10.0
        y = rng.uniform(margin, max(margin, cfg.belt.width_mm - margin))
        out.append(DeviceBody(k + 1, length, width, rng.uniform(5.0, 15.0), rng.uniform(0.1, 0.6),
                              -k * spacing_mm, y, rng.uniform(-math.pi, math.pi)))
    return out

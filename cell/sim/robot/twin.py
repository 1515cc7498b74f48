"""The MuJoCo twin of the delta robot, the belt, the devices and the bin (issue #8, docs/decisions/0011).

:class:`RobotTwin` owns a model built by :func:`cell.sim.robot.mjcf.build_mjcf` and its data, and advances
them by whatever time the plant asks, in sub-steps of at most the model's timestep. Each step

* sets the three position servos' targets (with velocity feed-forward from the change of the targets, as a
  CSP drive's interpolator does): a non-finite target keeps the last good one and is counted;
* drives the conveyor: the belt is a box on a slide joint whose velocity is set to the belt speed and whose
  position is put back to zero before every sub-step, so the surface stays where it is while contact
  friction sees it moving and carries resting devices at the belt's speed (MuJoCo's friction acts on
  velocities and keeps no contact state, so holding the position back is invisible to the devices);
* while the valve is on and nothing is held, looks for a device whose top face the suction point touches
  or nearly touches (within ``seal_distance_mm`` above it, or pressed up to ``cup_compliance_mm`` into the
  cup's bellows): the cup seals and the vacuum switch reads it held;
* while the arm still presses (the bellows gives, so the press does not drive the device into the belt),
  the device stays free; as soon as the cup rises off its deepest press, that device's weld is switched on
  with the relative pose the device has at that moment (nothing jumps) and the device follows the cup.

Nothing here reads the wall clock; time is the sum of the ``dt_s`` passed to :meth:`RobotTwin.step`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import mujoco
import numpy as np
from numpy.typing import NDArray

from cell.config.schema import CellConfig
from cell.sim.robot.mjcf import (
    BELT_JOINT,
    CUP_SITE,
    MM,
    PLATFORM,
    DeviceBody,
    TwinParams,
    arm_joint,
    bin_box,
    build_mjcf,
    device_body,
    drive_actuator,
    grip_weld,
    servo_gains,
)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SuctionParams:
    """When the cup seals on a device's top face (mm)."""

    seal_distance_mm: float = 2.0  # the suction point may hover this far above the top face and still seal
    cup_compliance_mm: float = 8.0  # ... or be pressed this far into the bellows (below the top face)
    seal_margin_mm: float = 10.0  # the cup's centre must lie this far inside the top face's edges
    max_tilt_rad: float = math.radians(20.0)  # a device tipped more than this does not seal
    weld_on_lift_mm: float = 0.05  # the cup pulls (the weld takes hold) once it rises this far off the press


@dataclass
class TwinCounters:
    """Odd inputs and events the twin absorbed instead of raising."""

    bad_targets: int = 0  # steps with a non-finite joint target (the last good target was held)
    bad_steps: int = 0  # step calls with a non-finite or negative dt_s or belt speed (not advanced / speed held)
    instabilities: int = 0  # sub-steps after which MuJoCo reported a diverged state (it resets itself)
    grips: int = 0  # seals made
    seals_lost: int = 0  # seals lost before the weld took hold (the cup slid off the face)
    releases: int = 0


class RobotTwin:
    """Model and data of the cell's MuJoCo twin, with the plant's view of it (module docstring)."""

    def __init__(self, cfg: CellConfig, devices: Sequence[DeviceBody] = (), timestep_s: float = 0.001, *,
                 params: TwinParams | None = None, suction: SuctionParams | None = None,
                 initial_belt_speed_mm_s: float = 0.0) -> None:
        """Build and compile the model (raises ValueError on a bad configuration or device list).

        ``initial_belt_speed_mm_s`` starts the belt and every device on it moving at that speed, so a plant
        that starts with the belt running has no slip transient.
        """
        if not (math.isfinite(timestep_s) and 1e-5 <= timestep_s <= 0.01):
            raise ValueError(f"timestep_s = {timestep_s} is outside 1e-5..0.01 s")
        self.params = replace(params or TwinParams(), timestep_s=timestep_s)
        self.suction = suction or SuctionParams()
        self.cfg = cfg
        self.devices = {d.device_id: d for d in devices}
        self.xml = build_mjcf(cfg, devices, self.params)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.timestep_s = timestep_s
        self.gains = servo_gains(cfg, self.params)
        self._kv_over_kp = self.gains.kv_nm_s_rad / self.gains.kp_nm_rad
        self._jq = np.array([m.joint(arm_joint(i)).qposadr[0] for i in range(3)])
        self._jv = np.array([m.joint(arm_joint(i)).dofadr[0] for i in range(3)])
        self._act = np.array([m.actuator(drive_actuator(i)).id for i in range(3)])
        belt = m.joint(BELT_JOINT)
        self._belt_q = int(belt.qposadr[0])
        self._belt_v = int(belt.dofadr[0])
        self._platform = int(m.body(PLATFORM).id)
        self._cup = int(m.site(CUP_SITE).id)
        self._dev_body = {k: int(m.body(device_body(k)).id) for k in self.devices}
        self._dev_eq = {k: int(m.equality(grip_weld(k)).id) for k in self.devices}
        self._dev_vadr = {k: int(m.body_dofadr[b]) for k, b in self._dev_body.items()}
        self._bin = bin_box(cfg, self.params)
        self._ids = np.array(list(self.devices), dtype=np.int64)
        self._bodies = np.array([self._dev_body[k] for k in self.devices], dtype=np.int64)
        self._sealable = np.array([d.sealable for d in devices], dtype=np.bool_)
        self._half = np.array([[0.5 * d.length_mm, 0.5 * d.width_mm, 0.5 * d.height_mm] for d in devices],
                              dtype=np.float64).reshape(-1, 3)
        self._target = np.zeros(3)
        self._belt_speed_m_s = 0.0
        self._valve = False
        self._held: int | None = None
        self._welded = False
        self._min_gap_mm = 0.0
        self.time_s = 0.0
        self.belt_travel_mm = 0.0
        self.counters = TwinCounters()
        mujoco.mj_forward(m, self.data)
        if initial_belt_speed_mm_s:
            v = initial_belt_speed_mm_s * MM
            self._belt_speed_m_s = v
            for adr in self._dev_vadr.values():
                self.data.qvel[adr] = v
        self.data.ctrl[self._act] = self._target

    def carry_at_belt_speed(self, speed_mm_s: float, max_height_above_belt_mm: float = 60.0) -> int:
        """Give every device that rests on the belt (not held, its centre at most ``max_height_above_belt_mm``
        above the surface) the belt's velocity along x, as if it had been riding the belt all along; returns
        how many. The X-ray twin renders devices where the belt's travel puts them, so a plant that starts or
        changes its belt calls this to keep the two in step (no start-up slip)."""
        v = float(speed_mm_s) * MM
        n = 0
        for dev_id, adr in self._dev_vadr.items():
            if dev_id == self._held:
                continue
            if self.device_pose_belt(dev_id)[2] > max_height_above_belt_mm:
                continue
            self.data.qvel[adr] = v
            n += 1
        return n

    # -- stepping ------------------------------------------------------------------------------------------

    def step(self, dt_s: float, joint_targets_rad: Sequence[float] | FloatArray, belt_speed_mm_s: float) -> None:
        """Advance exactly ``dt_s`` with the servos at ``joint_targets_rad`` and the belt at ``belt_speed_mm_s``.

        Never raises for odd input: a non-finite target component keeps its last good value (counted in
        ``counters.bad_targets``); a non-finite belt speed keeps the last one; a non-finite or negative
        ``dt_s`` advances nothing (both counted in ``counters.bad_steps``).
        """
        try:
            dt_s = float(dt_s)
        except (TypeError, ValueError):
            dt_s = math.nan
        if not (math.isfinite(dt_s) and dt_s >= 0.0):
            self.counters.bad_steps += 1
            return
        if dt_s == 0.0:
            return
        new = np.array(self._target)
        bad = False
        try:
            t = np.asarray(joint_targets_rad, dtype=np.float64).reshape(3)
        except (TypeError, ValueError):
            t = np.full(3, np.nan)
        for i in range(3):
            if math.isfinite(t[i]):
                new[i] = t[i]
            else:
                bad = True
        if bad:
            self.counters.bad_targets += 1
        try:
            speed = float(belt_speed_mm_s)
        except (TypeError, ValueError):
            speed = math.nan
        if math.isfinite(speed):
            self._belt_speed_m_s = speed * MM
        else:
            self.counters.bad_steps += 1
        # Velocity feed-forward: kp·(q* + (kv/kp)·q̇* − q) − kv·q̇ = kp·(q* − q) + kv·(q̇* − q̇).
        target_velocity = (new - self._target) / dt_s
        self._target = new
        m, d = self.model, self.data
        d.ctrl[self._act] = new + self._kv_over_kp * target_velocity
        n = max(1, math.ceil(dt_s / self.timestep_s - 1e-9))
        h = dt_s / n
        m.opt.timestep = h
        self._try_grip()
        v = self._belt_speed_m_s
        for _ in range(n):
            d.qpos[self._belt_q] = 0.0
            d.qvel[self._belt_v] = v
            mujoco.mj_step(m, d)
            if d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number:
                # MuJoCo has reset the state to the model's (home, every weld off): follow it.
                self.counters.instabilities += 1
                d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number = 0
                self._held = None
                self._welded = False
        d.qpos[self._belt_q] = 0.0
        self.time_s += dt_s
        self.belt_travel_mm += v * dt_s / MM
        self._follow_press()
        self._try_grip()

    # -- suction -------------------------------------------------------------------------------------------

    def set_valve(self, on: bool) -> None:
        """Open (True) or close the suction valve; closing releases a held device at once."""
        self._valve = bool(on)
        if self._valve:
            self._try_grip()
        elif self._held is not None:
            self.data.eq_active[self._dev_eq[self._held]] = 0
            self._held = None
            self._welded = False
            self.counters.releases += 1

    @property
    def valve(self) -> bool:
        """Whether the valve is open."""
        return self._valve

    @property
    def held_device(self) -> int | None:
        """The id of the device the cup holds, or None."""
        return self._held

    @property
    def vacuum_ok(self) -> bool:
        """What the vacuum switch reads: an item seals the cup (is held)."""
        return self._held is not None

    def _seals(self, k: int) -> bool:
        """True if the suction point lies on device k's top face, within the seal band."""
        d = self.data
        b = self._dev_body[k]
        s = self.suction
        rot = d.xmat[b].reshape(3, 3)
        if rot[2, 2] < math.cos(s.max_tilt_rad):
            return False
        dev = self.devices[k]
        if not dev.sealable:
            return False
        local = rot.T @ (d.site_xpos[self._cup] - d.xpos[b]) / MM
        gap = local[2] - 0.5 * dev.height_mm
        return bool(-s.cup_compliance_mm <= gap <= s.seal_distance_mm
                    and abs(local[0]) <= 0.5 * dev.length_mm - s.seal_margin_mm
                    and abs(local[1]) <= 0.5 * dev.width_mm - s.seal_margin_mm)

    def _gap_mm(self, k: int) -> float:
        """Height of the suction point above device k's top face, in the device's frame (mm)."""
        d = self.data
        b = self._dev_body[k]
        local = d.xmat[b].reshape(3, 3).T @ (d.site_xpos[self._cup] - d.xpos[b])
        return float(local[2] / MM - 0.5 * self.devices[k].height_mm)

    def _try_grip(self) -> None:
        """With the valve on and nothing held: seal on the first device whose top face the cup is on."""
        if not self._valve or self._held is not None or not self._ids.size:
            return
        d, s = self.data, self.suction
        rot = d.xmat[self._bodies].reshape(-1, 3, 3)
        local = np.einsum("nji,nj->ni", rot, d.site_xpos[self._cup] - d.xpos[self._bodies]) / MM
        gap = local[:, 2] - self._half[:, 2]
        ok = (self._sealable & (rot[:, 2, 2] >= math.cos(s.max_tilt_rad)) & (gap >= -s.cup_compliance_mm)
              & (gap <= s.seal_distance_mm) & (np.abs(local[:, 0]) <= self._half[:, 0] - s.seal_margin_mm)
              & (np.abs(local[:, 1]) <= self._half[:, 1] - s.seal_margin_mm))
        hits = np.flatnonzero(ok)
        if hits.size:
            k = int(self._ids[hits[0]])
            self._held = k
            self._welded = False
            self._min_gap_mm = self._gap_mm(k)
            self.counters.grips += 1

    def _follow_press(self) -> None:
        """While sealed but not yet welded: the bellows gives as the arm presses; weld once it pulls.

        The weld is switched on, with the pose the device has at that moment, as soon as the cup moves away
        from the deepest press by ``weld_on_lift_mm`` (the bellows is short under vacuum and now pulls), or
        when the press bottoms the bellows out (from there the cup pushes the device like a rigid tool). A
        cup that slides off the face before that loses the seal.
        """
        k = self._held
        if k is None or self._welded:
            return
        if not self._seals(k):
            self._held = None
            self.counters.seals_lost += 1
            return
        gap = self._gap_mm(k)
        self._min_gap_mm = min(self._min_gap_mm, gap)
        if gap > self._min_gap_mm + self.suction.weld_on_lift_mm or gap <= -self.suction.cup_compliance_mm + 0.5:
            self._set_weld_pose(k)
            self.data.eq_active[self._dev_eq[k]] = 1
            self._welded = True

    def _set_weld_pose(self, k: int) -> None:
        """Set device k's weld to the relative pose the device has now, so switching it on moves nothing."""
        m, d = self.model, self.data
        eq = self._dev_eq[k]
        b1, b2 = self._platform, self._dev_body[k]
        r1 = d.xmat[b1].reshape(3, 3)
        relpos = r1.T @ (d.xpos[b2] - d.xpos[b1])
        q1inv = np.empty(4)
        mujoco.mju_negQuat(q1inv, d.xquat[b1])
        relq = np.empty(4)
        mujoco.mju_mulQuat(relq, q1inv, d.xquat[b2])
        m.eq_data[eq, 0:3] = 0.0
        m.eq_data[eq, 3:6] = relpos
        m.eq_data[eq, 6:10] = relq

    # -- what the plant reads ------------------------------------------------------------------------------

    @property
    def joint_angles_rad(self) -> FloatArray:
        """The three arm angles θ_i (rad), the convention of ``cell.motion.kinematics``."""
        out: FloatArray = self.data.qpos[self._jq].copy()
        return out

    @property
    def joint_velocities_rad_s(self) -> FloatArray:
        """The three arm angular velocities (rad/s)."""
        out: FloatArray = self.data.qvel[self._jv].copy()
        return out

    @property
    def joint_targets_rad(self) -> FloatArray:
        """The servo targets in force (the last good ones)."""
        return self._target.copy()

    @property
    def belt_speed_mm_s(self) -> float:
        """The belt speed in force."""
        return self._belt_speed_m_s / MM

    def cup_position_belt_mm(self) -> tuple[float, float, float]:
        """The suction point (the platform centre of the kinematics) in the belt frame, mm."""
        p = self.data.site_xpos[self._cup] / MM
        return float(p[0]), float(p[1]), float(p[2])

    def platform_position_robot_mm(self) -> tuple[float, float, float]:
        """The platform centre in the robot frame R, mm (compare with ``forward_kinematics``)."""
        lay = self.cfg.layout
        x, y, z = self.cup_position_belt_mm()
        return x - lay.robot_x_mm, y - lay.robot_y_mm, z + lay.belt_z_robot_mm

    def platform_tilt_rad(self) -> float:
        """Angle between the platform's z axis and the vertical (0 while the parallelograms hold it level)."""
        return float(math.acos(min(1.0, max(-1.0, float(self.data.xmat[self._platform][8])))))

    def device_pose_belt(self, device_id: int) -> tuple[float, float, float, float]:
        """A device's centre (x, y, z above the belt surface; mm) and its turn about z (rad), belt frame.

        Raises KeyError for an unknown id.
        """
        b = self._dev_body[device_id]
        p = self.data.xpos[b] / MM
        rot = self.data.xmat[b].reshape(3, 3)
        return float(p[0]), float(p[1]), float(p[2]), float(math.atan2(rot[1, 0], rot[0, 0]))

    def device_velocity_belt_mm_s(self, device_id: int) -> tuple[float, float, float]:
        """A device's linear velocity in the belt frame, mm/s."""
        adr = self._dev_vadr[device_id]
        v = self.data.qvel[adr:adr + 3] / MM
        return float(v[0]), float(v[1]), float(v[2])

    def in_bin(self, device_id: int) -> bool:
        """True if the device's centre lies inside the bin."""
        x, y, z, _ = self.device_pose_belt(device_id)
        return self._bin.contains(x, y, z)

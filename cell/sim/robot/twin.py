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
_PARK_Y_MM = -3000.0  # where a pooled twin keeps its empty body slots: beside the belt, off the floor
_RETIRE_EVERY = 20  # steps between a pooled twin's checks for bodies to retire


def pool_size(devices: Sequence[DeviceBody], zone_x_mm: tuple[float, float], reserve: int = 6) -> int:
    """Body slots a pooled twin needs: the most devices whose footprints the zone can hold at once while the
    belt carries them (their spacing never changes while they ride), plus ``reserve`` for devices the cup
    holds or that come to rest off the belt."""
    if not devices:
        return 0
    reach = [0.5 * max(d.length_mm, d.width_mm) for d in devices]
    span = zone_x_mm[1] - zone_x_mm[0] + 2.0 * max(reach)
    xs = sorted(d.x_mm for d in devices)
    most, j = 0, 0
    for i, x in enumerate(xs):
        while xs[j] < x - span:
            j += 1
        most = max(most, i - j + 1)
    return most + reserve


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
    pool_full: int = 0  # steps on which a device reached the live zone with every body slot taken


class RobotTwin:
    """Model and data of the cell's MuJoCo twin, with the plant's view of it (module docstring)."""

    def __init__(self, cfg: CellConfig, devices: Sequence[DeviceBody] = (), timestep_s: float = 0.001, *,
                 params: TwinParams | None = None, suction: SuctionParams | None = None,
                 initial_belt_speed_mm_s: float = 0.0, live_zone_x_mm: tuple[float, float] | None = None,
                 slots: int | None = None, arriving: bool = False) -> None:
        """Build and compile the model (raises ValueError on a bad configuration or device list).

        ``initial_belt_speed_mm_s`` starts the belt and every device on it moving at that speed, so a plant
        that starts with the belt running has no slip transient.

        ``live_zone_x_mm`` (belt-frame x range, mm) makes the twin *pooled*: only devices whose footprint
        reaches into the zone (and devices the cup holds, or that fall, until they come to rest) are MuJoCo
        bodies, in ``slots`` body slots (default: as many as the device list can ever put in the zone at
        once, plus a reserve); every other device rides the belt exactly (its x is its start plus the belt's
        travel) or lies where it came to rest. The physics then costs what a few devices cost, whatever the
        length of the belt (docs/decisions/0015-realtime-twin.md).

        On a line of several robots each robot has a pooled twin of its own, and a device is in one of them at
        a time: ``arriving`` (a robot downstream) starts with no device on its belt; they come from the twin
        upstream as they leave its zone (:meth:`departures`, :meth:`arrive`; docs/decisions/0029-robot-line.md).
        """
        if not (math.isfinite(timestep_s) and 1e-5 <= timestep_s <= 0.01):
            raise ValueError(f"timestep_s = {timestep_s} is outside 1e-5..0.01 s")
        if live_zone_x_mm is not None and not live_zone_x_mm[0] < live_zone_x_mm[1]:
            raise ValueError(f"live_zone_x_mm = {live_zone_x_mm} is not an increasing range")
        self.params = replace(params or TwinParams(), timestep_s=timestep_s)
        self.suction = suction or SuctionParams()
        self.cfg = cfg
        self.devices = {d.device_id: d for d in devices}
        self.live_zone_x_mm = live_zone_x_mm
        pooled = live_zone_x_mm is not None
        if pooled:
            n_slots = slots if slots is not None else pool_size(devices, live_zone_x_mm)  # type: ignore[arg-type]
            n_slots = max(1, min(int(n_slots), len(devices))) if devices else 0
            bodies = [DeviceBody(-(s + 1), 100.0, 50.0, 5.0, 0.1, 0.0, _PARK_Y_MM) for s in range(n_slots)]
        else:
            bodies = list(devices)
        self.xml = build_mjcf(cfg, bodies, self.params, slots=pooled)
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
        self._bin = bin_box(cfg, self.params)
        # body slots: MuJoCo's bodies, each holding one device or parked (contacts off, out of the way)
        self._slot_body = [int(m.body(device_body(b.device_id)).id) for b in bodies]
        self._slot_eq = [int(m.equality(grip_weld(b.device_id)).id) for b in bodies]
        self._slot_geom = [int(m.body_geomadr[b]) for b in self._slot_body]
        self._slot_qadr = [int(m.jnt_qposadr[m.body_jntadr[b]]) for b in self._slot_body]
        self._slot_vadr = [int(m.body_dofadr[b]) for b in self._slot_body]
        self._slot_dev: list[int | None] = [None] * len(bodies)
        self._contype = (int(m.geom_contype[self._slot_geom[0]]), int(m.geom_conaffinity[self._slot_geom[0]])) \
            if bodies else (0, 0)
        self._scratch = mujoco.MjData(m) if pooled else None
        self._dev_slot: dict[int, int] = {}
        self._dev_body: dict[int, int] = {}
        self._dev_eq: dict[int, int] = {}
        self._dev_vadr: dict[int, int] = {}
        self._ride: dict[int, tuple[float, float, float]] = {}  # not a body: x − belt travel, y, yaw
        self._rest: dict[int, tuple[float, float, float, float]] = {}  # not a body, at rest off the belt
        self._settle_s: dict[int, float] = {}  # time a body has lain still off the belt
        self._off_belt_s: dict[int, float] = {}  # time a body has been off the belt
        self._upstream: list[int] = []  # riding devices not yet in the zone, most downstream last
        self.pool_full_bodies: list[dict[str, float]] = []  # the bodies when the pool first ran full
        self._target = np.zeros(3)
        self._belt_speed_m_s = 0.0
        self._valve = False
        self._held: int | None = None
        self._welded = False
        self._min_gap_mm = 0.0
        self._steps = 0
        self._since_retire = 0.0
        self.time_s = 0.0
        self.belt_travel_mm = 0.0
        self.counters = TwinCounters()
        if pooled:
            for s in range(len(bodies)):
                self._park(s)
            for dev in ([] if arriving else sorted(devices, key=lambda d: -d.x_mm)):
                self._ride[dev.device_id] = (dev.x_mm, dev.y_mm, dev.angle_rad)
                self._upstream.insert(0, dev.device_id)  # pop() takes the most downstream
        else:
            for s, dev in enumerate(devices):
                self._bind(s, dev.device_id)
        self._refresh_slots()
        if initial_belt_speed_mm_s:
            self._belt_speed_m_s = initial_belt_speed_mm_s * MM
        if pooled:
            self._admit_due()
        mujoco.mj_forward(m, self.data)
        if initial_belt_speed_mm_s:
            for adr in self._dev_vadr.values():
                self.data.qvel[adr] = self._belt_speed_m_s
        self.data.ctrl[self._act] = self._target

    # -- body slots (the pooled twin) ---------------------------------------------------------------------

    @property
    def bodies_in_use(self) -> int:
        """How many devices are MuJoCo bodies now."""
        return len(self._dev_slot)

    def body_state(self, k: int) -> dict[str, float]:
        """Where body ``k`` is and how fast it moves (belt frame, mm, mm/s), for diagnostics."""
        x, y, z, _yaw = self.device_pose_belt(k)
        vx, vy, vz = self.device_velocity_belt_mm_s(k)
        return {"device_id": k, "x_mm": round(x, 1), "y_mm": round(y, 1), "z_mm": round(z, 1),
                "speed_mm_s": round(math.sqrt(vx * vx + vy * vy + vz * vz), 1),
                "resting_s": round(self._settle_s.get(k, 0.0), 3), "held": k == self._held}

    def _bind(self, s: int, k: int) -> None:
        self._slot_dev[s] = k
        self._dev_slot[k] = s
        self._dev_body[k] = self._slot_body[s]
        self._dev_eq[k] = self._slot_eq[s]
        self._dev_vadr[k] = self._slot_vadr[s]

    def _park(self, s: int) -> None:
        """Slot ``s`` holds nothing: its contacts off, gravity compensated, out of the way and at rest."""
        m, d = self.model, self.data
        k = self._slot_dev[s]
        if k is not None:
            for table in (self._dev_slot, self._dev_body, self._dev_eq, self._dev_vadr):
                table.pop(k, None)
            self._slot_dev[s] = None
        g, b = self._slot_geom[s], self._slot_body[s]
        m.geom_contype[g] = 0
        m.geom_conaffinity[g] = 0
        m.body_gravcomp[b] = 1.0
        d.eq_active[self._slot_eq[s]] = 0
        q, v = self._slot_qadr[s], self._slot_vadr[s]
        d.qpos[q:q + 7] = (0.0, _PARK_Y_MM * MM, 2.0 + 0.2 * s, 1.0, 0.0, 0.0, 0.0)
        d.qvel[v:v + 6] = 0.0

    def _admit(self, k: int) -> bool:
        """Make riding device ``k`` a body where the belt has carried it; False if no slot is free."""
        s = next((i for i, dev in enumerate(self._slot_dev) if dev is None), None)
        if s is None:
            return False
        m, d = self.model, self.data
        dev = self.devices[k]
        x0, y, yaw = self._ride.pop(k)
        hx, hy, hz = 0.5 * dev.length_mm * MM, 0.5 * dev.width_mm * MM, 0.5 * dev.height_mm * MM
        g, b = self._slot_geom[s], self._slot_body[s]
        m.geom_size[g] = (hx, hy, hz)
        m.geom_rbound[g] = math.sqrt(hx * hx + hy * hy + hz * hz)
        m.geom_aabb[g] = (0.0, 0.0, 0.0, hx, hy, hz)
        if m.body_bvhadr[b] >= 0:
            m.bvh_aabb[m.body_bvhadr[b]] = (0.0, 0.0, 0.0, hx, hy, hz)
        mass = dev.mass_kg
        m.body_mass[b] = mass
        lx, ly, lz = 2 * hx, 2 * hy, 2 * hz
        m.body_inertia[b] = (mass / 12 * (ly * ly + lz * lz), mass / 12 * (lx * lx + lz * lz),
                             mass / 12 * (lx * lx + ly * ly))
        m.geom_contype[g], m.geom_conaffinity[g] = self._contype
        m.body_gravcomp[b] = 0.0
        assert self._scratch is not None
        eq_data = m.eq_data.copy()  # mj_setConst also re-derives every weld's pose at qpos0: keep the grip's
        mujoco.mj_setConst(m, self._scratch)  # subtree masses and the inverse weights of the new body
        m.eq_data[:] = eq_data
        q, v = self._slot_qadr[s], self._slot_vadr[s]
        half = 0.5 * yaw
        d.qpos[q:q + 7] = ((x0 + self.belt_travel_mm) * MM, y * MM, hz, math.cos(half), 0.0, 0.0, math.sin(half))
        d.qvel[v:v + 6] = (self._belt_speed_m_s, 0.0, 0.0, 0.0, 0.0, 0.0)
        d.qacc_warmstart[v:v + 6] = 0.0
        self._bind(s, k)
        self._refresh_slots()
        return True

    def _release(self, k: int, resting: bool) -> None:
        """Body ``k`` leaves MuJoCo: onto the belt's exact travel (``resting`` False) or at rest where it is."""
        x, y, z, yaw = self.device_pose_belt(k)
        if resting:
            self._rest[k] = (x, y, z, yaw)
        else:
            self._ride[k] = (x - self.belt_travel_mm, y, yaw)
        self._settle_s.pop(k, None)
        self._off_belt_s.pop(k, None)
        self._park(self._dev_slot[k])
        self._refresh_slots()

    def _refresh_slots(self) -> None:
        ids = [k for k in self._slot_dev if k is not None]
        self._ids = np.array(ids, dtype=np.int64)
        self._bodies = np.array([self._dev_body[k] for k in ids], dtype=np.int64)
        self._sealable = np.array([self.devices[k].sealable for k in ids], dtype=np.bool_)
        self._half = np.array([[0.5 * self.devices[k].length_mm, 0.5 * self.devices[k].width_mm,
                                0.5 * self.devices[k].height_mm] for k in ids], dtype=np.float64).reshape(-1, 3)

    def _admit_due(self) -> None:
        """Riding devices whose footprint has reached the zone become bodies (oldest first)."""
        lo = self.live_zone_x_mm[0] if self.live_zone_x_mm is not None else 0.0
        while self._upstream:
            k = self._upstream[-1]
            dev = self.devices[k]
            x0, _y, _yaw = self._ride[k]
            if x0 + self.belt_travel_mm + 0.5 * max(dev.length_mm, dev.width_mm) < lo:
                return
            if not self._admit(k):
                self.counters.pool_full += 1  # it rides on as a ghost until a slot frees
                if self.counters.pool_full == 1:
                    self.pool_full_bodies = [self.body_state(b) for b in self._dev_slot]
                return
            self._upstream.pop()

    def _retire_done(self, dt_s: float) -> None:
        """Bodies that leave the zone downstream on the belt ride on exactly (flat where they are: a device
        stacked on another or tilted rides too); bodies off the belt (in the bin, on the floor, on the bin's
        rim) stay where they are once they have lain still for 1 s, or after 3 s off the belt in any case (a
        device jittering in a pile). The held one stays a body."""
        assert self.live_zone_x_mm is not None
        hi = self.live_zone_x_mm[1]
        width = self.cfg.belt.width_mm
        for k in list(self._dev_slot):
            if k == self._held:
                continue
            x, y, z, _yaw = self.device_pose_belt(k)
            dev = self.devices[k]
            if 0.0 <= y <= width and z > -5.0:  # on the belt, however it lies
                self._settle_s.pop(k, None)
                self._off_belt_s.pop(k, None)
                if x - 0.5 * max(dev.length_mm, dev.width_mm) > hi:
                    self._release(k, resting=False)
                continue
            vx, vy, vz = self.device_velocity_belt_mm_s(k)
            off = self._off_belt_s[k] = self._off_belt_s.get(k, 0.0) + dt_s
            if math.sqrt(vx * vx + vy * vy + vz * vz) < 5.0:
                self._settle_s[k] = self._settle_s.get(k, 0.0) + dt_s
            else:
                self._settle_s[k] = 0.0
            if self._settle_s[k] >= 1.0 or off >= 3.0:
                self._release(k, resting=True)

    def departures(self) -> list[tuple[int, float, float, float]]:
        """The devices riding the belt whose footprint has left the zone downstream since the last call, each
        as (id, belt-frame x now, y, yaw), and no longer this twin's (a pooled twin; the twin downstream takes
        them with :meth:`arrive`)."""
        if self.live_zone_x_mm is None:
            return []
        hi = self.live_zone_x_mm[1]
        out = []
        for k, (x0, y, yaw) in list(self._ride.items()):
            dev = self.devices[k]
            if x0 + self.belt_travel_mm - 0.5 * max(dev.length_mm, dev.width_mm) > hi:
                del self._ride[k]
                if k in self._upstream:
                    self._upstream.remove(k)  # a ghost that rode through while the pool was full
                out.append((k, x0 + self.belt_travel_mm, y, yaw))
        return out

    def arrive(self, device_id: int, x_mm: float, y_mm: float, yaw_rad: float) -> None:
        """A device comes riding from the twin upstream, at belt-frame ``x_mm`` now (it becomes a body when its
        footprint reaches this twin's zone)."""
        x0 = x_mm - self.belt_travel_mm
        self._ride[device_id] = (x0, y_mm, yaw_rad)
        i = 0
        while i < len(self._upstream) and self._ride[self._upstream[i]][0] < x0:
            i += 1
        self._upstream.insert(i, device_id)  # most downstream last

    def holds(self, device_id: int) -> bool:
        """Whether the device is this twin's now (a body, riding or at rest here)."""
        return device_id in self._dev_body or device_id in self._ride or device_id in self._rest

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
        old = self._target
        self._target = new
        m, d = self.model, self.data
        feed_forward = self._kv_over_kp * target_velocity
        d.ctrl[self._act] = new + feed_forward
        n = max(1, math.ceil(dt_s / self.timestep_s - 1e-9))
        ramp = (new - old) / n  # a long step interpolates the targets over its sub-steps, as a CSP drive does
        h = dt_s / n
        m.opt.timestep = h
        self._try_grip()
        v = self._belt_speed_m_s
        for i in range(n):
            d.qpos[self._belt_q] = 0.0
            d.qvel[self._belt_v] = v
            if n > 1:
                d.ctrl[self._act] = old + ramp * (i + 1) + feed_forward
            mujoco.mj_step(m, d)
            if d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number:
                # MuJoCo has reset the state to the model's (home, every weld off): follow it.
                self.counters.instabilities += 1
                d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number = 0
                self._held = None
                self._welded = False
            if i < n - 1 and self._valve and not self._welded:
                # a long step (a late plant on a loaded host) is many sub-steps: the cup may touch and leave a
                # face within it, so the suction looks at every sub-step while it could seal or weld
                self._follow_press()
                self._try_grip()
        d.qpos[self._belt_q] = 0.0
        self.time_s += dt_s
        self.belt_travel_mm += v * dt_s / MM
        self._follow_press()
        self._try_grip()
        if self.live_zone_x_mm is not None:
            self._admit_due()
            self._steps += 1
            self._since_retire += dt_s
            if self._steps % _RETIRE_EVERY == 0:
                self._retire_done(self._since_retire)
                self._since_retire = 0.0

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
                    and abs(local[1]) <= 0.5 * dev.width_mm - s.seal_margin_mm
                    and (dev.surface is None or dev.surface.covers(float(local[0]), float(local[1]))))

    def _gap_mm(self, k: int) -> float:
        """Height of the suction point above device k's top face, in the device's frame (mm)."""
        d = self.data
        b = self._dev_body[k]
        local = d.xmat[b].reshape(3, 3).T @ (d.site_xpos[self._cup] - d.xpos[b])
        return float(local[2] / MM - 0.5 * self.devices[k].height_mm)

    def _try_grip(self) -> None:
        """With the valve on and nothing held: seal on the first device whose top face the cup is on, where a
        part of it lies under the cup (its :class:`~cell.sim.robot.mjcf.Surface`)."""
        if not self._valve or self._held is not None or not self._ids.size:
            return
        d, s = self.data, self.suction
        rot = d.xmat[self._bodies].reshape(-1, 3, 3)
        local = np.einsum("nji,nj->ni", rot, d.site_xpos[self._cup] - d.xpos[self._bodies]) / MM
        gap = local[:, 2] - self._half[:, 2]
        ok = (self._sealable & (rot[:, 2, 2] >= math.cos(s.max_tilt_rad)) & (gap >= -s.cup_compliance_mm)
              & (gap <= s.seal_distance_mm) & (np.abs(local[:, 0]) <= self._half[:, 0] - s.seal_margin_mm)
              & (np.abs(local[:, 1]) <= self._half[:, 1] - s.seal_margin_mm))
        for h in np.flatnonzero(ok):  # within a box's face: sealed where a part of it is under the cup
            k = int(self._ids[h])
            surface = self.devices[k].surface
            if surface is not None and not surface.covers(float(local[h, 0]), float(local[h, 1])):
                continue
            self._held = k
            self._welded = False
            self._min_gap_mm = self._gap_mm(k)
            self.counters.grips += 1
            return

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
        b = self._dev_body.get(device_id)
        if b is None:
            ride = self._ride.get(device_id)
            if ride is not None:
                return ride[0] + self.belt_travel_mm, ride[1], 0.5 * self.devices[device_id].height_mm, ride[2]
            return self._rest[device_id]
        p = self.data.xpos[b] / MM
        rot = self.data.xmat[b].reshape(3, 3)
        return float(p[0]), float(p[1]), float(p[2]), float(math.atan2(rot[1, 0], rot[0, 0]))

    def device_velocity_belt_mm_s(self, device_id: int) -> tuple[float, float, float]:
        """A device's linear velocity in the belt frame, mm/s."""
        adr = self._dev_vadr.get(device_id)
        if adr is None:
            if device_id in self._ride:
                return self.belt_speed_mm_s, 0.0, 0.0
            if device_id in self._rest:
                return 0.0, 0.0, 0.0
            raise KeyError(device_id)
        v = self.data.qvel[adr:adr + 3] / MM
        return float(v[0]), float(v[1]), float(v[2])

    def in_bin(self, device_id: int) -> bool:
        """True if the device's centre lies inside the bin."""
        x, y, z, _ = self.device_pose_belt(device_id)
        return self._bin.contains(x, y, z)

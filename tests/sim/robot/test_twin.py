"""The MuJoCo twin of the robot, belt, devices and bin (issue #8, docs/decisions/0011-robot-twin.md)."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import mujoco
import numpy as np
import pytest

from cell.config.schema import CellConfig, LayoutConfig
from cell.motion.kinematics import DeltaGeometry, forward_kinematics, inverse_kinematics
from cell.sim.robot.mjcf import (
    PLATFORM,
    DeviceBody,
    arm_body,
    bin_box,
    build_mjcf,
    device_body,
    drive_actuator,
    grip_weld,
    random_devices,
    rod_body,
)
from cell.sim.robot.twin import RobotTwin

DT = 0.001  # the controller's cycle
POOLED = [pytest.param(None, id="every-device-a-body"), pytest.param((1300.0, 2600.0), id="pooled")]


def _robot_to_belt(cfg: CellConfig, p: Sequence[float]) -> np.ndarray:
    lay = cfg.layout
    return np.array([p[0] + lay.robot_x_mm, p[1] + lay.robot_y_mm, p[2] - lay.belt_z_robot_mm])


def _move(tw: RobotTwin, geometry: DeltaGeometry, to_robot_mm: Sequence[float], duration_s: float,
          belt_speed_mm_s: float = 0.0, hold_s: float = 0.0) -> None:
    """Drive the platform along a straight line (smooth-step timing) to a robot-frame point, then hold."""
    start = np.array(tw.platform_position_robot_mm())
    goal = np.asarray(to_robot_mm, dtype=float)
    n = max(1, round(duration_s / DT))
    for k in range(n):
        s = (k + 1) / n
        s = s * s * (3.0 - 2.0 * s)
        th = inverse_kinematics(geometry, start + (goal - start) * s).theta_rad
        tw.step(DT, th, belt_speed_mm_s)
    th = inverse_kinematics(geometry, goal).theta_rad
    for _ in range(round(hold_s / DT)):
        tw.step(DT, th, belt_speed_mm_s)


def _device_under_robot(cfg: CellConfig, height_mm: float = 8.0, mass_kg: float = 0.3) -> DeviceBody:
    return DeviceBody(7, 140.0, 70.0, height_mm, mass_kg, cfg.layout.robot_x_mm, cfg.layout.robot_y_mm, 0.3)


def test_generated_mjcf_compiles_with_arms_parallelograms_belt_bin_and_one_inactive_weld_per_device(
        cfg: CellConfig) -> None:
    devices = random_devices(cfg, 5, seed=3)
    model = mujoco.MjModel.from_xml_string(build_mjcf(cfg, devices))
    assert model.nu == 3
    assert [model.actuator(drive_actuator(i)).trntype for i in range(3)] == [mujoco.mjtTrn.mjTRN_JOINT] * 3
    types = list(model.eq_type)
    assert types.count(mujoco.mjtEq.mjEQ_CONNECT) == 6  # two rods per arm
    assert types.count(mujoco.mjtEq.mjEQ_WELD) == len(devices)
    for d in devices:
        assert not model.eq_active0[model.equality(grip_weld(d.device_id)).id]
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    # Written at the home pose with every loop closed.
    assert np.abs(data.efc_pos[:data.ne]).max() < 1e-8


def test_platform_held_at_theta_settles_at_motion_forward_kinematics_within_1mm_and_level_within_half_degree(
        cfg: CellConfig, geometry: DeltaGeometry) -> None:
    tw = RobotTwin(cfg)
    points = [(0.0, 0.0, -780.0), (150.0, 100.0, -840.0), (-250.0, 150.0, -720.0), (120.0, -260.0, -830.0),
              (0.0, -500.0, -780.0), (280.0, 0.0, -800.0)]
    for p in points:
        theta = inverse_kinematics(geometry, np.array(p)).theta_rad
        start = tw.joint_targets_rad
        for k in range(300):
            s = (k + 1) / 300
            tw.step(DT, start + (theta - start) * s * s * (3.0 - 2.0 * s), 0.0)
        for _ in range(200):
            tw.step(DT, theta, 0.0)
        err = np.array(tw.platform_position_robot_mm()) - forward_kinematics(geometry, theta).position_mm
        print(f"{p}: platform − FK(θ) = {np.round(err, 3)} mm, tilt {math.degrees(tw.platform_tilt_rad()):.3f}°")
        assert np.linalg.norm(err) < 1.0
        assert math.degrees(tw.platform_tilt_rad()) < 0.5
    assert tw.counters.instabilities == 0


def test_arm_forearm_and_platform_bodies_carry_table_ii_masses_and_inertias(cfg: CellConfig) -> None:
    model = mujoco.MjModel.from_xml_string(build_mjcf(cfg))
    m = cfg.robot.mass

    def check(name: str, kg: float, inertia: Sequence[float]) -> None:
        b = model.body(name)
        assert b.mass[0] == pytest.approx(kg)
        assert sorted(b.inertia) == pytest.approx(sorted(inertia), abs=1e-12)

    for i in range(3):
        check(arm_body(i), m.arm_kg, m.arm_inertia_kg_m2)
        for side in "ab":
            check(rod_body(i, side), m.forearm_kg, m.forearm_inertia_kg_m2)
            check(f"elbow{i}{side}", m.elbow_kg, m.elbow_inertia_kg_m2)
            check(f"wrist{i}{side}", m.elbow_kg, m.elbow_inertia_kg_m2)
    check(PLATFORM, m.end_effector_kg, m.end_effector_inertia_kg_m2)
    check("base", m.base_kg, m.base_inertia_kg_m2)


def test_servos_are_limited_to_peak_motor_torque_through_the_gearbox_and_carry_the_rotor_inertia(
        cfg: CellConfig) -> None:
    model = mujoco.MjModel.from_xml_string(build_mjcf(cfg))
    d = cfg.robot.drive
    peak = d.gear_efficiency * d.reduction * d.peak_torque_nm
    for i in range(3):
        assert model.actuator(drive_actuator(i)).forcerange == pytest.approx([-peak, peak])
        assert model.dof_armature[model.joint(f"theta{i}").dofadr[0]] == pytest.approx(
            d.rotor_inertia_kg_cm2 * 1e-4 * d.reduction ** 2)


@pytest.mark.parametrize("speed_mm_s", [350.0, 700.0])
def test_device_on_the_moving_belt_travels_at_the_belt_speed_within_2_percent(cfg: CellConfig,
                                                                             speed_mm_s: float) -> None:
    dev = DeviceBody(1, 150.0, 80.0, 10.0, 0.4, -300.0, 200.0, 0.5)
    tw = RobotTwin(cfg, [dev])
    for _ in range(200):  # from rest: friction takes it up to speed
        tw.step(DT, (0.0, 0.0, 0.0), speed_mm_s)
    x0 = tw.device_pose_belt(1)[0]
    travel0 = tw.belt_travel_mm
    for _ in range(1000):
        tw.step(DT, (0.0, 0.0, 0.0), speed_mm_s)
    moved = tw.device_pose_belt(1)[0] - x0
    assert tw.belt_travel_mm - travel0 == pytest.approx(speed_mm_s * 1.0)
    assert moved == pytest.approx(speed_mm_s * 1.0, rel=0.02)
    _, y, z, yaw = tw.device_pose_belt(1)
    assert abs(y - 200.0) < 1.0 and abs(yaw - 0.5) < 0.01 and abs(z - 5.0) < 1.0


def test_belt_started_moving_carries_devices_without_slip(cfg: CellConfig) -> None:
    tw = RobotTwin(cfg, [DeviceBody(1, 150.0, 80.0, 10.0, 0.4, 100.0, 300.0)], initial_belt_speed_mm_s=350.0)
    for _ in range(500):
        tw.step(DT, (0.0, 0.0, 0.0), 350.0)
    assert tw.device_pose_belt(1)[0] - 100.0 == pytest.approx(0.5 * 350.0, abs=1.0)


def _grip(tw: RobotTwin, geometry: DeltaGeometry, dev: DeviceBody) -> None:
    cfg = tw.cfg
    lay = cfg.layout
    top_robot_z = lay.belt_z_robot_mm + dev.height_mm
    at = (dev.x_mm - lay.robot_x_mm, dev.y_mm - lay.robot_y_mm)
    _move(tw, geometry, (*at, top_robot_z + 30.0), 0.4, hold_s=0.05)
    tw.set_valve(True)
    assert not tw.vacuum_ok  # 30 mm above: nothing seals yet
    _move(tw, geometry, (*at, lay.belt_z_robot_mm + cfg.pick.grip_height_mm), 0.15, hold_s=0.05)


@pytest.mark.parametrize("zone", POOLED)
def test_cup_brought_onto_a_device_with_the_valve_on_holds_it_and_lifts_it_within_1mm_of_the_cup(
        cfg: CellConfig, geometry: DeltaGeometry, zone: tuple[float, float] | None) -> None:
    dev = _device_under_robot(cfg)
    tw = RobotTwin(cfg, [dev], live_zone_x_mm=zone)
    _grip(tw, geometry, dev)
    assert tw.vacuum_ok and tw.held_device == dev.device_id
    cup0 = np.array(tw.cup_position_belt_mm())
    pose0 = np.array(tw.device_pose_belt(dev.device_id)[:3])
    offset0 = pose0 - cup0
    assert pose0[2] == pytest.approx(0.5 * dev.height_mm, abs=1.0)  # the press did not drive it into the belt
    lay = cfg.layout
    worst = 0.0
    for target in [(0.0, 0.0, -760.0), (150.0, -200.0, -760.0), (0.0, -500.0, -780.0)]:
        n = 300
        start = np.array(tw.platform_position_robot_mm())
        for k in range(n):
            s = (k + 1) / n
            s = s * s * (3.0 - 2.0 * s)
            tw.step(DT, inverse_kinematics(geometry, start + (np.array(target) - start) * s).theta_rad, 0.0)
            off = np.array(tw.device_pose_belt(dev.device_id)[:3]) - np.array(tw.cup_position_belt_mm())
            worst = max(worst, float(np.linalg.norm(off - offset0)))
    print(f"held device's largest deviation from its grip offset while carried: {worst:.3f} mm")
    assert worst < 1.0
    assert tw.device_pose_belt(dev.device_id)[2] > 60.0  # lifted off the belt
    assert abs(tw.cup_position_belt_mm()[1] - (lay.robot_y_mm - 500.0)) < 1.0


@pytest.mark.parametrize("zone", POOLED)
def test_cup_tracking_a_device_on_the_moving_belt_grips_it_and_lifts_it_off(
        cfg: CellConfig, geometry: DeltaGeometry, zone: tuple[float, float] | None) -> None:
    lay = cfg.layout
    speed = cfg.belt.speed_mm_s
    dev = DeviceBody(3, 150.0, 80.0, 8.0, 0.4, lay.robot_x_mm - 250.0, lay.robot_y_mm + 100.0, -0.4)
    tw = RobotTwin(cfg, [dev], initial_belt_speed_mm_s=speed, live_zone_x_mm=zone)

    def over_device(dz_mm: float) -> np.ndarray:  # predicted from belt travel, as the controller does
        return np.array([dev.x_mm + tw.belt_travel_mm - lay.robot_x_mm, dev.y_mm - lay.robot_y_mm,
                         lay.belt_z_robot_mm + dev.height_mm + dz_mm])

    # Approach ahead of the device, then track it while descending, press, and lift while tracking.
    _move(tw, geometry, over_device(30.0) + np.array([speed * 0.3, 0.0, 0.0]), 0.3, speed)
    tw.set_valve(True)
    profile = [(0.15, 30.0, -2.0), (0.05, -2.0, -2.0), (0.2, -2.0, 60.0)]
    for duration, z0, z1 in profile:
        n = round(duration / DT)
        for k in range(n):
            s = (k + 1) / n
            th = inverse_kinematics(geometry, over_device(z0 + (z1 - z0) * s * s * (3 - 2 * s))).theta_rad
            tw.step(DT, th, speed)
    assert tw.held_device == dev.device_id and tw.vacuum_ok
    x, y, z, _ = tw.device_pose_belt(dev.device_id)
    cx, cy, _ = tw.cup_position_belt_mm()
    assert z > 50.0  # off the belt
    assert math.hypot(x - cx, y - cy) < 2.0  # gripped where the prediction put it
    assert tw.counters.seals_lost == 0


def test_valve_off_releases_the_device_and_it_falls(cfg: CellConfig, geometry: DeltaGeometry) -> None:
    dev = _device_under_robot(cfg)
    tw = RobotTwin(cfg, [dev])
    _grip(tw, geometry, dev)
    _move(tw, geometry, (0.0, 0.0, -740.0), 0.3, hold_s=0.05)
    z_held = tw.device_pose_belt(dev.device_id)[2]
    assert z_held > 100.0
    tw.set_valve(False)
    assert not tw.vacuum_ok and tw.held_device is None
    for _ in range(100):
        tw.step(DT, tw.joint_targets_rad, 0.0)
    z_after = tw.device_pose_belt(dev.device_id)[2]
    assert z_after < z_held - 0.5 * 9.81 * 0.1 ** 2 * 1000 * 0.8  # free fall for 0.1 s, within 20 %
    for _ in range(900):
        tw.step(DT, tw.joint_targets_rad, 0.0)
    assert tw.device_pose_belt(dev.device_id)[2] == pytest.approx(0.5 * dev.height_mm, abs=1.0)  # on the belt
    assert not tw.in_bin(dev.device_id)


@pytest.mark.parametrize("zone", POOLED)
def test_device_released_above_the_bin_ends_in_the_bin(cfg: CellConfig, geometry: DeltaGeometry,
                                                       zone: tuple[float, float] | None) -> None:
    dev = _device_under_robot(cfg)
    other = DeviceBody(8, 120.0, 60.0, 8.0, 0.2, cfg.layout.robot_x_mm + 250.0, 600.0)
    tw = RobotTwin(cfg, [dev, other], live_zone_x_mm=zone)
    _grip(tw, geometry, dev)
    _move(tw, geometry, (0.0, 0.0, -760.0), 0.2)
    _move(tw, geometry, cfg.layout.bin_robot_mm, 0.5, hold_s=0.05)
    assert tw.held_device == dev.device_id
    tw.set_valve(False)
    for _ in range(1000):
        tw.step(DT, tw.joint_targets_rad, 0.0)
    x, y, z, _ = tw.device_pose_belt(dev.device_id)
    box = bin_box(cfg)
    print(f"device at ({x:.0f}, {y:.0f}, {z:.0f}) mm; bin x {box.x_mm}, y {box.y_mm}, z {box.z_mm}")
    assert tw.in_bin(dev.device_id)
    assert z == pytest.approx(box.z_mm[0] + 0.5 * dev.height_mm, abs=2.0)  # lying on the bin's floor
    assert not tw.in_bin(other.device_id)


def test_valve_on_away_from_every_device_holds_nothing(cfg: CellConfig, geometry: DeltaGeometry) -> None:
    dev = _device_under_robot(cfg)
    tw = RobotTwin(cfg, [dev])
    tw.set_valve(True)
    _move(tw, geometry, (200.0, 150.0, cfg.layout.belt_z_robot_mm + cfg.pick.grip_height_mm), 0.4, hold_s=0.05)
    assert not tw.vacuum_ok and tw.held_device is None


@pytest.mark.parametrize("zone", POOLED)
def test_a_cup_brought_down_where_a_device_lies_on_another_lifts_the_one_on_top(
        cfg: CellConfig, geometry: DeltaGeometry, zone: tuple[float, float] | None) -> None:
    # Device 2 was laid partly on device 1 (the scene's overlap): its box stands as high as both, so the cup
    # meets its face first where it covers device 1; where device 1 lies bare the cup seals on device 1.
    from cell.run.twin import stacked_heights_mm
    from cell.sim.plant import DeviceTruth

    lay = cfg.layout
    x, y = lay.robot_x_mm, lay.robot_y_mm
    under = DeviceTruth(1, "phone", True, 140.0, 70.0, 8.0, 0.3, x, y, 0.0)
    top = DeviceTruth(2, "remote", False, 120.0, 60.0, 5.0, 0.1, x - 100.0, y, 0.0, lies_on=1)
    heights = stacked_heights_mm([under, top])
    assert heights == {1: 8.0, 2: 13.0}
    bodies = [DeviceBody(d.device_id, d.length_mm, d.width_mm, heights[d.device_id], d.mass_kg, d.start_x_mm,
                         d.y_mm) for d in (under, top)]
    for at_x_mm, held in ((-55.0, 2), (30.0, 1)):  # over both (robot frame), over device 1 alone
        tw = RobotTwin(cfg, bodies, live_zone_x_mm=zone)
        _move(tw, geometry, (at_x_mm, 0.0, lay.belt_z_robot_mm + 45.0), 0.4, hold_s=0.05)
        tw.set_valve(True)
        _move(tw, geometry, (at_x_mm, 0.0, lay.belt_z_robot_mm + cfg.pick.grip_height_mm), 0.2, hold_s=0.05)
        assert tw.vacuum_ok and tw.held_device == held, (at_x_mm, tw.held_device)


def test_the_surface_of_a_scene_device_in_its_box_frame_is_where_the_scene_has_its_parts() -> None:
    # The box frame runs against the device frame along x (the belt frame's x runs against the scene's s):
    # the plant's Surface, read at belt-frame points through the box's pose, against the scene's own mask.
    from cell.sim.plant import devices_from_scene
    from cell.sim.xray.scene import Layout, random_scene

    scene = random_scene(23, 12, Layout(belt_width_mm=800.0), kinds=["cable", "bracket", "charger", "phone"])
    rng = np.random.default_rng(0)
    for placed, dev in zip(scene.devices, devices_from_scene(scene), strict=True):
        assert dev.surface is not None
        half = 0.5 * math.hypot(dev.length_mm, dev.width_mm)
        x = dev.start_x_mm + rng.uniform(-half, half, 400)  # belt frame at travel 0: x = −s
        y = dev.y_mm + rng.uniform(-half, half, 400)
        c, s = math.cos(dev.angle_rad), math.sin(dev.angle_rad)
        u, v = c * (x - dev.start_x_mm) + s * (y - dev.y_mm), -s * (x - dev.start_x_mm) + c * (y - dev.y_mm)
        twin = np.array([dev.surface.covers(float(a), float(b)) for a, b in zip(u, v, strict=True)])
        truth = np.array([placed.mask(np.array([-xi]), np.array([yi]))[0, 0] for xi, yi in zip(x, y, strict=True)])
        assert truth.any()
        assert np.mean(twin == truth) >= 0.97, (dev.kind, np.mean(twin == truth))


@pytest.mark.parametrize("zone", POOLED)
def test_the_cup_seals_only_where_a_part_of_the_device_lies_under_it(
        cfg: CellConfig, geometry: DeltaGeometry, zone: tuple[float, float] | None) -> None:
    # An L-shaped device fills half its box: within the box's face but off its parts the cup finds nothing.
    from cell.sim.robot.mjcf import Surface

    lay = cfg.layout
    cells = np.zeros((70, 35), dtype=np.bool_)
    cells[:35, :] = True  # the box's half at negative x (2 mm cells from −69 mm)
    dev = DeviceBody(7, 140.0, 70.0, 8.0, 0.3, lay.robot_x_mm, lay.robot_y_mm,
                     surface=Surface(cells, (-69.0, -34.0), 2.0))
    for at_x_mm, held in ((40.0, None), (-40.0, 7)):
        tw = RobotTwin(cfg, [dev], live_zone_x_mm=zone)
        _move(tw, geometry, (at_x_mm, 0.0, lay.belt_z_robot_mm + 40.0), 0.4, hold_s=0.05)
        tw.set_valve(True)
        _move(tw, geometry, (at_x_mm, 0.0, lay.belt_z_robot_mm + cfg.pick.grip_height_mm), 0.2, hold_s=0.05)
        assert tw.held_device == held and tw.vacuum_ok == (held is not None), at_x_mm


def test_a_device_the_cup_cannot_seal_on_is_not_held(cfg: CellConfig, geometry: DeltaGeometry) -> None:
    dev = DeviceBody(7, 140.0, 70.0, 8.0, 0.3, cfg.layout.robot_x_mm, cfg.layout.robot_y_mm, sealable=False)
    tw = RobotTwin(cfg, [dev])
    _grip(tw, geometry, dev)
    assert not tw.vacuum_ok and tw.held_device is None


def test_step_with_nan_or_odd_input_does_not_raise_holds_the_last_target_and_counts_it(
        cfg: CellConfig) -> None:
    tw = RobotTwin(cfg, [DeviceBody(1, 100.0, 50.0, 8.0, 0.2, 500.0, 400.0)])
    tw.step(DT, (0.1, 0.2, 0.3), 350.0)
    tw.step(DT, (math.nan, 0.25, math.inf), 350.0)
    assert tw.joint_targets_rad == pytest.approx([0.1, 0.25, 0.3])
    assert tw.counters.bad_targets == 1
    tw.step(math.nan, (0.1, 0.2, 0.3), 350.0)
    tw.step(-1.0, (0.1, 0.2, 0.3), 350.0)
    tw.step(DT, (0.1, 0.2, 0.3), math.nan)
    tw.step(DT, "garbage", 350.0)  # type: ignore[arg-type]
    assert tw.counters.bad_steps == 3 and tw.counters.bad_targets == 2
    assert tw.time_s == pytest.approx(4 * DT)
    for _ in range(300):
        tw.step(DT, (0.1, 0.2, 0.3), 350.0)
    assert np.all(np.isfinite(tw.joint_angles_rad))
    assert tw.joint_angles_rad == pytest.approx([0.1, 0.2, 0.3], abs=2e-3)


def test_step_advances_exactly_dt_in_sub_steps(cfg: CellConfig) -> None:
    tw = RobotTwin(cfg, timestep_s=0.0005)
    for _ in range(7):
        tw.step(0.00125, (0.0, 0.0, 0.0), 350.0)
    assert tw.data.time == pytest.approx(7 * 0.00125)
    assert tw.time_s == pytest.approx(7 * 0.00125)
    assert tw.belt_travel_mm == pytest.approx(350.0 * 7 * 0.00125)


def test_bin_drop_point_over_the_belt_is_refused(cfg: CellConfig) -> None:
    over = CellConfig(layout=LayoutConfig(bin_robot_mm=(0.0, 100.0, -780.0)))
    with pytest.raises(ValueError, match="over the belt"):
        build_mjcf(over)
    assert cfg.layout.bin_robot_mm[1] < 0


def test_device_bodies_start_where_the_list_puts_them_upstream_included(cfg: CellConfig) -> None:
    devices = random_devices(cfg, 4, seed=1)
    assert min(d.x_mm for d in devices) < 0.0
    tw = RobotTwin(cfg, devices)
    model = tw.model
    for d in devices:
        x, y, z, yaw = tw.device_pose_belt(d.device_id)
        assert (x, y, z) == pytest.approx((d.x_mm, d.y_mm, 0.5 * d.height_mm))
        assert math.cos(yaw - d.angle_rad) == pytest.approx(1.0)
        assert model.body(device_body(d.device_id)).mass[0] == pytest.approx(d.mass_kg)
    for _ in range(300):
        tw.step(DT, (0.0, 0.0, 0.0), 0.0)
    for d in devices:  # resting on the belt surface, upstream of the scan line too
        assert tw.device_pose_belt(d.device_id)[2] == pytest.approx(0.5 * d.height_mm, abs=0.5)


def test_twin_speed_with_20_devices_is_measured_against_real_time(cfg: CellConfig,
                                                                 geometry: DeltaGeometry) -> None:
    """Prints how many times faster than real time the twin runs; asserts nothing timed (shared machine)."""
    tw = RobotTwin(cfg, random_devices(cfg, 20, seed=2), initial_belt_speed_mm_s=350.0)
    home = np.array(tw.platform_position_robot_mm())
    sim_s = 2.0
    t = np.arange(round(sim_s / DT)) * DT
    path = home + np.stack([100.0 * np.sin(2 * np.pi * t), 0.0 * t, -50.0 * (1 - np.cos(2 * np.pi * t))], axis=-1)
    targets = inverse_kinematics(geometry, path).theta_rad  # planned ahead, as the controller does
    t0, c0 = time.perf_counter(), time.process_time()
    for th in targets:
        tw.step(DT, th, 350.0)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(f"twin with 20 devices: {sim_s:.1f} s simulated in {wall:.2f} s wall = {sim_s / wall:.1f}× real time "
          f"({cpu:.2f} s of CPU = {sim_s / cpu:.1f}×; the wall figure drops when the cores are shared)")
    assert tw.time_s == pytest.approx(sim_s)
    assert tw.counters.instabilities == 0


def test_a_pooled_twin_makes_bodies_only_near_the_robot_and_every_other_device_rides_the_belt_exactly(
        cfg: CellConfig) -> None:
    zone = (1300.0, 2600.0)
    devices = [DeviceBody(k + 1, 150.0, 70.0, 8.0, 0.3, -300.0 * k, 200.0 + 40.0 * (k % 5), 0.2 * k)
               for k in range(40)]
    tw = RobotTwin(cfg, devices, initial_belt_speed_mm_s=350.0, live_zone_x_mm=zone)
    assert len(tw._slot_body) <= 12  # a 1.3 m zone holds 6 devices 300 mm apart, plus the reserve
    most = 0
    for _ in range(8000):  # 2.8 m of belt: devices enter the zone and leave it downstream
        tw.step(DT, tw.joint_targets_rad, 350.0)
        most = max(most, tw.bodies_in_use)
    assert 3 <= most <= len(tw._slot_body) and tw.counters.pool_full == 0
    for d in devices:
        x, y, z, _ = tw.device_pose_belt(d.device_id)
        assert x == pytest.approx(d.x_mm + tw.belt_travel_mm, abs=1.0)  # bodies and riders alike
        assert y == pytest.approx(d.y_mm, abs=0.5) and z == pytest.approx(4.0, abs=0.5)
        inside = zone[0] - 80.0 <= x <= zone[1] + 80.0
        if not (zone[0] + 80.0 <= x <= zone[1] - 80.0 or inside):
            assert d.device_id not in tw._dev_slot  # far from the robot: no body


def test_a_device_entering_the_pooled_twin_while_the_cup_holds_another_leaves_the_grip_as_it_was(
        cfg: CellConfig, geometry: DeltaGeometry) -> None:
    dev = _device_under_robot(cfg)
    coming = DeviceBody(9, 120.0, 60.0, 8.0, 0.5, 1200.0, 300.0)  # reaches the zone after 0.1 s of belt
    tw = RobotTwin(cfg, [dev, coming], live_zone_x_mm=(1300.0, 2600.0))
    _grip(tw, geometry, dev)
    _move(tw, geometry, (0.0, 0.0, -740.0), 0.2)
    offset0 = np.array(tw.device_pose_belt(dev.device_id)[:3]) - np.array(tw.cup_position_belt_mm())
    assert coming.device_id not in tw._dev_slot
    for _ in range(400):
        tw.step(DT, tw.joint_targets_rad, 350.0)
    assert coming.device_id in tw._dev_slot
    offset = np.array(tw.device_pose_belt(dev.device_id)[:3]) - np.array(tw.cup_position_belt_mm())
    assert np.linalg.norm(offset - offset0) < 1.0 and tw.held_device == dev.device_id


def test_a_device_stacked_on_another_leaves_the_pooled_twin_with_it_and_rides_on(cfg: CellConfig) -> None:
    below = DeviceBody(1, 160.0, 80.0, 10.0, 0.4, 2400.0, 300.0)
    above = DeviceBody(2, 100.0, 50.0, 6.0, 0.1, 2400.0, 300.0)
    tw = RobotTwin(cfg, [below, above], initial_belt_speed_mm_s=350.0, live_zone_x_mm=(1300.0, 2600.0))
    q = tw._slot_qadr[tw._dev_slot[above.device_id]]
    tw.data.qpos[q + 2] = (below.height_mm + 0.5 * above.height_mm + 0.5) * 1e-3  # lying on the other one
    for _ in range(1500):  # 0.5 m: both carried out of the zone
        tw.step(DT, tw.joint_targets_rad, 350.0)
    assert tw.bodies_in_use == 0  # neither holds a slot (the stacked one used to, for good)
    x, y, _z, _ = tw.device_pose_belt(above.device_id)
    assert x == pytest.approx(2400.0 + tw.belt_travel_mm, abs=5.0) and y == pytest.approx(300.0, abs=5.0)

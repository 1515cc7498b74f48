"""Frozen dataclasses for every setting of the cell.

Each field carries its unit in its name where it could be misread (``speed_mm_s``, ``period_ns``) and, in
its metadata, the range a valid value lies in and a one-line description. The defaults are the seed
paper's numbers (DESIGN.md §5) and the drive facts of DESIGN.md §7; ``cell/config/default.toml`` holds
the same numbers as a file an integrator can copy and edit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any


def setting(default: Any, lo: float | None = None, hi: float | None = None, doc: str = "",
            *, lo_open: bool = False, length: int | None = None, choices: tuple[str, ...] = ()) -> Any:
    """A dataclass field with its valid range, description and (for tuples) required length."""
    meta = {"lo": lo, "hi": hi, "doc": doc, "lo_open": lo_open, "length": length, "choices": choices}
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class BeltConfig:
    """The conveyor: speed, width, length and its rotary encoder."""

    speed_mm_s: float = setting(350.0, 0.0, 2000.0, "nominal belt speed", lo_open=True)
    width_mm: float = setting(800.0, 100.0, 3000.0, "usable belt width, equal to the detector's active width")
    length_mm: float = setting(4000.0, 500.0, 50000.0, "belt length from the scan line to the belt's end")
    encoder_counts_per_mm: float = setting(10.0, 0.01, 10000.0, "belt encoder counts per mm of travel",
                                           lo_open=True)
    dirt_per_m2: float = setting(0.0, 0.0, 100000.0, "twin: dust, metal fragments and tape residue on the belt, "
                                 "marks per square metre (0: a clean belt)")
    scratches_per_m2: float = setting(0.0, 0.0, 10000.0, "twin: grooves scraped into the belt, per square metre")


@dataclass(frozen=True)
class DetectorConfig:
    """The dual-energy photon-counting line scanner and its source."""

    active_width_mm: float = setting(800.0, 10.0, 3000.0, "active width across the belt")
    native_pixel_mm: float = setting(0.1, 0.01, 5.0, "native pixel pitch (8000 px over 800 mm)")
    line_rate_hz: float = setting(3500.0, 1.0, 100000.0, "lines per second")
    binning: int = setting(4, 1, 16, "square binning applied before the models (4 -> 0.4 mm/px)")
    te_threshold_kev: float = setting(10.0, 1.0, 200.0, "total-energy counting threshold")
    he_threshold_kev: float = setting(60.0, 1.0, 200.0, "high-energy counting threshold")
    tube_voltage_kv: float = setting(160.0, 20.0, 450.0, "X-ray tube voltage")
    tube_power_w: float = setting(200.0, 1.0, 5000.0, "X-ray tube power")
    window_length_mm: float = setting(350.0, 10.0, 5000.0, "belt travel per analysis window "
                                      "(1 s at 0.35 m/s)")
    window_overlap: float = setting(0.5, 0.25, 0.9, "fraction of a chunk of a long run of devices shared with "
                                    "the next chunk (the worker's; dataset windows overlap by half)")
    open_beam_counts_te: float = setting(2000.0, 1.0, 60000.0, "twin: TE counts per native pixel per line, "
                                         "open beam, no belt, while exposure_counts is off (a free level)")
    exposure_counts: bool = setting(False, doc="twin: counts follow the exposure (tube current, line period "
                                    "= pitch / belt speed, distance, pixel area, flux_scale) instead of "
                                    "open_beam_counts_te")
    source_detector_mm: float = setting(1000.0, 100.0, 5000.0, "twin: focal spot to detector distance")
    flux_scale: float = setting(88.2337, 0.001, 1.0e6, "twin: free factor on the geometric exposure (TDI "
                                "rows, a brighter tube); 88.2337 gives open_beam_counts_te's 2000 at "
                                "200 W, 160 kV, 350 mm/s, 1 m", lo_open=True)
    dead_time_ns: float = setting(0.0, 0.0, 10000.0, "twin: dead time of a pixel's counter (0: none)")
    dead_time_model: str = setting("paralyzable", doc="twin: counter dead-time model",
                                   choices=("paralyzable", "non_paralyzable"))
    charge_cloud_um: float = setting(0.0, 0.0, 200.0, "twin: charge-cloud radius that shares a photon "
                                     "near a pixel border with the neighbour (0: no sharing)")
    gain_drift_per_h: float = setting(0.0, 0.0, 1.0, "twin: how fast each pixel's gain leaves its flat field, "
                                      "relative per hour (standard deviation over pixels; 0: no drift)")
    threshold_drift_kev_per_h: float = setting(0.0, 0.0, 20.0, "twin: how fast each pixel's thresholds leave "
                                               "their flat-field values, keV per hour (standard deviation)")
    flat_field_age_h: float = setting(0.0, 0.0, 1000.0, "twin: hours from the flat field to the first line")
    blur_mm: float = setting(0.0, 0.0, 10.0, "twin: standard deviation of the image's blur across the line "
                             "(the focal spot's penumbra, charge spread between pixels; 0: none)")
    fan_beam: bool = setting(False, doc="the source is a point over the belt: the twin renders oblique rays "
                             "(magnification and parallax across the belt) and the vision worker corrects "
                             "each job's grip point for them; off: vertical rays, the twin's ideal scanner")
    source_height_mm: float = setting(950.0, 100.0, 5000.0, "focal spot above the belt's top surface "
                                      "(fan beam)")
    beam_centre_mm: float = setting(400.0, -5000.0, 5000.0, "where the central ray meets the belt, across "
                                    "from pixel 0 (fan beam)")

    @property
    def native_pixels(self) -> int:
        """Native pixels across the active width."""
        return round(self.active_width_mm / self.native_pixel_mm)

    @property
    def binned_pixel_mm(self) -> float:
        """Pixel pitch after binning."""
        return self.native_pixel_mm * self.binning

    @property
    def binned_pixels(self) -> int:
        """Pixels across the active width after binning (a binned line's length)."""
        return round(self.active_width_mm / self.binned_pixel_mm)


@dataclass(frozen=True)
class LayoutConfig:
    """Where the robot stands relative to the belt frame B, and where the bin is.

    Belt frame B: x along travel from the scan line, y across from detector pixel 0, z up from the belt.
    Robot frame R: the delta base frame, z up (the platform works at negative z). The robot frame's axes
    are parallel to the belt frame's; ``robot_x_mm``/``robot_y_mm`` place its origin over the belt and
    ``belt_z_robot_mm`` is the belt surface's height in the robot frame.
    """

    robot_x_mm: float = setting(2000.0, 0.0, 50000.0, "robot base origin downstream of the scan line")
    robot_y_mm: float = setting(400.0, -5000.0, 5000.0, "robot base origin across the belt")
    belt_z_robot_mm: float = setting(-850.0, -3000.0, 0.0, "belt surface height in the robot frame")
    bin_robot_mm: tuple[float, float, float] = setting((0.0, -500.0, -780.0), -3000.0, 3000.0,
                                                       "drop point above the bin, robot frame", length=3)
    home_robot_mm: tuple[float, float, float] = setting((0.0, 0.0, -780.0), -3000.0, 3000.0,
                                                        "rest point of the platform, robot frame", length=3)
    pick_window_x_mm: tuple[float, float] = setting((-300.0, 300.0), -3000.0, 3000.0,
                                                    "robot-frame x range in which a grip may happen",
                                                    length=2)


@dataclass(frozen=True)
class RobotPlacement:
    """One robot of a line of several on one belt (``[[line.robots]]``): where its base's origin stands over
    the belt (belt frame) and where its bin is (its own robot frame). Its other settings are ``[layout]``'s
    (heights, home, pick window, all in its own frame) and ``[robot]``'s."""

    x_mm: float = setting(2000.0, 0.0, 50000.0, "robot base origin downstream of the scan line")
    y_mm: float = setting(400.0, -5000.0, 5000.0, "robot base origin across the belt")
    bin_robot_mm: tuple[float, float, float] = setting((0.0, -500.0, -780.0), -3000.0, 3000.0,
                                                       "drop point above this robot's bin, its robot frame",
                                                       length=3)


@dataclass(frozen=True)
class LineConfig:
    """Several robots along one belt (docs/decisions/0029-robot-line.md).

    ``robots`` lists them upstream first; empty (the default), the cell has the one robot ``[layout]`` places.
    Robot k drives the k-th three drives and the k-th I/O terminal of ``[ethercat] chain`` (chain order);
    the belt encoder is shared. ``clearance_mm`` is what a robot's working volume reaches beyond the path of
    its cup (the platform and the device it carries): the start-up check refuses a line whose robots' volumes
    or bins could meet.
    """

    robots: tuple[RobotPlacement, ...] = ()
    clearance_mm: float = setting(150.0, 0.0, 2000.0, "how far a robot's working volume reaches beyond its "
                                  "cup's path (platform, carried device): no two robots' volumes may meet")


@dataclass(frozen=True)
class RobotGeometryConfig:
    """The delta robot's dimensions in the paper's notation (Table II).

    R: base joint radius, r: platform joint radius, l: upper arm, L: forearm. The arms stand at the angles
    ``arm_angles_deg`` about the base z axis (the paper's γ_i).
    """

    base_radius_mm: float = setting(150.0, 1.0, 3000.0, "R, base centre to the arm's pivot")
    platform_radius_mm: float = setting(54.0, 0.0, 3000.0, "r, platform centre to the forearm's joint")
    arm_length_mm: float = setting(260.0, 1.0, 3000.0, "l, upper (driven) arm")
    forearm_length_mm: float = setting(820.0, 1.0, 5000.0, "L, forearm (parallelogram)")
    arm_angles_deg: tuple[float, float, float] = setting((0.0, 120.0, 240.0), -360.0, 360.0,
                                                         "γ_i, each arm's direction about base z", length=3)
    max_jacobian_condition: float = setting(25.0, 1.0, 1.0e6, "largest condition number of the Jacobian "
                                            "accepted as far enough from a singularity")


@dataclass(frozen=True)
class MassConfig:
    """Mass properties of the paper's Table II (kg, kg·m², principal axes of each body)."""

    base_kg: float = setting(13.74, 0.0, 1000.0)
    arm_kg: float = setting(0.44, 0.0, 100.0)
    forearm_kg: float = setting(0.2, 0.0, 100.0)
    elbow_kg: float = setting(0.05, 0.0, 100.0, "one elbow/wrist joint")
    end_effector_kg: float = setting(0.51, 0.0, 100.0, "platform with the suction cup")
    payload_kg: float = setting(0.6, 0.0, 50.0, "heaviest device the gripper is rated for")
    base_inertia_kg_m2: tuple[float, float, float] = setting((0.0018120034, 0.0, 0.0018120034), 0.0, 100.0,
                                                             length=3)
    arm_inertia_kg_m2: tuple[float, float, float] = setting((0.0001447401, 0.015154084, 0.0152228384), 0.0,
                                                            100.0, length=3)
    forearm_inertia_kg_m2: tuple[float, float, float] = setting((0.016870159, 0.0000088926, 0.0168698215),
                                                                0.0, 100.0, length=3)
    elbow_inertia_kg_m2: tuple[float, float, float] = setting((0.0000365556, 0.0000019483, 0.0000364106),
                                                              0.0, 100.0, length=3)
    end_effector_inertia_kg_m2: tuple[float, float, float] = setting((0.0000679006, 0.0, 0.0000679006),
                                                                     0.0, 100.0, length=3)


@dataclass(frozen=True)
class DriveConfig:
    """The servo drive, motor and gearbox of one arm (Leadshine EL7-EC400F + ELM2 400 W, 25:1).

    ``counts_per_motor_rev`` and ``max_motor_speed_rpm`` are what a real EL7 reports in 0x608F and
    0x6080; the bring-up reads them from the drive and refuses to run if they disagree with this file.
    The motor's datasheet figures feed :func:`cell.config.limits.derive_joint_limits`.
    """

    reduction: float = setting(25.0, 1.0, 1000.0, "gearbox ratio, motor turns per arm turn")
    gear_efficiency: float = setting(0.9, 0.1, 1.0, "gearbox efficiency")
    counts_per_motor_rev: int = setting(10000, 1, 2**31 - 1, "position counts per motor turn (0x608F)")
    max_motor_speed_rpm: float = setting(6000.0, 1.0, 20000.0, "maximum motor speed (0x6080)")
    rated_motor_speed_rpm: float = setting(3000.0, 1.0, 20000.0, "rated motor speed")
    rated_torque_nm: float = setting(1.27, 0.01, 1000.0, "motor rated torque")
    peak_torque_nm: float = setting(3.81, 0.01, 1000.0, "motor peak torque")
    rotor_inertia_kg_cm2: float = setting(0.56, 0.0, 10000.0, "motor rotor inertia")
    torque_rise_time_s: float = setting(0.02, 0.0001, 1.0, "time the torque demand may take from zero to "
                                        "peak (bounds jerk)", lo_open=True)
    zero_offset_counts: tuple[int, int, int] = setting((0, 0, 0), -(2**31), 2**31 - 1,
                                                       "drive position at θ = 0 of each arm", length=3)
    following_error_window_counts: int = setting(30000, 1, 2**31 - 1, "0x6065 written at bring-up")


@dataclass(frozen=True)
class JointLimitsConfig:
    """Limits of each arm joint (arm side of the gearbox), the ruckig limit vectors.

    The defaults are derived from :class:`DriveConfig` and :class:`MassConfig` by
    :func:`cell.config.limits.derive_joint_limits` (see docs/decisions/0002-joint-limits.md), rounded
    down; an integrator may only lower them.
    """

    velocity_rad_s: float = setting(12.5, 0.0, 100.0, "peak joint speed", lo_open=True)
    acceleration_rad_s2: float = setting(200.0, 0.0, 10000.0, "peak joint acceleration", lo_open=True)
    jerk_rad_s3: float = setting(10000.0, 0.0, 1.0e7, "peak joint jerk", lo_open=True)
    position_min_rad: float = setting(-0.7, -math.pi, math.pi, "upper arm's highest angle (above horizontal "
                                      "is negative)")
    position_max_rad: float = setting(1.9, -math.pi, math.pi, "upper arm's lowest angle")


@dataclass(frozen=True)
class TrajectoryConfig:
    """The Pi-shaped pick path (paper Fig. 4) and how it is timed."""

    lift_mm: float = setting(60.0, 0.0, 500.0, "h, lift above the higher end point")
    alpha: float = setting(0.77, 0.0, 1.0, "curvature factor pulling the intermediate points to their "
                           "median", lo_open=True)
    duration_s: float = setting(1.0, 0.01, 60.0, "t_n, the paper's fixed move time")
    knot_time_exponent: float = setting(1.0 / 3.0, 0.0, 1.0, "segment time share grows as chord length "
                                        "to this power (1 = chord length, 1/3 = jerk-limited)")
    profile: str = setting("quintic", doc="which profile the cell runs",
                           choices=("cubic", "quintic", "ruckig"))
    limit_margin: float = setting(0.9, 0.1, 1.0, "fraction of each joint limit a planned move may use")
    contain_lift: bool = setting(True, doc="lower the intermediate knots so the path never rises above h")
    moving_limit_share: float = setting(0.97, 0.0, 1.0, "a move that meets or leaves the belt is re-timed until "
                                        "its tightest peak reaches this share of the full joint limit (0: the "
                                        "first duration that passes)")


@dataclass(frozen=True)
class PickConfig:
    """The pick cycle: heights, timeouts (in milliseconds, counted in cycles), belt tracking."""

    grip_height_mm: float = setting(6.0, 0.0, 200.0, "cup height above the belt at the grip (into the cup's "
                                    "compliance over a flat device)")
    hover_mm: float = setting(30.0, 1.0, 300.0, "approach ends this far above the grip height (at the search's "
                              "top, as by default, the Pi path's own descent is the whole descent)")
    search_mm: float = setting(30.0, 0.0, 200.0, "the grip feels down from this far above the grip height for a "
                               "taller device's top (vacuum switch), then waits at the grip height")
    search_speed_mm_s: float = setting(140.0, 1.0, 2000.0, "speed of that search (the cup's compliance must take "
                                       "the travel during the vacuum switch's delay)")
    lift_mm: float = setting(0.0, 0.0, 200.0, "after the grip the cup rises this far straight up, tracking the "
                             "belt, before the place move (0: the place move's Pi path lifts from the grip "
                             "itself, the lift blended into it)")
    vacuum_timeout_ms: float = setting(200.0, 1.0, 10000.0, "how long the grip waits for the vacuum switch")
    grip_retries: int = setting(1, 0, 5, "further grip attempts, each pressing a little deeper")
    retry_depth_mm: float = setting(3.0, 0.0, 20.0, "how much deeper each retry presses")
    release_timeout_ms: float = setting(300.0, 1.0, 10000.0, "how long the release waits for the vacuum to go")
    enable_timeout_ms: float = setting(500.0, 1.0, 10000.0, "how long homing waits for the drives to enable")
    belt_velocity_window_ms: float = setting(20.0, 1.0, 1000.0, "encoder window of the belt velocity estimate")
    speed_match_min_s: float = setting(0.1, 0.0, 10.0, "shortest approach over which the belt speed is matched")
    vacuum_alarm_after: int = setting(3, 1, 1000, "this many picks in a row whose vacuum never sealed raise the "
                                      "alarm (a worn cup, a blocked line, no air)")


@dataclass(frozen=True)
class CycleConfig:
    """The cyclic executive."""

    period_ns: int = setting(1_000_000, 250_000, 100_000_000, "cycle period (EL7 accepts >= 250 us)")
    bad_wkc_limit: int = setting(3, 1, 1000, "more consecutive bad working counters than this make a "
                                 "bus fault")
    watchdog_overruns: int = setting(5, 1, 100000, "consecutive update overruns that make a safe stop")
    wake_spin_ns: int = setting(20_000, 0, 1_000_000, "the loop sleeps until this long before each deadline, "
                                "then spins: with the CPUs' wake-up latency held (cpu_wake_latency_us 0) a "
                                "sleep ends 8-25 us late, so 20 us; without it an idle VM CPU wakes up to ~300 us "
                                "late and 100-300 us are needed (decisions 0031, 0040)")
    cpu_wake_latency_us: int = setting(0, -1, 100_000, "while the cycle runs, no CPU may take longer than this "
                                       "to leave its idle state (PM QoS, /dev/cpu_dma_latency, as cyclictest "
                                       "asks): 0 keeps idle CPUs polling, so the bus exchange and the wake-ups "
                                       "are not held up by a halted CPU (a VM's vCPU, a deep C-state; decision "
                                       "0040); -1 leaves the idle states alone")
    planner_priority: int = setting(10, 0, 99, "SCHED_FIFO priority of the motion planner's process (0: "
                                    "ordinary): below the cycle's and the hardware's, above the vision worker; "
                                    "on every CPU (the cycle's only while the cycle sleeps)")

    @property
    def period_s(self) -> float:
        """The period in seconds."""
        return self.period_ns * 1e-9

    @property
    def wake_latency_request_us(self) -> int | None:
        """The PM QoS bound to hold while the cycle runs, or None to leave the CPUs' idle states alone."""
        return None if self.cpu_wake_latency_us < 0 else self.cpu_wake_latency_us


@dataclass(frozen=True)
class EthercatConfig:
    """The EtherCAT network: interface, the chain of slaves by position, and bring-up timing."""

    interface: str = setting("cell-m0", doc="network interface of the master")
    chain: tuple[str, ...] = setting(("el7_drive", "el7_drive", "el7_drive", "dio", "encoder"),
                                     doc="slave kinds by position (el7_drive, dio, encoder)",
                                     choices=("el7_drive", "dio", "encoder"))
    drive_product_code: int = setting(0x10B2, 0, 2**32 - 1, "product code the drives must report")
    priming_cycles: int = setting(10, 1, 10000, "process-data cycles sent in SAFE-OP before OP")
    state_timeout_s: float = setting(3.0, 0.01, 60.0, "how long bring-up waits for each state change")
    watchdog_ms: float = setting(100.0, 1.0, 6000.0, "process-data watchdog written to every slave (0x0420): "
                                 "outputs older than this make the slaves safe")
    valve_output_bit: int = setting(0, 0, 7, "digital output of the suction valve")
    vacuum_input_bit: int = setting(0, 0, 7, "digital input of the vacuum switch")
    valve_feedback_input_bit: int = setting(1, 0, 7, "digital input wired to the valve's coil (read-back)")


@dataclass(frozen=True)
class EndpointConfig:
    """The controller's status/command endpoint for the HMI (the token comes from the environment)."""

    host: str = setting("127.0.0.1", doc="address to bind (loopback: reach it over SSH from elsewhere)")
    port: int = setting(8765, 1, 65535, "TCP port")
    token_env: str = setting("CELL_HMI_TOKEN", doc="environment variable that holds the shared token")


@dataclass(frozen=True)
class VisionConfig:
    """The vision worker: models, fusion of detections with device masks, the queues to the controller."""

    backend: str = setting("onnx", doc="inference backend: onnx (ONNX Runtime) or torch", choices=("onnx", "torch"))
    precision: str = setting("float", doc="the shipped detector's and segmenter's graphs: float, or int8 (static "
                             "quantization calibrated on twin windows; ONNX Runtime only)",
                             choices=("float", "int8"))
    threads: int = setting(2, 1, 64, "intra-op threads of the models")
    score_threshold: float = setting(0.0, 0.0, 1.0, "battery score (verified, where a verifier ships) from which "
                                     "a device becomes a job (0: the shipped models' own)")
    min_device_area_mm2: float = setting(300.0, 0.0, 1e6, "mask blobs smaller than this are not devices")
    battery_tolerance_mm: float = setting(2.0, 0.0, 50.0, "a battery whose centre is this close to a device's "
                                          "mask belongs to it")
    merge_distance_mm: float = setting(15.0, 0.1, 200.0, "two jobs whose belt positions are this close are one "
                                       "device (overlapping windows, a restarted worker)")
    max_device_length_mm: float = setting(700.0, 50.0, 5000.0, "a mask blob still open after this much belt is "
                                          "closed and reported")
    parallax_height_mm: float = setting(8.0, 0.0, 200.0, "with a fan-beam scanner, a job's grip point is "
                                        "corrected for the parallax of a point this high above the belt "
                                        "(about half a device's height)")
    neck_thread_mm: float = setting(2.5, 0.0, 50.0, "a device mask holding a battery is cut at a neck thinner "
                                    "than this half-width (a plug on its cable lying against a power bank: "
                                    "touching devices the segmenter did not part); 0: never")
    neck_depth_mm: float = setting(10.0, 0.0, 100.0, "... and at a neck this much narrower (in half-width) than "
                                   "the pieces on both sides (a watch strap resting on a charger); 0: never")
    neck_core_mm: float = setting(4.0, 0.0, 100.0, "the half-width a piece cut off at a neck has at least, and "
                                  "the body a job's grip point is the centre of: the parts of its mask this "
                                  "wide (a cable lying against it, a charger's prongs, do not pull the grip "
                                  "point); 0: the whole mask")
    body_core_share: float = setting(0.6, 0.0, 1.0, "a job's grip point is the centre of its device's body: "
                                     "the parts of its mask at least this share of its thickest part's "
                                     "half-width wide (and neck_core_mm): a watch's strap stub, cut off at the "
                                     "other lug by the segmenter's contact, does not pull the grip point; 0: "
                                     "neck_core_mm alone")
    waist_depth_mm: float = setting(12.0, 0.0, 200.0, "a device mask holding a battery is cut across a waist: "
                                    "two concavities facing each other, the deeper this deep, that leave two "
                                    "convex pieces (a key fob against a bracket: touching devices the "
                                    "segmenter did not part); 0: never")
    material_calibration: bool = setting(False, doc="the twin's calibration holds a map of its HE and TE "
                                         "attenuations onto the reference scanner's ([detector] defaults of tube "
                                         "voltage and thresholds, which the models were trained around), fitted on "
                                         "its own scan of the step wedge as `cell calibrate wedge` fits a plant's "
                                         "(decisions 0037, 0038); a calibration file's map is always applied")
    flat_tracking_rows: int = setting(2048, 0, 1 << 20, "the flat field follows the detector's drift on the open "
                                      "belt between devices with this time constant, in binned rows (2048 = "
                                      "0.8 m of belt); 0: the calibration's flat only")
    flat_tracking_margin: float = setting(0.06, 0.001, 0.5, "a pixel sees open belt when its neighbourhood reads "
                                          "within this share of the open beam (thinner objects than that "
                                          "leak into the tracked flat)")
    flat_max_age_h: float = setting(24.0, 0.0, 1e5, "`cell vision` warns at start, and the controller raises "
                                    "the alarm \"calibration stale\", while the calibration file's flat field "
                                    "was taken longer ago than this (`cell calibrate show`); 0: never")
    skip_open_belt: bool = setting(True, doc="run the detector and segmenter only on the parts of a window that "
                                   "hold something, with a margin of open belt (most of a belt is empty); "
                                   "false: every window whole")
    open_belt_level: float = setting(2.0, 0.01, 254.0, "a 4 × 4 cell holds something where the mean of its "
                                     "darker channel (HE or TE) reads this many 8-bit levels below open belt "
                                     "(1 level: about 2.4 % attenuation)")
    open_belt_min_cells: int = setting(2, 1, 256, "a 64-pixel block holds something when this many of its 4 × 4 "
                                       "cells do (a bad pixel or a speck of dirt does not)")
    open_belt_margin_px: int = setting(128, 0, 1024, "open belt the models see round what a part holds, binned "
                                       "pixels (rounded up to 64-pixel blocks; the detector's score of a small "
                                       "cell still falls with 64, decision 0032)")
    job_slots: int = setting(256, 4, 65536, "slots of the shared-memory job ring")
    line_slots: int = setting(8192, 1024, 1 << 20, "detector lines the shared-memory line ring holds "
                              "(8192 = 9.4 s at 875 lines/s)")
    heartbeat_ms: float = setting(100.0, 1.0, 10000.0, "how often the worker says it is alive")
    silence_alarm_ms: float = setting(2000.0, 10.0, 600000.0, "the controller calls the worker lost after this "
                                      "long without a heartbeat (devices scanned meanwhile get no decision)")
    link_host: str = setting("127.0.0.1", doc="address the WebSocket job link binds to")
    link_port: int = setting(8766, 1, 65535, "TCP port of the WebSocket job link")
    link_token_env: str = setting("CELL_LINK_TOKEN", doc="environment variable that holds the link's token")


@dataclass(frozen=True)
class LedgerConfig:
    """The device ledger: where its database is and what goes in."""

    url: str = setting("", doc="the ledger's database: empty for ledger.sqlite in the run's directory, a path or "
                       "sqlite:///PATH for another SQLite file, postgresql://USER@HOST/DB for a server shared by "
                       "the plant's cells (the password from PGPASSWORD or ~/.pgpass)")
    cell_name: str = setting("cell-1", doc="this cell's name in the ledger (several cells may share a server)")
    crop_px: int = setting(64, 0, 512, "each decided device's X-ray crop, this many binned pixels square (0: none)")
    commit_every_ms: float = setting(200.0, 10.0, 60000.0, "the writer commits what has come this often")


@dataclass(frozen=True)
class GatewayConfig:
    """`cell gateway opcua`: where the OPC UA server binds and who may command the cell through it."""

    opcua_host: str = setting("127.0.0.1", doc="address the OPC UA server binds to (loopback unless told "
                              "otherwise: the password crosses the network in the clear)")
    opcua_port: int = setting(4840, 1, 65535, "TCP port of the OPC UA server (4840: the registered one)")
    opcua_user: str = setting("operator", doc="the OPC UA user that may call the cell's methods")
    opcua_password_env: str = setting("CELL_OPCUA_PASSWORD", doc="environment variable that holds that user's "
                                      "password (unset: read-only)")


@dataclass(frozen=True)
class RobotConfig:
    """Everything about the robot arm."""

    geometry: RobotGeometryConfig = field(default_factory=RobotGeometryConfig)
    mass: MassConfig = field(default_factory=MassConfig)
    drive: DriveConfig = field(default_factory=DriveConfig)
    limits: JointLimitsConfig = field(default_factory=JointLimitsConfig)


@dataclass(frozen=True)
class CellConfig:
    """The whole cell's configuration; one instance is built at start-up and passed down."""

    belt: BeltConfig = field(default_factory=BeltConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    layout: LayoutConfig = field(default_factory=LayoutConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    cycle: CycleConfig = field(default_factory=CycleConfig)
    pick: PickConfig = field(default_factory=PickConfig)
    ethercat: EthercatConfig = field(default_factory=EthercatConfig)
    endpoint: EndpointConfig = field(default_factory=EndpointConfig)
    vision: VisionConfig = field(default_factory=VisionConfig)
    ledger: LedgerConfig = field(default_factory=LedgerConfig)
    gateway: GatewayConfig = field(default_factory=GatewayConfig)
    line: LineConfig = field(default_factory=LineConfig)

    @property
    def robot_count(self) -> int:
        """How many robots the cell has (1 unless ``[[line.robots]]`` lists several)."""
        return max(1, len(self.line.robots))

    def placements(self) -> tuple[RobotPlacement, ...]:
        """Every robot's placement, upstream first (``[layout]``'s robot when the line lists none)."""
        if self.line.robots:
            return self.line.robots
        lay = self.layout
        return (RobotPlacement(lay.robot_x_mm, lay.robot_y_mm, lay.bin_robot_mm),)

    def for_robot(self, k: int) -> CellConfig:
        """The configuration as robot ``k`` (0 upstream) sees it: ``[layout]`` with its base and its bin, so
        that everything built for one robot (its pick cycle, frames, twin) is built for robot ``k`` unchanged."""
        if not self.line.robots:
            if k != 0:
                raise IndexError(f"robot {k}: the cell has one robot")
            return self
        p = self.line.robots[k]
        return replace(self, layout=replace(self.layout, robot_x_mm=p.x_mm, robot_y_mm=p.y_mm,
                                            bin_robot_mm=p.bin_robot_mm))

"""The pick-cycle state machine (``transitions``), one tick per cycle.

States: homing → idle → approach → track → grip → lift → place → release → idle, plus paused, fault and
e-stop. Every tick the current state's handler looks at the inputs it is given (time, belt tracker,
drive and vacuum state), sets the Cartesian setpoint and the valve, and fires at most one trigger.
Timeouts are counted in cycles; no timer threads. E-stop is reachable from every state, fault from every
state but e-stop; both hold until ``reset``. Every job ends in the ledger: picked, or missed with reason.

Geometry: jobs are in the belt frame; the setpoint is in the robot frame. While tracking, the setpoint's
x is the device's position measured through the encoder, so a belt that slows or stops is followed;
during the approach the difference between that measured position and the one predicted at planning
is blended in smoothly.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from transitions import Machine

from cell.config.schema import CellConfig
from cell.io.links.jobs import Job, JobSource
from cell.motion import (
    BeltTracker,
    Frames,
    JointLimits,
    MotionSettings,
    PlannedMove,
    PlanStatus,
    WorkspaceStatus,
    check_workspace,
    plan_line_move,
    plan_pi_move,
    smoothstep,
    vertical_profile,
)
from cell.states.planner import InlinePlanner, Planner, PlanRequest

STATES = ("homing", "idle", "approach", "track", "grip", "lift", "place", "release", "paused", "fault", "estop")
MOVING = ("homing", "approach", "track", "grip", "lift", "place", "release")

TRANSITIONS: list[dict[str, Any]] = [
    {"trigger": "homed", "source": "homing", "dest": "idle"},
    {"trigger": "begin", "source": "idle", "dest": "approach"},
    {"trigger": "arrived", "source": "approach", "dest": "track"},
    {"trigger": "descended", "source": "track", "dest": "grip"},
    {"trigger": "gripped", "source": "grip", "dest": "lift"},
    {"trigger": "give_up", "source": "grip", "dest": "lift"},
    {"trigger": "lifted", "source": "lift", "dest": "place"},
    {"trigger": "lifted_empty", "source": "lift", "dest": "idle"},
    {"trigger": "placed", "source": "place", "dest": "release"},
    {"trigger": "released", "source": "release", "dest": "idle"},
    {"trigger": "pause", "source": "idle", "dest": "paused"},
    {"trigger": "resume", "source": "paused", "dest": "idle"},
    {"trigger": "fail", "source": [s for s in STATES if s not in ("fault", "estop")], "dest": "fault"},
    {"trigger": "emergency_stop", "source": list(STATES), "dest": "estop"},
    {"trigger": "reset", "source": ["fault", "estop"], "dest": "homing"},
    {"trigger": "rehome", "source": ["idle", "paused"], "dest": "homing"},
]


class Outcome(enum.Enum):
    """How a job ended."""

    PICKED = "picked"
    MISSED = "missed"


class MissReason(enum.Enum):
    """Why a job was not picked."""

    OUT_OF_REACH = "out of reach"
    TOO_CLOSE = "too close to the previous"
    ALREADY_PAST = "already past"
    VACUUM_NEVER_SEALED = "vacuum never sealed"
    SEAL_OUT_OF_REACH = "not sealed before the reach's end"  # a later seal would leave no place move
    GRIP_LOST = "grip lost"
    FAULT = "fault"
    ESTOP = "e-stop"


@dataclass(frozen=True)
class LedgerEntry:
    """One job's end."""

    job_id: int
    device_id: int
    outcome: Outcome
    reason: MissReason | None
    t_ns: int
    grip_error_mm: float | None = None  # cup centre vs measured device centre at the grip


@dataclass
class Inputs:
    """What the machine reads each tick (filled by the controller from the bus)."""

    now_ns: int = 0
    drives_enabled: bool = False
    drives_faulted: bool = False
    position_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)  # platform, from the FK of the actual joints
    vacuum: bool = False
    fault_reason: str = ""
    bus_recovering: bool = False  # the bus supervisor is bringing the bus back: homing waits for it


@dataclass
class Outputs:
    """What the machine commands each tick."""

    enable: bool = False
    quick_stop: bool = False
    fault_reset: bool = False
    setpoint_mm: tuple[float, float, float] | None = None  # None: hold where the drives are
    valve: bool = False


@dataclass
class _Active:
    """The job being picked and its plan."""

    job: Job
    approach: PlannedMove
    predicted_x0_mm: float  # device x (robot frame) at planning time
    planned_count: int  # encoder count at planning time
    speed_mm_s: float
    lag: int = 0  # cycles between the plan's request and the approach's first sample
    k: int = 0
    attempts: int = 0
    wait: int = 0
    empty: bool = False
    empty_reason: MissReason = MissReason.VACUUM_NEVER_SEALED
    place: PlannedMove | None = None
    place_ticket: int = 0
    place_start: tuple[float, float, float] | None = None
    place_correction: tuple[float, float, float] = (0.0, 0.0, 0.0)
    grip_error_mm: float | None = None
    grip_z_mm: float | None = None  # where the vacuum switch closed
    # How late after the grip's start a seal may come (a thin device seals on the retry) so that a place move
    # leaves from where the lift ends: known to hold at ``seal_ok_s``, known to fail at ``seal_fail_s``, refined
    # by bisection in the background while the approach runs (``seal_ticket`` asks about ``seal_ask_s``).
    x_grip_mm: float = 0.0
    seal_ok_s: float = 0.0
    seal_fail_s: float = math.inf
    seal_ticket: int = 0
    seal_ask_s: float = 0.0


@dataclass
class _Planning:
    """An approach asked of the planner and not yet answered."""

    job: Job
    ticket: int
    x0_mm: float
    count: int
    speed_mm_s: float
    requested_ns: int
    approach: PlannedMove | None = None  # answered; then the place move from the pick's nominal end is asked
    x_grip_mm: float = 0.0  # where the grip starts, robot frame
    place_ticket: int = 0


@dataclass
class Counters:
    """For the status snapshot and the run report."""

    jobs_seen: int = 0
    picked: int = 0
    missed: dict[str, int] = field(default_factory=dict)


class PickCycle:
    """The machine and the logic around it; :meth:`tick` once per cycle (see the module docstring)."""

    state: str
    # Triggers, added by ``transitions`` (annotated here for the type checker).
    homed: Callable[[], bool]
    begin: Callable[[], bool]
    arrived: Callable[[], bool]
    descended: Callable[[], bool]
    gripped: Callable[[], bool]
    give_up: Callable[[], bool]
    lifted: Callable[[], bool]
    lifted_empty: Callable[[], bool]
    placed: Callable[[], bool]
    released: Callable[[], bool]
    pause: Callable[[], bool]
    resume: Callable[[], bool]
    fail: Callable[[], bool]
    emergency_stop: Callable[[], bool]
    reset: Callable[[], bool]
    rehome: Callable[[], bool]

    def __init__(self, cfg: CellConfig, jobs: JobSource, tracker: BeltTracker, planner: Planner | None = None) -> None:
        self.cfg = cfg
        self.jobs = jobs
        self.tracker = tracker
        self.planner: Planner = planner if planner is not None else InlinePlanner(cfg)
        self.planning: _Planning | None = None
        self.settings = MotionSettings.from_config(cfg)
        lim = cfg.robot.limits
        self.full_limits = JointLimits.uniform(lim.velocity_rad_s, lim.acceleration_rad_s2, lim.jerk_rad_s3)
        self.frames = Frames.from_config(cfg)
        p = cfg.pick
        self.period_s = cfg.cycle.period_s
        self.grip_z = cfg.layout.belt_z_robot_mm + p.grip_height_mm
        self.hover_z = self.grip_z + p.hover_mm
        self.home = np.asarray(cfg.layout.home_robot_mm, dtype=np.float64)
        self.drop = np.asarray(cfg.layout.bin_robot_mm, dtype=np.float64)
        self.window = cfg.layout.pick_window_x_mm
        mid = np.array([0.0, 0.0, self.grip_z])
        self.search_mm = min(p.search_mm, p.hover_mm)
        self.search_step_mm = p.search_speed_mm_s * self.period_s
        self._t_search = self.search_mm / p.search_speed_mm_s  # the nominal seal: by the end of the search
        self._t_seal_latest = self._t_search + (1 + p.grip_retries) * p.vacuum_timeout_ms * 1e-3
        # hover at the search's top (the default): the approach's own descent ends there, nothing to add
        self.descend_z = (vertical_profile(self.settings, mid + np.array([0.0, 0.0, p.hover_mm]),
                                           -(p.hover_mm - self.search_mm))
                          if p.hover_mm > self.search_mm else np.zeros(1))
        self.lift_z = vertical_profile(self.settings, mid, p.lift_mm) if p.lift_mm > 0 else np.zeros(1)
        self.vacuum_cycles = max(1, round(p.vacuum_timeout_ms * 1e-3 / self.period_s))
        self.release_cycles = max(1, round(p.release_timeout_ms * 1e-3 / self.period_s))
        self.enable_cycles = max(1, round(p.enable_timeout_ms * 1e-3 / self.period_s))
        self.inputs = Inputs()
        self.out = Outputs()
        self.ledger: list[LedgerEntry] = []
        self.pending: list[Job] = []
        self.active: _Active | None = None
        self.counters = Counters()
        self.fault_reason = ""
        self.events: list[tuple[int, str]] = []
        self._home_path: np.ndarray | None = None
        self._home_k = 0
        self._wait = 0
        self._pause_requested = False
        self._reset_requested = False
        self._estop_requested = False
        self._last_setpoint: tuple[float, float, float] | None = None
        self._lanes: dict[int, bool] = {}
        self._homing_via_bin = False
        self._released_at_bin = False
        self.machine = Machine(model=self, states=list(STATES), transitions=TRANSITIONS,
                               initial="homing",
                               auto_transitions=False, after_state_change="_entered")

    # --- operator commands (taken at the next tick) ----------------------------------------------
    def request_pause(self) -> None:
        """Pause when the current pick is done (at idle)."""
        self._pause_requested = True

    def request_resume(self) -> None:
        """Leave pause."""
        self._pause_requested = False
        if self.state == "paused":
            self.resume()

    def request_estop(self) -> None:
        """Stop now, from any state."""
        self._estop_requested = True

    def operator(self, command: str) -> tuple[bool, str]:
        """An operator command (start, stop, pause, resume, estop, reset, home): done, or refused with why."""
        s = self.state
        if command == "estop":
            self.request_estop()
            return True, ""
        if command == "reset":
            if s not in ("fault", "estop"):
                return False, f"nothing to reset: the cell is {s}"
            self.request_reset()
            return True, ""
        if s in ("fault", "estop"):
            return False, f"the cell is in {s}" + (f" ({self.fault_reason})" if self.fault_reason else "") + \
                "; reset first"
        if command in ("start", "resume"):
            if s != "paused" and not self._pause_requested:
                return False, "already running"
            self.request_resume()
            return True, ""
        if command in ("stop", "pause"):
            if s == "paused" or self._pause_requested:
                return False, "already paused"
            self.request_pause()
            busy = s != "idle" or self.planning is not None
            return True, "pauses after the current pick" if busy else ""
        if command == "home":
            if s not in ("idle", "paused"):
                return False, f"can only home from idle or paused, the cell is {s}"
            self._home_path = None
            self.rehome()
            return True, ""
        return False, f"unknown command {command!r}"

    def force_fault(self, reason: str) -> None:
        """Into fault now (the executive's watchdog); the current job is missed with reason "fault"."""
        if self.state not in ("fault", "estop"):
            self._fail(reason)

    def request_reset(self) -> None:
        """Leave fault or e-stop: reset the drives and home again."""
        self._reset_requested = True

    # --- the tick ------------------------------------------------------------------------------
    def tick(self, inputs: Inputs) -> Outputs:
        """Advance one cycle on this cycle's inputs; returns the commands."""
        self.inputs = inputs
        self._take_jobs()
        if self._estop_requested:
            self._estop_requested = False
            if self.state != "estop":
                self._end_active(MissReason.ESTOP)
                self.emergency_stop()
        elif self.state not in ("fault", "estop", "homing") and (inputs.drives_faulted or inputs.fault_reason):
            self._fail(inputs.fault_reason or "a drive faulted")
        elif self.state == "homing" and inputs.fault_reason:
            self._fail(inputs.fault_reason)
        elif self.state == "homing" and inputs.bus_recovering:
            self._wait_for_bus()
            return self.out
        handler = getattr(self, f"_tick_{self.state}")
        handler()
        return self.out

    def _wait_for_bus(self) -> None:
        """Homing after a reset, while the bus comes back: drives held in quick stop, the valve as it is (a
        held device stays held), no timeout counted; homing starts afresh once the bus is back."""
        o = self.out
        o.quick_stop = True
        o.enable = False
        o.fault_reset = False
        o.setpoint_mm = None
        self._wait = 0

    def _fail(self, reason: str) -> None:
        self.fault_reason = reason
        self._end_active(MissReason.FAULT)
        self.fail()

    def _entered(self) -> None:
        self.events.append((self.inputs.now_ns, self.state))
        if len(self.events) > 2000:
            del self.events[:1000]
        self._wait = 0
        if self.state == "estop":
            self._pause_requested = False  # a reset after an e-stop starts afresh

    def _take_jobs(self) -> None:
        while True:
            job = self.jobs.pop()
            if job is None:
                break
            self.counters.jobs_seen += 1
            self.pending.append(job)

    def _record(self, job: Job, outcome: Outcome, reason: MissReason | None, grip_error: float | None = None) -> None:
        self.ledger.append(LedgerEntry(job.job_id, job.device_id, outcome, reason, self.inputs.now_ns, grip_error))
        if outcome is Outcome.PICKED:
            self.counters.picked += 1
        else:
            key = reason.value if reason else "unknown"
            self.counters.missed[key] = self.counters.missed.get(key, 0) + 1

    def _end_active(self, reason: MissReason) -> None:
        if self.active is not None:
            self._record(self.active.job, Outcome.MISSED, reason)
            self.active = None
        if self.planning is not None:
            self._record(self.planning.job, Outcome.MISSED, reason)
            self.planning = None

    def _hold(self) -> None:
        self.out.setpoint_mm = self._last_setpoint

    def _set(self, p: tuple[float, float, float]) -> None:
        self.out.setpoint_mm = p
        self._last_setpoint = p

    # --- device positions ----------------------------------------------------------------------
    def device_x_now(self, job: Job) -> float:
        """The device's centre x in the robot frame, from the belt travel since acquisition."""
        return job.centre_mm[0] + self.tracker.travel_since_mm(job.encoder_count) - self.frames.robot_x_mm

    def device_y(self, job: Job) -> float:
        """The device's centre y in the robot frame."""
        return job.centre_mm[1] - self.frames.robot_y_mm

    # --- states --------------------------------------------------------------------------------
    def _tick_homing(self) -> None:
        """Enable the drives, then go home — by way of the bin when the cup still holds a device (after a
        fault or an e-stop mid-pick), so a battery device is never dropped back on the belt."""
        o = self.out
        o.quick_stop = False
        if self.inputs.vacuum and not self._released_at_bin and self._home_path is None:
            self._homing_via_bin = True  # something is still held: keep it, and take it to the bin first
        o.valve = self._homing_via_bin
        if not self.inputs.drives_enabled:
            # Faulted drives get a reset (a rising edge each try), then everything is enabled.
            o.enable = True
            o.fault_reset = self.inputs.drives_faulted
            o.setpoint_mm = None
            self._wait += 1
            if self._wait > self.enable_cycles:
                self._fail("the drives did not enable" + (" (still in fault)" if self.inputs.drives_faulted else ""))
            return
        o.fault_reset = False
        if self._home_path is None:
            here = np.asarray(self.inputs.position_mm)
            target = self.drop if self._homing_via_bin else self.home
            if np.linalg.norm(here - target) < 0.5:
                self._home_path = target.reshape(1, 3)
            else:
                move = (plan_pi_move(self.settings, here, target) if self._homing_via_bin
                        else plan_line_move(self.settings, here, target))
                if not move.ok or move.profile is None:
                    self._fail(f"cannot plan the homing move: {move.status.value} {move.detail}")
                    return
                self._home_path = move.profile.position_mm
            self._home_k = 0
        p = self._home_path[min(self._home_k, len(self._home_path) - 1)]
        self._set((float(p[0]), float(p[1]), float(p[2])))
        self._home_k += 1
        if self._home_k < len(self._home_path):
            return
        if self._homing_via_bin:
            o.valve = False  # release over the bin, then home
            if self.inputs.vacuum:
                self._wait += 1
                if self._wait > self.release_cycles + self.enable_cycles:
                    self._fail("the vacuum did not release at the bin")
                return
            self._homing_via_bin = False
            self._released_at_bin = True
            self._home_path = None
            return
        self._home_path = None
        self._released_at_bin = False
        self.homed()

    def _tick_idle(self) -> None:
        self.out.enable = True
        self.out.valve = False
        self._hold()
        if self._last_setpoint is None:
            self._set((float(self.home[0]), float(self.home[1]), float(self.home[2])))
        if self.planning is not None:
            self._collect_approach()
            return
        if self._pause_requested:
            self.pause()
            return
        self._choose()

    def _choose(self) -> None:
        """Earliest deadline first over the pending jobs; skip with a reason those that cannot be served."""
        if not self.pending:
            return
        x_max = self.window[1]
        chosen: bool | None = None
        self.pending.sort(key=lambda j: -self.device_x_now(j))  # furthest downstream leaves first
        speed = max(0.0, self.tracker.velocity_mm_s)
        start = np.asarray(self._last_setpoint if self._last_setpoint is not None else self.home)
        keep: list[Job] = []
        for job in self.pending:
            if chosen is not None:
                keep.append(job)
                continue
            x_now = self.device_x_now(job)
            y = self.device_y(job)
            if x_now > x_max:
                self._record(job, Outcome.MISSED, MissReason.ALREADY_PAST)
                continue
            if not self._lane_reachable(y):
                self._record(job, Outcome.MISSED, MissReason.OUT_OF_REACH)
                continue
            # Time to the grip: approach (estimated later exactly) + descend. Wait until the grip would
            # fall inside the window, then plan.
            t_descend = len(self.descend_z) * self.period_s
            guess = 0.35 + t_descend  # a typical approach, refined by the plan below
            if x_now + speed * guess < self.window[0]:
                keep.append(job)
                continue
            hover_now = (x_now, y, self.hover_z)
            start_t = (float(start[0]), float(start[1]), float(start[2]))
            ticket = self.planner.submit(PlanRequest("approach", start_t, hover_now, speed))
            self.planning = _Planning(job, ticket, x_now, self.tracker.count, speed, self.inputs.now_ns)
            chosen = True
        self.pending = keep

    def _collect_approach(self) -> None:
        """The planner's answers for the chosen job: the approach, then the place move from where the pick
        would end (the search down to the grip height and the lift, tracking the belt); start the approach when
        both exist, else record why not."""
        pl = self.planning
        assert pl is not None
        if self.inputs.now_ns - pl.requested_ns > 500_000_000:
            self._fail("the planner did not answer within 0.5 s")
            return
        if pl.approach is None:
            plan = self.planner.poll(pl.ticket)
            if plan is None:
                return
            if not plan.ok:
                self.planning = None
                # Its lane is reachable (checked before planning): a device already in the window that no
                # approach can meet inside the reach was left too late, by the previous pick.
                unreachable = (PlanStatus.UNREACHABLE, PlanStatus.JOINT_LIMIT, PlanStatus.NEAR_SINGULARITY)
                upstream = pl.x0_mm < self.window[0]
                reason = MissReason.OUT_OF_REACH if plan.status in unreachable and upstream else MissReason.TOO_CLOSE
                self._record(pl.job, Outcome.MISSED, reason)
                return
            lag = round((self.inputs.now_ns - pl.requested_ns) * 1e-9 / self.period_s)
            t_descend = len(self.descend_z) * self.period_s
            x_grip = pl.x0_mm + pl.speed_mm_s * ((lag + plan.samples) * self.period_s + t_descend)
            if x_grip > self.window[1]:
                self.planning = None
                self._record(pl.job, Outcome.MISSED, MissReason.TOO_CLOSE)
                return
            pl.approach = plan
            pl.x_grip_mm = x_grip
            pl.place_ticket = self._ask_place(pl.job, x_grip, pl.speed_mm_s, self._t_search)
            return
        place = self.planner.poll(pl.place_ticket)
        if place is None:
            return
        self.planning = None
        if not place.ok:
            # The grip would start inside the window, but the pick would end where no place move leaves from:
            # the device came too late after the previous one.
            self._record(pl.job, Outcome.MISSED, MissReason.TOO_CLOSE)
            return
        lag = round((self.inputs.now_ns - pl.requested_ns) * 1e-9 / self.period_s)
        a = _Active(pl.job, pl.approach, pl.x0_mm, pl.count, pl.speed_mm_s, lag)
        a.x_grip_mm, a.seal_ok_s, a.seal_ask_s = pl.x_grip_mm, self._t_search, self._t_seal_latest
        a.seal_ticket = self._ask_place(a.job, a.x_grip_mm, a.speed_mm_s, a.seal_ask_s)
        self.active = a
        self.begin()

    def _ask_place(self, job: Job, x_grip_mm: float, speed_mm_s: float, t_seal_s: float) -> int:
        """Ask for the place move from where the lift ends after a seal ``t_seal_s`` after the grip's start
        (below the grip height by the retries pressed by then)."""
        p = self.cfg.pick
        wait_s = p.vacuum_timeout_ms * 1e-3
        retries = min(p.grip_retries, max(0, math.ceil((t_seal_s - self._t_search) / wait_s - 1e-9) - 1))
        start = (x_grip_mm + speed_mm_s * (t_seal_s + len(self.lift_z) * self.period_s), self.device_y(job),
                 self.grip_z - retries * p.retry_depth_mm + float(self.lift_z[-1]))
        drop = (float(self.drop[0]), float(self.drop[1]), float(self.drop[2]))
        return self.planner.submit(PlanRequest("place", start, drop, speed_mm_s))

    def _refine_seal_deadline(self, ask_more: bool = True) -> None:
        """One bisection step of how late a seal may come, when the planner has answered the last; after the
        seal (``ask_more`` false) only the pending answer is collected, so none is left with the planner."""
        a = self.active
        if a is None or a.seal_ticket == 0:
            return
        answer = self.planner.poll(a.seal_ticket)
        if answer is None:
            return
        a.seal_ticket = 0
        if answer.ok:
            a.seal_ok_s = a.seal_ask_s
        else:
            a.seal_fail_s = a.seal_ask_s
        if ask_more and math.isfinite(a.seal_fail_s) and a.seal_fail_s - a.seal_ok_s > 0.01:
            a.seal_ask_s = 0.5 * (a.seal_ok_s + a.seal_fail_s)
            a.seal_ticket = self._ask_place(a.job, a.x_grip_mm, a.speed_mm_s, a.seal_ask_s)

    def _lift_end_max_x(self, a: _Active) -> float:
        """The furthest x (robot frame) at which the lift may end: a place move is known to leave from there."""
        if a.seal_fail_s == math.inf and a.seal_ticket == 0:
            return math.inf
        return a.x_grip_mm + a.speed_mm_s * (a.seal_ok_s + len(self.lift_z) * self.period_s)

    def _lane_reachable(self, y_mm: float) -> bool:
        """Whether the grip and hover heights are reachable at this y in the middle of the window (cached)."""
        key = round(y_mm)
        verdict = self._lanes.get(key)
        if verdict is None:
            x_mid = 0.5 * (self.window[0] + self.window[1])
            ws = check_workspace(self.settings.geometry,
                                 np.array([[x_mid, y_mm, self.grip_z], [x_mid, y_mm, self.hover_z]]),
                                 self.settings.position_limits_rad, self.settings.max_condition)
            verdict = not np.any(ws.status & (WorkspaceStatus.UNREACHABLE | WorkspaceStatus.JOINT_LIMIT))
            self._lanes[key] = verdict
        return verdict

    def _tick_approach(self) -> None:
        a = self.active
        assert a is not None
        self._refine_seal_deadline()
        o = self.out
        o.enable, o.valve = True, False
        n = a.approach.samples
        p = a.approach.position_mm[min(a.k, n - 1)]
        # Where the device is, measured, against where the plan assumed it would be by now.
        t = (a.k + a.lag) * self.period_s
        predicted = a.predicted_x0_mm + a.speed_mm_s * t
        measured = self.device_x_now(a.job)
        correction = (measured - predicted) * smoothstep(a.k / max(1, n - 1))
        self._set((float(p[0] + correction), float(p[1]), float(p[2])))
        a.k += 1
        if a.k >= n:
            a.k = 0
            self.arrived()

    def _track_x(self) -> float:
        assert self.active is not None
        return self.device_x_now(self.active.job)

    def _tick_track(self) -> None:
        a = self.active
        assert a is not None
        self._refine_seal_deadline()
        z = self.hover_z + self.descend_z[min(a.k, len(self.descend_z) - 1)]
        self._set((self._track_x(), self.device_y(a.job), float(z)))
        a.k += 1
        if a.k >= len(self.descend_z):
            a.k = 0
            a.wait = 0
            self.descended()

    def _tick_grip(self) -> None:
        a = self.active
        assert a is not None
        self.out.valve = True
        bottom = self.grip_z - a.attempts * self.cfg.pick.retry_depth_mm
        # feel down from the search top at the search speed (a taller device seals on the way), then wait
        z = max(bottom, self.grip_z + self.search_mm - a.k * self.search_step_mm) if a.attempts == 0 else bottom
        self._set((self._track_x(), self.device_y(a.job), z))
        if self.inputs.vacuum:
            px, py, _ = self.inputs.position_mm
            a.grip_error_mm = math.hypot(px - self._track_x(), py - self.device_y(a.job))
            a.grip_z_mm = z
            a.k = 0
            self.gripped()
            return
        speed = max(0.0, self.tracker.velocity_mm_s)
        self._refine_seal_deadline()
        too_late = self._track_x() + speed * len(self.lift_z) * self.period_s > self._lift_end_max_x(a)
        if z > bottom and not too_late:
            a.k += 1
            return
        a.wait += 1
        if a.wait >= self.vacuum_cycles or too_late:
            if a.attempts < self.cfg.pick.grip_retries and not too_late:
                a.attempts += 1
                a.wait = 0
                return
            self.out.valve = False
            a.empty = True
            if too_late:
                a.empty_reason = MissReason.SEAL_OUT_OF_REACH
            a.k = 0
            self.give_up()

    def _tick_lift(self) -> None:
        a = self.active
        assert a is not None
        self._refine_seal_deadline(ask_more=False)
        self.out.valve = not a.empty
        base = a.grip_z_mm if a.grip_z_mm is not None else self.grip_z - a.attempts * self.cfg.pick.retry_depth_mm
        n = len(self.lift_z)
        if a.k == 0 and not a.empty:
            # Ask for the place move now, from where the lift will end.
            speed = max(0.0, self.tracker.velocity_mm_s)
            t_lift = n * self.period_s
            start = (self._track_x() + speed * t_lift, self.device_y(a.job), float(base + self.lift_z[-1]))
            a.place_start = start
            a.place_ticket = self.planner.submit(PlanRequest("place", start, (float(self.drop[0]),
                                                 float(self.drop[1]), float(self.drop[2])), speed))
        z = base + self.lift_z[min(a.k, n - 1)]
        self._set((self._track_x(), self.device_y(a.job), float(z)))
        a.k += 1
        if a.k < n:
            return
        if a.empty:
            self._record(a.job, Outcome.MISSED, a.empty_reason)
            self.active = None
            self.lifted_empty()
            return
        place = self.planner.poll(a.place_ticket) if a.place is None else a.place
        if place is None:
            a.k = n  # keep tracking at the top until the plan is there
            a.wait += 1
            if a.wait > 500:
                self._fail("the planner did not answer the place move within 0.5 s")
            return
        if not place.ok:
            self._fail(f"cannot plan the place move: {place.status.value} {place.detail}")
            return
        a.place = place
        here = self._last_setpoint
        assert here is not None and a.place_start is not None
        # The belt may have run differently than predicted: fade the difference out over the move.
        a.place_correction = (here[0] - float(place.position_mm[0, 0]), here[1] - float(place.position_mm[0, 1]),
                              here[2] - float(place.position_mm[0, 2]))
        a.k = 0
        self.lifted()

    def _tick_place(self) -> None:
        a = self.active
        assert a is not None and a.place is not None
        self._refine_seal_deadline(ask_more=False)
        self.out.valve = True
        n = a.place.samples
        p = a.place.position_mm[min(a.k, n - 1)]
        fade = 1.0 - smoothstep(a.k / max(1, n - 1))
        c = a.place_correction
        self._set((float(p[0]) + c[0] * fade, float(p[1]) + c[1] * fade, float(p[2]) + c[2] * fade))
        a.k += 1
        if a.k >= a.place.samples:
            a.wait = 0
            self.placed()

    def _tick_release(self) -> None:
        a = self.active
        assert a is not None
        self._refine_seal_deadline(ask_more=False)
        self.out.valve = False
        self._hold()
        if not self.inputs.vacuum:
            self._record(a.job, Outcome.PICKED, None, a.grip_error_mm)
            self.active = None
            self.released()
            return
        a.wait += 1
        if a.wait >= self.release_cycles:
            self._fail("the vacuum did not release at the bin")

    def _tick_paused(self) -> None:
        self.out.enable = True
        self._hold()
        # Jobs whose device passes the window while the cell is paused are missed now, not at resume.
        x_max = self.window[1]
        keep = []
        for job in self.pending:
            if self.device_x_now(job) > x_max:
                self._record(job, Outcome.MISSED, MissReason.ALREADY_PAST)
            else:
                keep.append(job)
        self.pending = keep
        if not self._pause_requested:
            self.resume()

    def _tick_fault(self) -> None:
        self._stopped()

    def _tick_estop(self) -> None:
        self._stopped()

    def _stopped(self) -> None:
        o = self.out
        o.quick_stop = True
        o.enable = False
        o.setpoint_mm = None
        self._last_setpoint = None
        if self._reset_requested:
            self._reset_requested = False
            o.fault_reset = True
            o.quick_stop = False
            self.fault_reason = ""
            self._home_path = None
            self.reset()


def mermaid() -> str:
    """The state graph as a mermaid ``stateDiagram-v2`` (for the docs)."""
    lines = ["stateDiagram-v2", "    [*] --> homing"]
    for t in TRANSITIONS:
        sources = t["source"] if isinstance(t["source"], list) else [t["source"]]
        if len(sources) > 3:
            lines.append(f"    note right of {t['dest']}: {t['trigger']} from every state"
                         + ("" if set(sources) == set(STATES) else " but " +
                            ", ".join(s for s in STATES if s not in sources)))
            continue
        for s in sources:
            lines.append(f"    {s} --> {t['dest']}: {t['trigger']}")
    return "\n".join(lines) + "\n"

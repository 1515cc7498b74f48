"""The scheduler: which job to pick next, and whether a pick can be served at all.

Earliest deadline first: the pending job whose device is furthest downstream goes first. Jobs that cannot be
served are recorded in the ledger with why (already past the window, a lane out of reach, left too close
behind the previous one). A chosen job is admitted in two answers of the :class:`~cell.states.planner.Planner`,
collected in later ticks: the approach to the device, then a place move from where the pick would end (after
the search down to the grip height and the lift, tracking the belt). While the approach runs, a bisection in
the background refines how late the vacuum may seal so that a place move still leaves from where the lift
ends (:meth:`Scheduler.refine_seal_deadline`); the grip gives up at that point rather than follow the device
out of reach.

A robot still at the place move asks ahead (:data:`ADMIT_AHEAD_CYCLES`): the devices are judged where the belt will
have carried them when the move ends, which is the approach's time 0; the admitted job waits for the robot
(:meth:`Scheduler.take_admitted`).

Nothing here raises or blocks; every method runs in the cycle. Positions are in the robot frame, from the belt
travel the encoder measured since each job's acquisition (:class:`~cell.motion.belt.BeltTracker`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from cell.config.schema import CellConfig
from cell.io.links.jobs import Job
from cell.motion import (
    BeltTracker,
    Frames,
    MotionSettings,
    PlannedMove,
    PlanStatus,
    WorkspaceStatus,
    check_workspace,
    vertical_profile,
)
from cell.motion.trajectory import FloatArray
from cell.states.ledger import Ledger, MissReason
from cell.states.planner import Planner, PlanRequest

PLANNER_TIMEOUT_NS = 500_000_000
"""How long the planner may take to answer a job's admission: later, the job is missed ("planner late", passed
on along a line) and the robot chooses again."""

APPROACH_SHIFT_MAX_MM = 60.0
"""The most an approach may bend to meet a device that moved on while its plan was being made (the belt's
travel between the request and the approach's start); a later answer is asked for again."""

PLANNER_TIMEOUTS_TO_FAULT = 3
"""Admissions timed out in a row that make a fault (a planner that has stopped answering, not a late one)."""

ADMIT_AHEAD_CYCLES = 100
"""How many cycles before the place move ends the next job is chosen and its approach asked for, from the
bin, as it will be when the move ends: the planner's answers come while the robot is still busy, and the
robot leaves the bin at once instead of waiting for them (on a loaded host tens of milliseconds a pick)."""


@dataclass(frozen=True)
class PickModel:
    """One pick's heights, vertical moves and timings, from the configuration (robot frame, mm, s).

    What the scheduler predicts a pick with, and what the tick handlers run: ``descend_z`` and ``lift_z`` are
    the z offsets per cycle of the descent from the hover height to the search's top and of the lift.
    """

    period_s: float
    window_x_mm: tuple[float, float]
    grip_z_mm: float
    hover_z_mm: float
    home_mm: FloatArray
    drop_mm: FloatArray
    search_mm: float
    search_step_mm: float
    t_search_s: float  # the nominal seal: by the end of the search down to the grip height
    t_seal_latest_s: float  # the last seal the retries allow
    vacuum_timeout_s: float
    grip_retries: int
    retry_depth_mm: float
    descend_z: FloatArray
    lift_z: FloatArray
    vacuum_cycles: int
    release_cycles: int
    enable_cycles: int

    @classmethod
    def from_config(cls, cfg: CellConfig, settings: MotionSettings) -> PickModel:
        """The configured pick (raises ``ValueError`` when a vertical move cannot be planned: at start-up)."""
        p = cfg.pick
        period_s = cfg.cycle.period_s
        grip_z = cfg.layout.belt_z_robot_mm + p.grip_height_mm
        mid = np.array([0.0, 0.0, grip_z])
        search_mm = min(p.search_mm, p.hover_mm)
        t_search = search_mm / p.search_speed_mm_s
        # hover at the search's top (the default): the approach's own descent ends there, nothing to add
        descend_z = (vertical_profile(settings, mid + np.array([0.0, 0.0, p.hover_mm]), -(p.hover_mm - search_mm))
                     if p.hover_mm > search_mm else np.zeros(1))
        lift_z = vertical_profile(settings, mid, p.lift_mm) if p.lift_mm > 0 else np.zeros(1)
        return cls(
            period_s=period_s,
            window_x_mm=cfg.layout.pick_window_x_mm,
            grip_z_mm=grip_z,
            hover_z_mm=grip_z + p.hover_mm,
            home_mm=np.asarray(cfg.layout.home_robot_mm, dtype=np.float64),
            drop_mm=np.asarray(cfg.layout.bin_robot_mm, dtype=np.float64),
            search_mm=search_mm,
            search_step_mm=p.search_speed_mm_s * period_s,
            t_search_s=t_search,
            t_seal_latest_s=t_search + (1 + p.grip_retries) * p.vacuum_timeout_ms * 1e-3,
            vacuum_timeout_s=p.vacuum_timeout_ms * 1e-3,
            grip_retries=p.grip_retries,
            retry_depth_mm=p.retry_depth_mm,
            descend_z=descend_z,
            lift_z=lift_z,
            vacuum_cycles=max(1, round(p.vacuum_timeout_ms * 1e-3 / period_s)),
            release_cycles=max(1, round(p.release_timeout_ms * 1e-3 / period_s)),
            enable_cycles=max(1, round(p.enable_timeout_ms * 1e-3 / period_s)),
        )

    @property
    def drop_point(self) -> tuple[float, float, float]:
        """The bin's drop point."""
        return (float(self.drop_mm[0]), float(self.drop_mm[1]), float(self.drop_mm[2]))


@dataclass
class Active:
    """The job being picked and its plan (what the tick handlers advance, and the seal deadline's bisection)."""

    job: Job
    approach: PlannedMove
    predicted_x0_mm: float  # device x (robot frame) at the plan's time 0
    speed_mm_s: float
    origin_ns: int = 0  # the plan's time 0 (its request, or the end of the place move it was asked ahead of)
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
class Planning:
    """An approach asked of the planner and not yet answered."""

    job: Job
    ticket: int
    x0_mm: float  # device x (robot frame) at the plan's time 0
    speed_mm_s: float
    requested_ns: int
    origin_ns: int  # the plan's time 0: its request, or the end of the place move it was asked ahead of
    approach: PlannedMove | None = None  # answered; then the place move from the pick's nominal end is asked
    x_grip_mm: float = 0.0  # where the grip starts, robot frame
    place_ticket: int = 0


class Admission(enum.Enum):
    """What :meth:`Scheduler.collect` found."""

    WAITING = "waiting"  # the planner has not answered both questions yet
    ADMITTED = "admitted"  # the job may begin: :attr:`Scheduler.admitted`
    REJECTED = "rejected"  # the job cannot be served; it is in the ledger with why
    TIMED_OUT = "timed out"  # the planner did not answer in time (the job is still :attr:`Scheduler.planning`)


_UNREACHABLE = (PlanStatus.UNREACHABLE, PlanStatus.JOINT_LIMIT, PlanStatus.NEAR_SINGULARITY)


class Scheduler:
    """The pending jobs, the one being admitted, and the predictions that admit it (see the module docstring)."""

    def __init__(self, pick: PickModel, settings: MotionSettings, frames: Frames, tracker: BeltTracker,
                 planner: Planner, ledger: Ledger) -> None:
        self.pick = pick
        self.settings = settings
        self.frames = frames
        self.tracker = tracker
        self.planner = planner
        self.ledger = ledger
        self.pending: list[Job] = []
        self.planning: Planning | None = None
        self.admitted: Active | None = None
        self.replanned = 0  # approaches asked for again because their answer came too late to bend to
        self._lanes: dict[int, bool] = {}

    # --- device positions ----------------------------------------------------------------------
    def device_x_now(self, job: Job) -> float:
        """The device's centre x in the robot frame, from the belt travel since acquisition."""
        return job.centre_mm[0] + self.tracker.travel_since_mm(job.encoder_count) - self.frames.robot_x_mm

    def device_y(self, job: Job) -> float:
        """The device's centre y in the robot frame."""
        return job.centre_mm[1] - self.frames.robot_y_mm

    # --- the queue -----------------------------------------------------------------------------
    def take(self, job: Job) -> None:
        """A job from the queue joins the pending ones (and is counted)."""
        self.ledger.seen()
        self.pending.append(job)

    def drop_passed(self, now_ns: int) -> None:
        """Record as already past, and drop, the pending jobs whose device has left the window."""
        x_max = self.pick.window_x_mm[1]
        keep = []
        for job in self.pending:
            if self.device_x_now(job) > x_max:
                self.ledger.missed(job, MissReason.ALREADY_PAST, now_ns)
            else:
                keep.append(job)
        self.pending = keep

    def pass_all(self, reason: MissReason, now_ns: int) -> None:
        """Every pending job is missed for ``reason`` (passed on, on a line: see :class:`Ledger`)."""
        for job in self.pending:
            self.ledger.missed(job, reason, now_ns)
        self.pending.clear()

    def abandon(self, reason: MissReason, now_ns: int) -> None:
        """The job being admitted or admitted and not begun, if any, is missed for ``reason`` (a fault, an
        e-stop)."""
        if self.planning is not None:
            self.ledger.missed(self.planning.job, reason, now_ns)
            self.planning = None
        if self.admitted is not None:
            self.ledger.missed(self.admitted.job, reason, now_ns)
            self.admitted = None

    def take_admitted(self, now_ns: int) -> Active | None:
        """The admitted job, to begin now; None (the job pending again, :attr:`replanned` counted) when its
        plan began so long ago that the approach would have to bend more than :data:`APPROACH_SHIFT_MAX_MM`
        to meet its device (the previous pick ended later than predicted)."""
        a, self.admitted = self.admitted, None
        if a is None:
            return None
        late = max(0.0, (now_ns - a.origin_ns) * 1e-9)
        if a.speed_mm_s * late > APPROACH_SHIFT_MAX_MM:
            self.pending.append(a.job)
            self.replanned += 1
            return None
        return a

    def unadmit(self) -> None:
        """The admitted job, not begun, is pending again (the robot pauses instead)."""
        if self.admitted is not None:
            self.pending.append(self.admitted.job)
            self.admitted = None

    # --- choosing and admitting ----------------------------------------------------------------
    def choose(self, now_ns: int, start_mm: tuple[float, float, float] | None, ahead_cycles: int = 0) -> None:
        """Earliest deadline first over the pending jobs; skip with a reason those that cannot be served.

        The first job whose grip would fall inside the window is chosen and its approach from ``start_mm``
        (None: from home) asked of the planner; :meth:`collect` takes the answers. ``ahead_cycles``: the robot
        will be at ``start_mm``, at rest, that many cycles from now (the place move's end); the devices are
        judged where the belt will have carried them by then, and the approach begins then.
        """
        if not self.pending:
            return
        pk = self.pick
        x_max = pk.window_x_mm[1]
        chosen: bool | None = None
        self.pending.sort(key=lambda j: -self.device_x_now(j))  # furthest downstream leaves first
        speed = max(0.0, self.tracker.velocity_mm_s)
        ahead_mm = speed * ahead_cycles * pk.period_s
        origin_ns = now_ns + round(ahead_cycles * pk.period_s * 1e9)
        start = np.asarray(start_mm if start_mm is not None else pk.home_mm)
        keep: list[Job] = []
        for job in self.pending:
            if chosen is not None:
                keep.append(job)
                continue
            x_now = self.device_x_now(job) + ahead_mm
            y = self.device_y(job)
            if x_now > x_max:
                self.ledger.missed(job, MissReason.ALREADY_PAST, now_ns)
                continue
            if not self.lane_reachable(y):
                self.ledger.missed(job, MissReason.OUT_OF_REACH, now_ns)
                continue
            # Time to the grip: approach (estimated later exactly) + descend. Wait until the grip would
            # fall inside the window, then plan.
            t_descend = len(pk.descend_z) * pk.period_s
            guess = 0.35 + t_descend  # a typical approach, refined by the plan below
            if x_now + speed * guess < pk.window_x_mm[0]:
                keep.append(job)
                continue
            hover_now = (x_now, y, pk.hover_z_mm)
            start_t = (float(start[0]), float(start[1]), float(start[2]))
            ticket = self.planner.submit(PlanRequest("approach", start_t, hover_now, speed))
            self.planning = Planning(job, ticket, x_now, speed, now_ns, origin_ns)
            chosen = True
        self.pending = keep

    def collect(self, now_ns: int) -> Admission:
        """The planner's answers for the chosen job: the approach, then the place move from where the pick would
        end (the search down to the grip height and the lift, tracking the belt).

        ``ADMITTED`` when both exist (the job is :attr:`admitted`, its seal deadline's bisection started);
        ``REJECTED`` with the job recorded as missed when either fails or the grip would fall past the window.
        """
        pl = self.planning
        assert pl is not None
        pk = self.pick
        if now_ns - pl.requested_ns > PLANNER_TIMEOUT_NS:
            return Admission.TIMED_OUT
        if pl.approach is None:
            plan = self.planner.poll(pl.ticket)
            if plan is None:
                return Admission.WAITING
            if not plan.ok:
                self.planning = None
                # Its lane is reachable (checked before planning): a device already in the window that no
                # approach can meet inside the reach was left too late, by the previous pick.
                upstream = pl.x0_mm < pk.window_x_mm[0]
                reason = (MissReason.OUT_OF_REACH if plan.status in _UNREACHABLE and upstream
                          else MissReason.TOO_CLOSE)
                self.ledger.missed(pl.job, reason, now_ns)
                return Admission.REJECTED
            lag = max(0, round((now_ns - pl.origin_ns) * 1e-9 / pk.period_s))
            if pl.speed_mm_s * lag * pk.period_s > APPROACH_SHIFT_MAX_MM:
                # The answer came so late that the approach would have to bend too far to meet the device
                # (its limits were checked without the bend): ask again, from now.
                self.planning = None
                self.pending.append(pl.job)
                self.replanned += 1
                return Admission.REJECTED
            t_descend = len(pk.descend_z) * pk.period_s
            x_grip = pl.x0_mm + pl.speed_mm_s * ((lag + plan.samples) * pk.period_s + t_descend)
            if x_grip > pk.window_x_mm[1]:
                self.planning = None
                self.ledger.missed(pl.job, MissReason.TOO_CLOSE, now_ns)
                return Admission.REJECTED
            pl.approach = plan
            pl.x_grip_mm = x_grip
            pl.place_ticket = self.ask_place(pl.job, x_grip, pl.speed_mm_s, pk.t_search_s)
            return Admission.WAITING
        place = self.planner.poll(pl.place_ticket)
        if place is None:
            return Admission.WAITING
        self.planning = None
        if not place.ok:
            # The grip would start inside the window, but the pick would end where no place move leaves from:
            # the device came too late after the previous one.
            self.ledger.missed(pl.job, MissReason.TOO_CLOSE, now_ns)
            return Admission.REJECTED
        a = Active(pl.job, pl.approach, pl.x0_mm, pl.speed_mm_s, pl.origin_ns)
        a.x_grip_mm, a.seal_ok_s, a.seal_ask_s = pl.x_grip_mm, pk.t_search_s, pk.t_seal_latest_s
        a.seal_ticket = self.ask_place(a.job, a.x_grip_mm, a.speed_mm_s, a.seal_ask_s, background=True)
        self.admitted = a
        return Admission.ADMITTED

    def ask_place(self, job: Job, x_grip_mm: float, speed_mm_s: float, t_seal_s: float, *,
                  background: bool = False) -> int:
        """Ask for the place move from where the lift ends after a seal ``t_seal_s`` after the grip's start
        (below the grip height by the retries pressed by then); returns the planner's ticket. ``background``:
        a refinement of the seal deadline, which no robot waits on."""
        pk = self.pick
        wait_s = pk.vacuum_timeout_s
        retries = min(pk.grip_retries, max(0, math.ceil((t_seal_s - pk.t_search_s) / wait_s - 1e-9) - 1))
        start = (x_grip_mm + speed_mm_s * (t_seal_s + len(pk.lift_z) * pk.period_s), self.device_y(job),
                 pk.grip_z_mm - retries * pk.retry_depth_mm + float(pk.lift_z[-1]))
        return self.planner.submit(PlanRequest("place", start, pk.drop_point, speed_mm_s, background))

    # --- the seal deadline ---------------------------------------------------------------------
    def refine_seal_deadline(self, a: Active, ask_more: bool = True) -> None:
        """One bisection step of how late a seal may come, when the planner has answered the last; after the
        seal (``ask_more`` false) only the pending answer is collected, so none is left with the planner."""
        if a.seal_ticket == 0:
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
            a.seal_ticket = self.ask_place(a.job, a.x_grip_mm, a.speed_mm_s, a.seal_ask_s, background=True)

    def lift_end_max_x(self, a: Active) -> float:
        """The furthest x (robot frame) at which the lift may end: a place move is known to leave from there
        (infinite while every seal the retries allow is known to leave one)."""
        if a.seal_fail_s == math.inf and a.seal_ticket == 0:
            return math.inf
        pk = self.pick
        return a.x_grip_mm + a.speed_mm_s * (a.seal_ok_s + len(pk.lift_z) * pk.period_s)

    def lane_reachable(self, y_mm: float) -> bool:
        """Whether the grip and hover heights are reachable at this y in the middle of the window (cached)."""
        key = round(y_mm)
        verdict = self._lanes.get(key)
        if verdict is None:
            pk = self.pick
            x_mid = 0.5 * (pk.window_x_mm[0] + pk.window_x_mm[1])
            ws = check_workspace(self.settings.geometry,
                                 np.array([[x_mid, y_mm, pk.grip_z_mm], [x_mid, y_mm, pk.hover_z_mm]]),
                                 self.settings.position_limits_rad, self.settings.max_condition)
            verdict = not np.any(ws.status & (WorkspaceStatus.UNREACHABLE | WorkspaceStatus.JOINT_LIMIT))
            self._lanes[key] = verdict
        return verdict

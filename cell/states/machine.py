"""The pick-cycle state machine (``transitions``): the graph and its tick handlers, one tick per cycle.

States (:class:`~cell.states.names.State`): homing → idle → approach → track → grip → lift → place → release →
idle, plus paused, fault and e-stop. Every tick starts from safe outputs (drives disabled, hold, valve closed;
:meth:`Outputs.make_safe`); the current state's handler then looks at the inputs it is given (time, belt
tracker, drive and vacuum state), commands what its state needs (enable, the Cartesian setpoint, the valve)
and fires at most one trigger. Timeouts are counted in cycles; no timer threads. E-stop is reachable from
every state, fault from every state but e-stop; both hold until ``reset``, the valve as it was (a held device
stays held). Every job ends in the ledger: picked, or missed with reason.

The jobs around the current pick are the :class:`~cell.states.scheduler.Scheduler`'s (which one next, whether
it can be served), the record of how each ended the :class:`~cell.states.ledger.Ledger`'s, and what an operator
command means :func:`cell.states.commands.decide`'s. The next job is chosen and its plans collected while the
place move ends and the cup releases at the bin (:data:`~cell.states.scheduler.ADMIT_AHEAD_CYCLES`), so the
robot leaves the bin in the cycle it is free; an idle robot chooses in idle.

Geometry: jobs are in the belt frame; the setpoint is in the robot frame. While tracking, the setpoint's
x is the device's position measured through the encoder, so a belt that slows or stops is followed;
during the approach the difference between that measured position and the one predicted at planning
is blended in smoothly.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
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
    PlanStatus,
    plan_line_move,
    plan_pi_move,
    settings_reaching,
    smoothstep,
)
from cell.states.commands import Action, Requests, decide
from cell.states.ledger import Counters, Ledger, LedgerEntry, MissReason
from cell.states.names import STATES, STOPPED, State
from cell.states.planner import InlinePlanner, Planner, PlanRequest
from cell.states.scheduler import (
    ADMIT_AHEAD_CYCLES,
    PLANNER_TIMEOUT_NS,
    PLANNER_TIMEOUTS_TO_FAULT,
    Active,
    Admission,
    PickModel,
    Planning,
    Scheduler,
)

S = State
TRANSITIONS: list[dict[str, Any]] = [
    {"trigger": "homed", "source": S.HOMING, "dest": S.IDLE},
    {"trigger": "begin", "source": S.IDLE, "dest": S.APPROACH},
    {"trigger": "arrived", "source": S.APPROACH, "dest": S.TRACK},
    {"trigger": "descended", "source": S.TRACK, "dest": S.GRIP},
    {"trigger": "gripped", "source": S.GRIP, "dest": S.LIFT},
    {"trigger": "give_up", "source": S.GRIP, "dest": S.LIFT},
    {"trigger": "lifted", "source": S.LIFT, "dest": S.PLACE},
    {"trigger": "lifted_empty", "source": S.LIFT, "dest": S.IDLE},
    {"trigger": "placed", "source": S.PLACE, "dest": S.RELEASE},
    {"trigger": "released", "source": S.RELEASE, "dest": S.IDLE},
    {"trigger": "pause", "source": S.IDLE, "dest": S.PAUSED},
    {"trigger": "resume", "source": S.PAUSED, "dest": S.IDLE},
    {"trigger": "fail", "source": [s for s in STATES if s not in STOPPED], "dest": S.FAULT},
    {"trigger": "emergency_stop", "source": list(STATES), "dest": S.ESTOP},
    {"trigger": "reset", "source": [S.FAULT, S.ESTOP], "dest": S.HOMING},
    {"trigger": "rehome", "source": [S.IDLE, S.PAUSED], "dest": S.HOMING},
]
"""The graph: each trigger, from which states, to which (checked by ``tests/states/test_graph.py``)."""

_PASSING = {S.FAULT: MissReason.FAULT, S.ESTOP: MissReason.ESTOP, S.PAUSED: MissReason.PAUSED}
"""The states in which a robot of a line passes every job it holds to the robot downstream, and the reason."""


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
    """What the machine commands each tick; every tick starts from :meth:`make_safe`."""

    enable: bool = False
    quick_stop: bool = False
    fault_reset: bool = False
    setpoint_mm: tuple[float, float, float] | None = None  # None: hold where the drives are
    valve: bool = False

    def make_safe(self) -> None:
        """The safe values, in place (no allocation): drives not enabled, no quick stop, no fault reset, hold,
        valve closed."""
        self.enable = False
        self.quick_stop = False
        self.fault_reset = False
        self.setpoint_mm = None
        self.valve = False


class PickCycle:
    """The machine and the logic around it; :meth:`tick` once per cycle (see the module docstring)."""

    state: State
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

    def __init__(self, cfg: CellConfig, jobs: JobSource, tracker: BeltTracker, planner: Planner | None = None, *,
                 robot: int = 0, pass_on: Callable[[Job], None] | None = None) -> None:
        """The pick cycle of robot ``robot`` (its view of the configuration: :meth:`CellConfig.for_robot`),
        taking jobs from ``jobs``; ``pass_on``, on a line with a robot downstream, takes every job this robot
        cannot serve while its device rides on (:class:`~cell.states.ledger.Ledger`), and every job that comes
        while it is stopped or paused."""
        self.cfg = cfg
        self.jobs = jobs
        self.tracker = tracker
        self.planner: Planner = planner if planner is not None else InlinePlanner(cfg)
        self.settings = MotionSettings.from_config(cfg)
        lim = cfg.robot.limits
        self.full_limits = JointLimits.uniform(lim.velocity_rad_s, lim.acceleration_rad_s2, lim.jerk_rad_s3)
        self.frames = Frames.from_config(cfg)
        self.pick = PickModel.from_config(cfg, self.settings)
        self.period_s = self.pick.period_s
        self.robot = robot
        self.book = Ledger(robot, pass_on)
        self.scheduler = Scheduler(self.pick, self.settings, self.frames, tracker, self.planner, self.book)
        self.requests = Requests()
        self.inputs = Inputs()
        self.out = Outputs()
        self.active: Active | None = None
        self.fault_reason = ""
        self.events: list[tuple[int, State]] = []
        self._home_path: np.ndarray | None = None
        self._home_k = 0
        self._wait = 0
        self._valve_held = False  # the valve as the last tick left it: kept in fault, e-stop and the bus's wait
        self._last_setpoint: tuple[float, float, float] | None = None
        self._homing_via_bin = False
        self._released_at_bin = False
        self.cycles_in: dict[State, int] = dict.fromkeys(STATES, 0)  # cycles spent in each state
        self.admission_wait_cycles = 0  # idle cycles with a chosen job waiting for the planner's answers
        self.place_wait_cycles = 0  # cycles at the lift's top waiting for the place move
        self.planner_timeouts = 0  # admissions timed out in a row
        self._handlers: dict[State, Callable[[], None]] = {
            S.HOMING: self._tick_homing, S.IDLE: self._tick_idle, S.APPROACH: self._tick_approach,
            S.TRACK: self._tick_track, S.GRIP: self._tick_grip, S.LIFT: self._tick_lift, S.PLACE: self._tick_place,
            S.RELEASE: self._tick_release, S.PAUSED: self._tick_paused, S.FAULT: self._stopped,
            S.ESTOP: self._stopped,
        }
        self.machine = Machine(model=self, states=list(STATES), transitions=TRANSITIONS, initial=S.HOMING,
                               auto_transitions=False, after_state_change="_entered")

    # --- what the rest of the cell reads ---------------------------------------------------------
    @property
    def ledger(self) -> list[LedgerEntry]:
        """Every job's end so far, in order."""
        return self.book.entries

    @property
    def counters(self) -> Counters:
        """Jobs seen, picked, and missed by reason."""
        return self.book.counters

    @property
    def pending(self) -> list[Job]:
        """The jobs waiting to be chosen."""
        return self.scheduler.pending

    @property
    def planning(self) -> Planning | None:
        """The job chosen and being admitted (its plans asked for), if any."""
        return self.scheduler.planning

    def device_x_now(self, job: Job) -> float:
        """The device's centre x in the robot frame, from the belt travel since acquisition."""
        return self.scheduler.device_x_now(job)

    def device_y(self, job: Job) -> float:
        """The device's centre y in the robot frame."""
        return self.scheduler.device_y(job)

    # --- operator commands (taken at the next tick) ----------------------------------------------
    def request_pause(self) -> None:
        """Pause when the current pick is done (at idle)."""
        self.requests.pause = True

    def request_resume(self) -> None:
        """Leave pause."""
        self.requests.pause = False
        if self.state == S.PAUSED:
            self.resume()

    def request_estop(self) -> None:
        """Stop now, from any state."""
        self.requests.estop = True

    def request_reset(self) -> None:
        """Leave fault or e-stop: reset the drives and home again."""
        self.requests.reset = True

    def operator(self, command: str) -> tuple[bool, str]:
        """An operator command (start, stop, pause, resume, estop, reset, home): done, or refused with why
        (:func:`cell.states.commands.decide`)."""
        d = decide(command, self.state, fault_reason=self.fault_reason, pause_requested=self.requests.pause,
                   busy=self.state != S.IDLE or self.scheduler.planning is not None)
        if d.action is Action.ESTOP:
            self.request_estop()
        elif d.action is Action.RESET:
            self.request_reset()
        elif d.action is Action.RESUME:
            self.request_resume()
        elif d.action is Action.PAUSE:
            self.request_pause()
        elif d.action is Action.HOME:
            self._home_path = None
            self.rehome()
        return d.ok, d.message

    def force_fault(self, reason: str) -> None:
        """Into fault now (the executive's watchdog); the current job is missed with reason "fault"."""
        if self.state not in STOPPED:
            self._fail(reason)

    # --- the tick ------------------------------------------------------------------------------
    def tick(self, inputs: Inputs) -> Outputs:
        """Advance one cycle on this cycle's inputs; returns the commands (:attr:`out`, filled afresh)."""
        self.inputs = inputs
        self._valve_held = self.out.valve
        self.out.make_safe()
        self._take_jobs()
        if self.book.pass_on is not None and self.state in _PASSING:
            self.scheduler.pass_all(_PASSING[self.state], inputs.now_ns)  # a robot downstream may take them
        if self.requests.estop:
            self.requests.estop = False
            if self.state != S.ESTOP:
                self._end_active(MissReason.ESTOP)
                self.emergency_stop()
        elif self.state not in STOPPED and self.state != S.HOMING and (inputs.drives_faulted or inputs.fault_reason):
            self._fail(inputs.fault_reason or "a drive faulted")
        elif self.state == S.HOMING and inputs.fault_reason:
            self._fail(inputs.fault_reason)
        elif self.state == S.HOMING and inputs.bus_recovering:
            self._wait_for_bus()
            return self.out
        self.cycles_in[self.state] += 1
        self._handlers[self.state]()
        return self.out

    def _wait_for_bus(self) -> None:
        """Homing after a reset, while the bus comes back: drives held in quick stop, the valve as it is (a
        held device stays held), no timeout counted; homing starts afresh once the bus is back."""
        o = self.out
        o.quick_stop = True
        o.valve = self._valve_held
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
        if self.state == S.ESTOP:
            self.requests.pause = False  # a reset after an e-stop starts afresh

    def _take_jobs(self) -> None:
        while True:
            job = self.jobs.pop()
            if job is None:
                break
            self.scheduler.take(job)

    def _end_active(self, reason: MissReason) -> None:
        """The job being picked and the one being admitted are missed for ``reason`` (passed on, on a line,
        while the device is still on the belt: not yet gripped)."""
        now = self.inputs.now_ns
        if self.active is not None:
            on_belt = self.state in (S.IDLE, S.APPROACH, S.TRACK) or (self.state == S.GRIP and not self.inputs.vacuum)
            self.book.missed(self.active.job, reason, now, on_belt=on_belt)
            self.active = None
        self.scheduler.abandon(reason, now)

    def _hold(self) -> None:
        self.out.setpoint_mm = self._last_setpoint

    def _set(self, p: tuple[float, float, float]) -> None:
        self.out.setpoint_mm = p
        self._last_setpoint = p

    def _track_x(self) -> float:
        assert self.active is not None
        return self.scheduler.device_x_now(self.active.job)

    # --- states --------------------------------------------------------------------------------
    def _tick_homing(self) -> None:
        """Enable the drives, then go home — by way of the bin when the cup still holds a device (after a
        fault or an e-stop mid-pick), so a battery device is never dropped back on the belt."""
        o = self.out
        pk = self.pick
        o.enable = True
        if self.inputs.vacuum and not self._released_at_bin and self._home_path is None:
            self._homing_via_bin = True  # something is still held: keep it, and take it to the bin first
        o.valve = self._homing_via_bin
        if not self.inputs.drives_enabled:
            # Faulted drives get a reset (a rising edge each try), then everything is enabled.
            o.fault_reset = self.inputs.drives_faulted
            self._wait += 1
            if self._wait > pk.enable_cycles:
                self._fail("the drives did not enable" + (" (still in fault)" if self.inputs.drives_faulted else ""))
            return
        if self._home_path is None:
            here = np.asarray(self.inputs.position_mm)
            target = pk.drop_mm if self._homing_via_bin else pk.home_mm
            if np.linalg.norm(here - target) < 0.5:
                self._home_path = target.reshape(1, 3)
            else:
                usual, other = ((plan_pi_move, plan_line_move) if self._homing_via_bin
                                else (plan_line_move, plan_pi_move))
                move = usual(self.settings, here, target)
                if move.status is PlanStatus.JOINT_LIMIT:
                    # A stop mid-move can leave the arm where the usual way there leaves a joint's range (the
                    # Pi move's lift, high in a place move), or carry a joint past it (a quick stop's coast):
                    # the way back may take no joint farther out than it stands, and may be the other kind.
                    wider = settings_reaching(self.settings, here)
                    if wider is not None:
                        if wider is not self.settings:
                            move = usual(wider, here, target)
                        if not move.ok:
                            move = other(wider, here, target)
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
                if self._wait > pk.release_cycles + pk.enable_cycles:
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
        self._hold()
        if self._last_setpoint is None:
            home = self.pick.home_mm
            self._set((float(home[0]), float(home[1]), float(home[2])))
        sched = self.scheduler
        if self.planner_timeouts >= PLANNER_TIMEOUTS_TO_FAULT:  # the last timed out ahead, during a place move
            self._planner_silent()
            return
        if sched.admitted is not None and self.requests.pause:
            sched.unadmit()  # asked for ahead, not begun: pending again when the robot resumes
        if sched.admitted is not None:
            self._begin_admitted()
            return
        if sched.planning is not None:
            admission = self._admit()
            if admission is Admission.WAITING:
                self.admission_wait_cycles += 1
            elif admission is Admission.ADMITTED:
                self._begin_admitted()
            return
        if self.requests.pause:
            self.pause()
            return
        sched.choose(self.inputs.now_ns, self._last_setpoint)

    def _admit(self) -> Admission:
        """One step of the admission in progress: collect the planner's answers; a late answer (a loaded host)
        loses this job, not the robot — it is passed on along a line; only a planner that stays silent is a
        fault."""
        sched = self.scheduler
        admission = sched.collect(self.inputs.now_ns)
        if admission is Admission.TIMED_OUT:
            sched.abandon(MissReason.PLANNER_LATE, self.inputs.now_ns)
            self.planner_timeouts += 1
            # the fault waits for the robot to be idle: a place move in progress ends at the bin first
            if self.planner_timeouts >= PLANNER_TIMEOUTS_TO_FAULT and self.state == S.IDLE:
                self._planner_silent()
        elif admission is Admission.ADMITTED:
            self.planner_timeouts = 0
        return admission

    def _planner_silent(self) -> None:
        self._fail(f"the planner did not answer within {PLANNER_TIMEOUT_NS * 1e-9:g} s, "
                   f"{self.planner_timeouts} times in a row")

    def _begin_admitted(self) -> None:
        """Begin the admitted job's approach (or, where it was asked for ahead and the robot came free too
        late for it to bend that far, choose again)."""
        a = self.scheduler.take_admitted(self.inputs.now_ns)
        if a is not None:
            self.active = a
            self.begin()

    def _admit_ahead(self, cycles_left: int) -> None:
        """While the place move ends (``cycles_left`` cycles from now) and the robot waits at the bin: choose
        the next job, from the bin, and collect its plans, so that it begins as soon as the robot is free
        (:data:`~cell.states.scheduler.ADMIT_AHEAD_CYCLES`). Not while a pause is asked for."""
        sched = self.scheduler
        if sched.admitted is not None or self.requests.pause:
            return
        if sched.planning is not None:
            self._admit()
        elif cycles_left <= ADMIT_AHEAD_CYCLES:
            sched.choose(self.inputs.now_ns, self.pick.drop_point, ahead_cycles=cycles_left)

    def _tick_approach(self) -> None:
        a = self.active
        assert a is not None
        self.scheduler.refine_seal_deadline(a)
        self.out.enable = True
        n = a.approach.samples
        p = a.approach.position_mm[min(a.k, n - 1)]
        # Where the device is, measured, against where the plan put it at this sample. The plan's time 0 is
        # its request, ``lag`` cycles before the approach began: the device is that much further on, and the
        # blend takes the cup there by the last sample (it never jumps to the device when tracking begins).
        planned = a.predicted_x0_mm + a.speed_mm_s * a.k * self.period_s
        measured = self._track_x()
        correction = (measured - planned) * smoothstep(a.k / max(1, n - 1))
        self._set((float(p[0] + correction), float(p[1]), float(p[2])))
        a.k += 1
        if a.k >= n:
            a.k = 0
            self.arrived()

    def _tick_track(self) -> None:
        a = self.active
        assert a is not None
        pk = self.pick
        self.scheduler.refine_seal_deadline(a)
        self.out.enable = True
        z = pk.hover_z_mm + pk.descend_z[min(a.k, len(pk.descend_z) - 1)]
        self._set((self._track_x(), self.device_y(a.job), float(z)))
        a.k += 1
        if a.k >= len(pk.descend_z):
            a.k = 0
            a.wait = 0
            self.descended()

    def _tick_grip(self) -> None:
        a = self.active
        assert a is not None
        pk = self.pick
        o = self.out
        o.enable = True
        o.valve = True
        bottom = pk.grip_z_mm - a.attempts * pk.retry_depth_mm
        # feel down from the search top at the search speed (a taller device seals on the way), then wait
        z = max(bottom, pk.grip_z_mm + pk.search_mm - a.k * pk.search_step_mm) if a.attempts == 0 else bottom
        self._set((self._track_x(), self.device_y(a.job), z))
        if self.inputs.vacuum:
            px, py, _ = self.inputs.position_mm
            a.grip_error_mm = math.hypot(px - self._track_x(), py - self.device_y(a.job))
            a.grip_z_mm = z
            a.k = 0
            self.gripped()
            return
        speed = max(0.0, self.tracker.velocity_mm_s)
        self.scheduler.refine_seal_deadline(a)
        too_late = self._track_x() + speed * len(pk.lift_z) * self.period_s > self.scheduler.lift_end_max_x(a)
        if z > bottom and not too_late:
            a.k += 1
            return
        a.wait += 1
        if a.wait >= pk.vacuum_cycles or too_late:
            if a.attempts < pk.grip_retries and not too_late:
                a.attempts += 1
                a.wait = 0
                return
            o.valve = False
            a.empty = True
            if too_late:
                a.empty_reason = MissReason.SEAL_OUT_OF_REACH
            a.k = 0
            self.give_up()

    def _tick_lift(self) -> None:
        a = self.active
        assert a is not None
        pk = self.pick
        self.scheduler.refine_seal_deadline(a, ask_more=False)
        self.out.enable = True
        self.out.valve = not a.empty
        base = a.grip_z_mm if a.grip_z_mm is not None else pk.grip_z_mm - a.attempts * pk.retry_depth_mm
        n = len(pk.lift_z)
        if a.k == 0 and not a.empty:
            # Ask for the place move now, from where the lift will end.
            speed = max(0.0, self.tracker.velocity_mm_s)
            t_lift = n * self.period_s
            start = (self._track_x() + speed * t_lift, self.device_y(a.job), float(base + pk.lift_z[-1]))
            a.place_start = start
            a.place_ticket = self.planner.submit(PlanRequest("place", start, pk.drop_point, speed))
        z = base + pk.lift_z[min(a.k, n - 1)]
        x = self._track_x()
        if a.k >= n and x > min(self.scheduler.lift_end_max_x(a), pk.window_x_mm[1]):
            self._hold()  # waiting for the place move at the reach's end: stay, never follow the belt out of it
        else:
            self._set((x, self.device_y(a.job), float(z)))
        a.k += 1
        if a.k < n:
            return
        if a.empty:
            self.book.missed(a.job, a.empty_reason, self.inputs.now_ns)
            self.active = None
            self.lifted_empty()
            return
        place = self.planner.poll(a.place_ticket) if a.place is None else a.place
        if place is None:
            a.k = n  # keep tracking at the top until the plan is there
            a.wait += 1
            self.place_wait_cycles += 1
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
        first = place.position_mm[0]
        a.place_correction = (here[0] - float(first[0]), here[1] - float(first[1]), here[2] - float(first[2]))
        a.k = 0
        self.lifted()

    def _tick_place(self) -> None:
        a = self.active
        assert a is not None and a.place is not None
        self.scheduler.refine_seal_deadline(a, ask_more=False)
        self.out.enable = True
        self.out.valve = True
        n = a.place.samples
        p = a.place.position_mm[min(a.k, n - 1)]
        fade = 1.0 - smoothstep(a.k / max(1, n - 1))
        c = a.place_correction
        self._set((float(p[0]) + c[0] * fade, float(p[1]) + c[1] * fade, float(p[2]) + c[2] * fade))
        a.k += 1
        self._admit_ahead(n - a.k)
        if a.k >= n:
            a.wait = 0
            self.placed()

    def _tick_release(self) -> None:
        a = self.active
        assert a is not None
        self.scheduler.refine_seal_deadline(a, ask_more=False)
        self.out.enable = True
        self._hold()
        self._admit_ahead(0)
        if not self.inputs.vacuum:
            self.book.picked(a.job, self.inputs.now_ns, a.grip_error_mm)
            self.active = None
            self.released()
            return
        a.wait += 1
        if a.wait >= self.pick.release_cycles:
            self._fail("the vacuum did not release at the bin")

    def _tick_paused(self) -> None:
        self.out.enable = True
        self._hold()
        # Jobs whose device passes the window while the cell is paused are missed now, not at resume.
        self.scheduler.drop_passed(self.inputs.now_ns)
        if not self.requests.pause:
            self.resume()

    def _stopped(self) -> None:
        """Fault and e-stop: drives in quick stop, the valve as it was (a held device stays held); an
        operator's reset resets the drives and homes again."""
        o = self.out
        o.quick_stop = True
        o.valve = self._valve_held
        self._last_setpoint = None
        if self.requests.reset:
            self.requests.reset = False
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

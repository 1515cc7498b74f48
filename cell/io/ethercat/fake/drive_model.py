"""The drive side of a CiA 402 servo drive in cyclic synchronous position mode.

One model serves the in-process fake bus and the EtherCAT slave emulator, so both behave alike: the
power state machine driven by the controlword, a position loop with velocity feed-forward and a
first-order velocity loop (so the actual position lags the target as a tuned servo does), speed and
acceleration limits, following-error supervision with the window and timeout of 0x6065/0x6066, a
quick-stop ramp, and error codes in 0x603F. Time is passed in; the model never reads a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cell.io.ethercat.cia402 import (
    CW_FAULT_RESET_BIT,
    MODE_CSP,
    SW_CSP_FOLLOWING,
    SW_FOLLOWING_ERROR,
    SW_REMOTE,
    SW_TARGET_REACHED,
    SW_VOLTAGE_ENABLED,
    SW_WARNING,
    DriveState,
)

# Error codes (0x603F), CiA 402 / CiA 301 emergency codes.
ERR_NONE = 0x0000
ERR_FOLLOWING_ERROR = 0x8611
ERR_SYNC_WATCHDOG = 0x8130  # life guard / process data watchdog
ERR_OVERCURRENT = 0x2310
ERR_OVERVOLTAGE = 0x3210
ERR_OVERTEMPERATURE = 0x4310
ERR_ENCODER = 0x7305

_STATUS = {
    DriveState.NOT_READY_TO_SWITCH_ON: 0x0000,
    DriveState.SWITCH_ON_DISABLED: 0x0040,
    DriveState.READY_TO_SWITCH_ON: 0x0021,
    DriveState.SWITCHED_ON: 0x0023,
    DriveState.OPERATION_ENABLED: 0x0027,
    DriveState.QUICK_STOP_ACTIVE: 0x0007,
    DriveState.FAULT_REACTION_ACTIVE: 0x000F,
    DriveState.FAULT: 0x0008,
}


@dataclass(frozen=True)
class DriveModelParams:
    """How the emulated drive and motor behave; counts are the drive's user units."""

    counts_per_motor_rev: int = 10000
    max_motor_speed_rpm: float = 6000.0
    max_accel_counts_s2: float = 2.0e8  # torque limit seen as acceleration of motor + reflected load
    position_gain_per_s: float = 150.0  # position loop P gain (Kp)
    velocity_feedforward: float = 0.95  # share of the target's own velocity fed forward
    velocity_time_constant_s: float = 0.0015  # velocity loop as a first-order lag
    following_error_window_counts: int = 30000  # 0x6065
    following_error_timeout_s: float = 0.010  # 0x6066 (10 ms)
    quick_stop_decel_counts_s2: float = 1.0e7  # 0x6085
    fault_reaction_s: float = 0.002  # time spent in fault reaction active before fault
    startup_s: float = 0.001  # time in "not ready to switch on" after power-up

    @property
    def max_speed_counts_s(self) -> float:
        """The motor's speed limit in counts per second."""
        return self.max_motor_speed_rpm / 60.0 * self.counts_per_motor_rev


class Cia402DriveModel:
    """A servo drive: power state machine plus position loop, stepped once per cycle by the caller.

    ``step(controlword, target, dt)`` consumes what the master wrote and advances the drive by ``dt``;
    the properties give what the master reads back. ``raise_fault(code)`` injects a drive fault; a fault
    reset (a rising edge of controlword bit 7) clears it. ``freeze`` makes the feedback stop changing
    (a dead encoder) without telling the state machine.
    """

    def __init__(self, params: DriveModelParams | None = None, position_counts: int = 0) -> None:
        self.params = params or DriveModelParams()
        self.state = DriveState.NOT_READY_TO_SWITCH_ON
        self.position = float(position_counts)
        self.velocity = 0.0
        self.mode = 0
        self.error_code = ERR_NONE
        self.target = int(position_counts)
        self.frozen = False
        self._frozen_position = int(position_counts)
        self._last_target = int(position_counts)
        self._prev_cw = 0
        self._fe_time = 0.0
        self._state_time = 0.0
        self._following_error = False
        self._pending_fault = ERR_NONE

    # --- what the master reads -----------------------------------------------------------------
    @property
    def statusword(self) -> int:
        """0x6041 as the drive reports it."""
        sw = _STATUS[self.state] | SW_REMOTE
        if self.state is not DriveState.NOT_READY_TO_SWITCH_ON:
            sw |= SW_VOLTAGE_ENABLED
        if self.state is DriveState.OPERATION_ENABLED and self.mode == MODE_CSP:
            sw |= SW_CSP_FOLLOWING
            if abs(self.target - self.position) <= 10:
                sw |= SW_TARGET_REACHED
        if self._following_error:
            sw |= SW_FOLLOWING_ERROR
        if self.error_code != ERR_NONE and self.state not in (DriveState.FAULT,
                                                               DriveState.FAULT_REACTION_ACTIVE):
            sw |= SW_WARNING
        return sw

    @property
    def position_actual(self) -> int:
        """0x6064 in counts."""
        return self._frozen_position if self.frozen else round(self.position)

    @property
    def velocity_actual(self) -> int:
        """0x606C in counts per second."""
        return 0 if self.frozen else round(self.velocity)

    @property
    def following_error_counts(self) -> int:
        """0x60F4: target − actual."""
        return self.target - self.position_actual

    # --- what the master and the test harness do ----------------------------------------------
    def raise_fault(self, code: int) -> None:
        """Make the drive fault with error code ``code`` at its next step."""
        self._pending_fault = code

    def displace(self, position_counts: int) -> None:
        """The shaft turned while the drive did not hold it (a quick stop's coast, a released brake, a hand on
        the arm): its position is now ``position_counts``. ValueError while the drive is enabled: its loop
        holds the shaft."""
        if self.state is DriveState.OPERATION_ENABLED:
            raise ValueError("an enabled drive holds its shaft: disable it first")
        self.position = float(position_counts)
        self.velocity = 0.0
        self.target = self._last_target = int(position_counts)
        if not self.frozen:
            self._frozen_position = int(position_counts)

    def freeze(self, frozen: bool = True) -> None:
        """Stop (or restart) the position feedback from changing, as a dead encoder would."""
        if frozen and not self.frozen:
            self._frozen_position = round(self.position)
        self.frozen = frozen

    def set_mode(self, mode: int) -> None:
        """0x6060, written over SDO during bring-up."""
        self.mode = mode

    # --- the drive's cycle ---------------------------------------------------------------------
    def step(self, controlword: int, target_counts: int, dt_s: float) -> None:
        """Take the master's controlword and target, and advance the drive by ``dt_s`` seconds."""
        p = self.params
        self._state_time += dt_s
        rising_reset = bool(controlword & CW_FAULT_RESET_BIT) and not (self._prev_cw & CW_FAULT_RESET_BIT)
        self._prev_cw = controlword
        if self._pending_fault != ERR_NONE and self.state not in (DriveState.FAULT,
                                                                   DriveState.FAULT_REACTION_ACTIVE):
            self.error_code = self._pending_fault
            self._pending_fault = ERR_NONE
            self._enter(DriveState.FAULT_REACTION_ACTIVE)
        self._transition(controlword, rising_reset)

        enabled = self.state is DriveState.OPERATION_ENABLED and self.mode == MODE_CSP
        feedback = self.position_actual  # what the loop sees: frozen if the encoder is dead
        if enabled:
            # The setpoint latched at this cycle's SYNC0 is used from the next interpolation period on:
            # the loop closes on the previous target and feeds the new increment's velocity forward.
            self.target = int(target_counts)
            target_velocity = (self.target - self._last_target) / dt_s if dt_s > 0 else 0.0
            v_cmd = (p.velocity_feedforward * target_velocity
                     + p.position_gain_per_s * (self._last_target - feedback))
        elif self.state in (DriveState.QUICK_STOP_ACTIVE, DriveState.FAULT_REACTION_ACTIVE):
            self.target = round(self.position)
            step = p.quick_stop_decel_counts_s2 * dt_s
            v_cmd = self.velocity - math.copysign(min(step, abs(self.velocity)), self.velocity)
        else:
            self.target = round(self.position)
            v_cmd = 0.0
        self._last_target = self.target if enabled else round(self.position)
        self._integrate(v_cmd, dt_s, ramp=not enabled)

        # Following-error supervision (0x6065 window held longer than 0x6066).
        window = p.following_error_window_counts
        self._following_error = enabled and abs(self.target - self.position_actual) > window
        self._fe_time = self._fe_time + dt_s if self._following_error else 0.0
        if self._fe_time > p.following_error_timeout_s and self.state is DriveState.OPERATION_ENABLED:
            self.error_code = ERR_FOLLOWING_ERROR
            self._enter(DriveState.FAULT_REACTION_ACTIVE)

        if self.state is DriveState.QUICK_STOP_ACTIVE and self.velocity == 0.0:
            self._enter(DriveState.SWITCH_ON_DISABLED)
        if self.state is DriveState.FAULT_REACTION_ACTIVE and self._state_time >= p.fault_reaction_s:
            self._enter(DriveState.FAULT)

    def _integrate(self, v_cmd: float, dt_s: float, *, ramp: bool) -> None:
        p = self.params
        vmax = p.max_speed_counts_s
        v_cmd = max(-vmax, min(vmax, v_cmd))
        if ramp:
            new_v = v_cmd  # ramps and stops are computed in velocity directly
        else:
            alpha = 1.0 - math.exp(-dt_s / p.velocity_time_constant_s)
            new_v = self.velocity + alpha * (v_cmd - self.velocity)
        dv_max = p.max_accel_counts_s2 * dt_s
        new_v = max(self.velocity - dv_max, min(self.velocity + dv_max, new_v))
        self.position += 0.5 * (self.velocity + new_v) * dt_s
        self.velocity = new_v
        if ramp and abs(self.velocity) < 1e-9:
            self.velocity = 0.0

    def _enter(self, state: DriveState) -> None:
        self.state = state
        self._state_time = 0.0

    def _transition(self, cw: int, rising_reset: bool) -> None:
        s = self.state
        so, ev, qs, eo = bool(cw & 0x1), bool(cw & 0x2), bool(cw & 0x4), bool(cw & 0x8)
        if s is DriveState.NOT_READY_TO_SWITCH_ON:
            if self._state_time >= self.params.startup_s:
                self._enter(DriveState.SWITCH_ON_DISABLED)
            return
        if s is DriveState.FAULT:
            if rising_reset:
                self.error_code = ERR_NONE
                self._fe_time = 0.0
                self._enter(DriveState.SWITCH_ON_DISABLED)
            return
        if s is DriveState.FAULT_REACTION_ACTIVE:
            return
        if not ev:
            if s is not DriveState.SWITCH_ON_DISABLED:
                self._enter(DriveState.SWITCH_ON_DISABLED)
            return
        if not qs:  # quick stop command (enable voltage, quick stop bit low)
            if s is DriveState.OPERATION_ENABLED:
                self._enter(DriveState.QUICK_STOP_ACTIVE)
            elif s in (DriveState.READY_TO_SWITCH_ON, DriveState.SWITCHED_ON):
                self._enter(DriveState.SWITCH_ON_DISABLED)
            return
        if s is DriveState.QUICK_STOP_ACTIVE:
            return  # finishes its ramp, then switch-on disabled
        # ev and qs are high from here on.
        if not so:  # shutdown
            if s in (DriveState.SWITCH_ON_DISABLED, DriveState.SWITCHED_ON, DriveState.OPERATION_ENABLED):
                self._enter(DriveState.READY_TO_SWITCH_ON)
            return
        if s is DriveState.READY_TO_SWITCH_ON:
            self._enter(DriveState.SWITCHED_ON)
        elif s is DriveState.SWITCHED_ON and eo:
            self._last_target = round(self.position)
            self._enter(DriveState.OPERATION_ENABLED)
        elif s is DriveState.OPERATION_ENABLED and not eo:
            self._enter(DriveState.SWITCHED_ON)

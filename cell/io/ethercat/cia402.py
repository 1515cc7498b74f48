"""CiA 402 (IEC 61800-7-201) drive profile: pure functions over a drive's process data.

The master side: decode a statusword, choose the next controlword on the way to a wanted power state,
hold the target equal to the actual position until the drive reports operation enabled, scale counts to
arm radians through the gearbox, and detect a following error. Nothing here touches a bus or a clock.
Facts are those of DESIGN.md §7.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from cell.config.schema import DriveConfig

# Controlword commands (bits 0..3 and 7).
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET_BIT = 0x0080

# Statusword bits.
SW_READY_TO_SWITCH_ON = 1 << 0
SW_SWITCHED_ON = 1 << 1
SW_OPERATION_ENABLED = 1 << 2
SW_FAULT = 1 << 3
SW_VOLTAGE_ENABLED = 1 << 4
SW_QUICK_STOP = 1 << 5  # 0 = quick stop active
SW_SWITCH_ON_DISABLED = 1 << 6
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11
SW_CSP_FOLLOWING = 1 << 12  # CSP: the drive follows the target position
SW_FOLLOWING_ERROR = 1 << 13

MODE_CSP = 8


class DriveState(enum.IntEnum):
    """The CiA 402 power state machine's states, as decoded from the statusword."""

    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7
    UNKNOWN = 8


def decode_statusword(statusword: int) -> DriveState:
    """The power state a statusword reports (the masks of CiA 402 / DESIGN.md §7)."""
    sw = statusword & 0xFFFF
    if sw & 0x4F == 0x00:
        return DriveState.NOT_READY_TO_SWITCH_ON
    if sw & 0x4F == 0x40:
        return DriveState.SWITCH_ON_DISABLED
    if sw & 0x6F == 0x21:
        return DriveState.READY_TO_SWITCH_ON
    if sw & 0x6F == 0x23:
        return DriveState.SWITCHED_ON
    if sw & 0x6F == 0x27:
        return DriveState.OPERATION_ENABLED
    if sw & 0x6F == 0x07:
        return DriveState.QUICK_STOP_ACTIVE
    if sw & 0x4F == 0x0F:
        return DriveState.FAULT_REACTION_ACTIVE
    if sw & 0x4F == 0x08:
        return DriveState.FAULT
    return DriveState.UNKNOWN


class Goal(enum.IntEnum):
    """What the master wants the drive to do."""

    DISABLED = 0  # switch on disabled, no torque
    ENABLED = 1  # operation enabled, following the target
    QUICK_STOP = 2  # brake along the quick-stop ramp, then hold disabled
    FAULT_RESET = 3  # acknowledge a fault (needs a rising edge of bit 7)


def next_controlword(state: DriveState, goal: Goal, previous_controlword: int) -> int:
    """The controlword that moves a drive in ``state`` one step toward ``goal``.

    Enabling walks shutdown → switch on → enable operation, one transition per cycle as CiA 402 asks.
    A fault reset raises bit 7 only if it was low in ``previous_controlword``, so every call after a
    reset cycle first drops the bit, giving the rising edge the drive needs.
    """
    if goal is Goal.FAULT_RESET:
        if state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
            if previous_controlword & CW_FAULT_RESET_BIT:
                return CW_DISABLE_VOLTAGE  # drop the bit so the next call can raise it again
            return CW_DISABLE_VOLTAGE | CW_FAULT_RESET_BIT
        return CW_DISABLE_VOLTAGE
    if state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
        return CW_DISABLE_VOLTAGE  # stay; only an explicit reset leaves a fault
    if goal is Goal.DISABLED:
        return CW_DISABLE_VOLTAGE
    if goal is Goal.QUICK_STOP:
        if state in (DriveState.OPERATION_ENABLED, DriveState.QUICK_STOP_ACTIVE):
            return CW_QUICK_STOP
        return CW_DISABLE_VOLTAGE
    # goal ENABLED
    if state is DriveState.SWITCH_ON_DISABLED:
        return CW_SHUTDOWN
    if state is DriveState.READY_TO_SWITCH_ON:
        return CW_SWITCH_ON
    if state in (DriveState.SWITCHED_ON, DriveState.OPERATION_ENABLED):
        return CW_ENABLE_OPERATION
    if state is DriveState.QUICK_STOP_ACTIVE:
        return CW_DISABLE_VOLTAGE  # leave quick stop through switch-on disabled
    return CW_DISABLE_VOLTAGE


def target_for(state: DriveState, wanted_counts: int, actual_counts: int) -> int:
    """The target position to send: the actual position until the drive is operation enabled.

    A drive switching on jumps to whatever target it holds; keeping target = actual makes that jump zero.
    """
    return wanted_counts if state is DriveState.OPERATION_ENABLED else actual_counts


@dataclass(frozen=True)
class PositionScaling:
    """Drive counts ↔ arm radians, from the drive's own scaling objects and the gearbox.

    A drive reports positions in user units; with encoder resolution 0x608F (increments per motor
    revolutions), gear ratio 0x6091 (motor revs per shaft revs) and feed constant 0x6092 (user units per
    shaft revs), one motor turn is ``increments/motor_revs`` encoder increments and one user unit is
    ``(feed/shaft_revs)`` per shaft turn. The arm turns once per ``reduction`` motor turns.
    """

    counts_per_motor_rev: float
    reduction: float
    zero_offset_counts: int = 0

    @classmethod
    def from_drive_objects(cls, encoder_increments: int, motor_revs: int, gear_motor_revs: int,
                           gear_shaft_revs: int, feed: int, feed_shaft_revs: int, reduction: float,
                           zero_offset_counts: int = 0) -> PositionScaling:
        """Scaling from what a drive reports in 0x608F, 0x6091 and 0x6092.

        User units per motor turn = feed/feed_shaft_revs × gear_shaft_revs/gear_motor_revs. The encoder
        resolution does not enter: it says how finely the drive measures, not what a count means.
        """
        for name, v in (("motor_revs", motor_revs), ("gear_motor_revs", gear_motor_revs),
                        ("gear_shaft_revs", gear_shaft_revs), ("feed_shaft_revs", feed_shaft_revs),
                        ("feed", feed), ("encoder_increments", encoder_increments)):
            if v <= 0:
                raise ValueError(f"drive scaling object {name} = {v} must be positive")
        per_motor_rev = (feed / feed_shaft_revs) * (gear_shaft_revs / gear_motor_revs)
        return cls(per_motor_rev, reduction, zero_offset_counts)

    @classmethod
    def from_config(cls, drive: DriveConfig, zero_offset_counts: int = 0) -> PositionScaling:
        """The scaling the configuration gives a drive (``counts_per_motor_rev`` through the ``reduction``),
        with the arm's zero at ``zero_offset_counts``; what a drive's own objects must agree with."""
        return cls(float(drive.counts_per_motor_rev), drive.reduction, zero_offset_counts)

    @classmethod
    def for_arms(cls, drive: DriveConfig) -> tuple[PositionScaling, PositionScaling, PositionScaling]:
        """The configured scaling of each of the three arms' drives, each with its own zero offset."""
        z = drive.zero_offset_counts
        return (cls.from_config(drive, int(z[0])), cls.from_config(drive, int(z[1])),
                cls.from_config(drive, int(z[2])))

    @property
    def counts_per_rad(self) -> float:
        """Counts per radian of the arm."""
        return self.counts_per_motor_rev * self.reduction / (2.0 * math.pi)

    def to_rad(self, counts: int) -> float:
        """Arm angle (rad) of a drive position (counts)."""
        return (counts - self.zero_offset_counts) / self.counts_per_rad

    def to_counts(self, rad: float) -> int:
        """Drive position (counts, rounded to nearest) of an arm angle (rad)."""
        return round(rad * self.counts_per_rad) + self.zero_offset_counts

    def velocity_to_rad_s(self, counts_per_s: float) -> float:
        """Arm velocity (rad/s) of a drive velocity in counts per second."""
        return counts_per_s / self.counts_per_rad


def following_error_exceeded(target_counts: int, actual_counts: int, window_counts: int) -> bool:
    """True when |target − actual| exceeds the following-error window (0x6065)."""
    return abs(target_counts - actual_counts) > window_counts

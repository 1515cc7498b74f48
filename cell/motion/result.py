"""The one result of every planner in :mod:`cell.motion`: a status, the samples to run, and why not.

A planner never raises for a target the robot cannot serve; it returns a :class:`PlannedMove` whose
:class:`PlanStatus` says why, so the state machine can record the reason and go on. The rest-to-rest
planners (:mod:`cell.motion.pick`) and the moves that meet or leave the belt (:mod:`cell.motion.intercept`)
return the same type: an ``OK`` move carries its sampled :class:`~cell.motion.profile.JointProfile` (joint
and Cartesian samples, one per cycle period) and the limit check it passed.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from cell.motion.profile import JointProfile, ProfileReport
from cell.motion.trajectory import FloatArray, RuckigPath, SplinePath

_NO_SAMPLES: FloatArray = np.zeros((0, 3))
_NO_SAMPLES.flags.writeable = False


class PlanStatus(enum.Enum):
    """Why a move can or cannot be run."""

    OK = "ok"
    UNREACHABLE = "outside the workspace"
    JOINT_LIMIT = "beyond a joint's range"
    NEAR_SINGULARITY = "too close to a singularity"
    LIMITS = "cannot be timed within the joint limits"
    RUCKIG_FAILED = "ruckig found no trajectory"


@dataclass(frozen=True)
class PlannedMove:
    """A planned move, or why there is none.

    ``status`` says whether it may be run; ``profile`` holds its samples (joint and Cartesian, one per cycle
    period) once it was sampled, ``path`` the path it samples where there is one (a belt-matched move has
    none: its samples are a path plus an offset), ``report`` the limit check, ``detail`` why it failed.
    """

    status: PlanStatus
    path: SplinePath | RuckigPath | None = None
    profile: JointProfile | None = None
    report: ProfileReport | None = None
    detail: str = ""

    @property
    def ok(self) -> bool:
        """True when the move may be run."""
        return self.status is PlanStatus.OK

    @property
    def duration_s(self) -> float:
        """Time from the first sample to the last (0 when there are none)."""
        return 0.0 if self.profile is None else self.profile.duration_s

    @property
    def position_mm(self) -> FloatArray:
        """The Cartesian samples (robot frame, mm), shape (n, 3); none (shape (0, 3)) without a profile.

        Allocation-free: the profile's own array, or one shared read-only empty array.
        """
        return _NO_SAMPLES if self.profile is None else self.profile.position_mm

    @property
    def samples(self) -> int:
        """Number of samples (one per cycle period)."""
        return 0 if self.profile is None else len(self.profile.position_mm)

    @property
    def period_s(self) -> float:
        """The sampling period (0 without a profile)."""
        return 0.0 if self.profile is None else self.profile.period_s

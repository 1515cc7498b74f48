"""The delta robot's motion core: kinematics, the Pi-shaped pick path, sampled profiles and their check, the
moves that meet and leave the moving belt, and the belt tracking they follow.

Everything here is pure but the :class:`BeltTracker` (a window of encoder counts): no clock, no I/O, inputs
in, results (with status codes) out. Every planner returns a :class:`PlannedMove`.
"""

from cell.motion.belt import BeltTracker, Frames
from cell.motion.intercept import (
    plan_approach,
    plan_place,
    smoothstep,
    smoothstep_integral,
    speed_match_offset,
    vertical_profile,
)
from cell.motion.kinematics import (
    DeltaGeometry,
    FKResult,
    IKResult,
    UnreachableError,
    WorkspaceCheck,
    WorkspaceStatus,
    check_workspace,
    forward_kinematics,
    inverse_kinematics,
    jacobian,
    jacobian_condition,
    joint_velocity,
)
from cell.motion.pick import (
    MotionSettings,
    PickPlan,
    plan_line_move,
    plan_pi_move,
    plan_pick,
    settings_reaching,
    stretch_until_ok,
)
from cell.motion.profile import JointProfile, ProfileReport, Quantity, Violation, check_profile, sample_path
from cell.motion.result import PlannedMove, PlanStatus
from cell.motion.trajectory import JointLimits, PathKind, RuckigPath, SplinePath, pi_waypoints, spline_pi_path

__all__ = [
    "BeltTracker",
    "DeltaGeometry",
    "FKResult",
    "Frames",
    "IKResult",
    "JointLimits",
    "JointProfile",
    "MotionSettings",
    "PathKind",
    "PickPlan",
    "PlanStatus",
    "PlannedMove",
    "ProfileReport",
    "Quantity",
    "RuckigPath",
    "SplinePath",
    "UnreachableError",
    "Violation",
    "WorkspaceCheck",
    "WorkspaceStatus",
    "check_profile",
    "check_workspace",
    "forward_kinematics",
    "inverse_kinematics",
    "jacobian",
    "jacobian_condition",
    "joint_velocity",
    "pi_waypoints",
    "plan_approach",
    "plan_line_move",
    "plan_pi_move",
    "plan_pick",
    "plan_place",
    "sample_path",
    "settings_reaching",
    "smoothstep",
    "smoothstep_integral",
    "speed_match_offset",
    "spline_pi_path",
    "stretch_until_ok",
    "vertical_profile",
]

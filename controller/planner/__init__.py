"""Joint trajectories under limits: free moves, followed logs, retargets and live re-plans (DESIGN.md, "The
singularity"). The package's public names; the work is in its modules."""
from controller.kinematics import UnreachableError
from controller.planner.joint_trajectory import JointTrajectory
from controller.planner.limits import Limits
from controller.planner.online import JointState, OnlinePlan, OnlinePlanner
from controller.planner.planner import MAX_FOLLOW_SPEED, Planner
from controller.planner.report import BoundWindow, PlanReport

__all__ = ["Planner", "Limits", "JointTrajectory", "PlanReport", "BoundWindow", "UnreachableError", "JointState",
           "OnlinePlan", "OnlinePlanner", "MAX_FOLLOW_SPEED"]

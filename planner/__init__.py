"""Motion planning for calibration: UR kinematics, view design, checks and predictions."""

from planner.checks import Plan
from planner.limits import MotionLimits
from planner.plan import check, plan
from solver.documents.plan_request import PlanError, PlanRequest

__all__ = ["MotionLimits", "Plan", "PlanError", "PlanRequest", "check", "plan"]

"""Motion planning for calibration: UR kinematics, view design, checks and predictions."""

from planner.plan import Plan, PlanError, PlanRequest, check, plan

__all__ = ["Plan", "PlanError", "PlanRequest", "check", "plan"]

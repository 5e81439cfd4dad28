"""The routine's command-line options, shared by ``motioncal calibrate`` (local and
``--server``) and ``motioncal demo``: what the operator gave, nothing else, so that
every default is the plan request's or the motion limits' own."""

from __future__ import annotations

import argparse
from typing import Any

from solver.documents.plan_request import PlanLimits, PlanOptions
from solver.poses import pose_to_matrix

ROUTINE_METHODS = ("affine", "refine", "stereo")
"""The solver methods a calibration run can use: those that need only the tracked
scene. ``target`` needs a known board in view, which the routine neither asks for
nor detects, so it is offered by ``motioncal solve`` only."""


def add_routine_arguments(p: argparse.ArgumentParser) -> None:
    """Options shared with ``motioncal demo``. No defaults here: an option not given
    keeps the plan request's default (:class:`~solver.documents.plan_request.PlanOptions`)
    or the motion limits' (:class:`~solver.documents.plan_request.PlanLimits`)."""
    d, lim = PlanOptions(), PlanLimits()
    p.add_argument("--views", type=int, help=f"positions including the start (default {d.n_views})")
    p.add_argument(
        "--method",
        default="auto",
        choices=[*ROUTINE_METHODS, "auto"],
        help="the solver's method (default auto: the rig's closed form, then refine)",
    )
    p.add_argument(
        "--scene-distance",
        type=float,
        help=f"m along the optical axis (default {d.scene_distance})",
    )
    p.add_argument("--scene-radius", type=float, help=f"m (default {d.scene_radius})")
    p.add_argument("--speed", type=float, help=f"tool speed cap, m/s (default {lim.max_speed})")
    p.add_argument(
        "--acceleration",
        type=float,
        help=f"tool acceleration cap, m/s^2 (default {lim.max_acceleration})",
    )
    p.add_argument("--seed", type=int, help=f"planner seed (default {d.seed})")
    p.add_argument(
        "--mount",
        choices=["hand", "fixed"],
        help="where the camera is: on the tool (default), or fixed in the cell watching a "
        "scene the tool carries (eye-to-hand, docs/eye_to_hand.md; a simulated one is "
        "--camera 'sim?mount=fixed')",
    )
    p.add_argument(
        "--camera-pose",
        type=_pose,
        metavar="X,Y,Z,RX,RY,RZ",
        help="--mount fixed: the camera's nominal pose in the base frame (T_base_camera as "
        "a UR pose, m and rad; a simulated fixed camera says its own)",
    )


def _pose(text: str) -> list[float]:
    values = [float(v) for v in text.split(",")]
    if len(values) != 6:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z,RX,RY,RZ, got {text!r}")
    return values


def plan_fields(args: argparse.Namespace) -> dict[str, Any]:
    """The plan request fields the operator gave on the command line."""
    given = {
        "n_views": args.views,
        "scene_distance": args.scene_distance,
        "scene_radius": args.scene_radius,
        "seed": args.seed,
        "mount": getattr(args, "mount", None),
    }
    pose = getattr(args, "camera_pose", None)
    if pose is not None:
        given["T_base_camera_nominal"] = pose_to_matrix(pose).tolist()
    return {k: v for k, v in given.items() if v is not None}

"""motioncal plan: plan calibration motions for a UR arm, or check given poses.

    motioncal plan --robot ur5e --start X,Y,Z,RX,RY,RZ --scene-distance 0.5 [--views N] [--json]
    motioncal plan --start X,Y,Z,RX,RY,RZ --accuracy 0.1deg,1mm,0.2%   # the fewest views
    motioncal plan --check POSES.json [--robot ...] [--json]
    motioncal plan --mount fixed --camera-pose X,Y,Z,RX,RY,RZ --start ...   # eye-to-hand

``POSES.json`` is a plan document (``{"poses": [[x, y, z, rx, ry, rz], ...]}``,
what ``--json`` prints) or a ``motioncal.observations/1`` file (its views'
``tcp_pose``; its image size and rig are used). Poses are ``T_base_tcp`` in
UR's form (metres, rotation vector in radians), the first being the start;
views are numbered from 1 (view 1 is the start). ``--camera-mount`` is the
camera's pose in the TCP frame (``T_tcp_camera``), as a UR pose means it.
``--mount fixed`` plans for a camera fixed in the cell watching a scene the tool
carries (eye-to-hand, :mod:`planner.eye_to_hand`): ``--camera-pose`` is then the
camera's nominal pose in the base frame (``T_base_camera``, a UR pose), required,
and ``--camera-mount`` does not apply. ``--accuracy`` asks for the fewest views whose
predicted 1-sigma (the refinement's Cramér-Rao bound) of the hand-eye rotation, the
camera centre and fx reach it, or the verdict ``accuracy_unreachable`` with what the
best plan reaches.
Exit status: 0 verdict ``ok``, 3 another verdict, 2 bad input (the field named).
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

import numpy as np

from planner import Plan, PlanError, check, plan
from planner.kinematics import UR_MODELS
from planner.margins import DEFAULT_ACCURACY
from service.client import ServiceError, remote_check, remote_plan
from service.commands.common import (
    EXIT_OK,
    EXIT_VERDICT,
    POSE_UNITS,
    BadInputError,
    add_server_options,
    fail,
    parse_image_size,
    read_json_file,
    unit_hint,
)
from solver.documents.observations import FORMAT, ObservationError, parse_observations
from solver.documents.plan_request import PlanLimits, PlanOptions, PlanRequest
from solver.poses import pose_to_matrix

_FIGURES = (
    ("rotation_deg", "deg rotation"),
    ("camera_centre_mm", "mm camera centre"),
    ("fx_pct", "% fx"),
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plan",
        help="plan calibration motions (or --check given poses)",
        description=__doc__.split("\n\n")[0],
    )
    # No defaults here: an option not given leaves the plan request's own default
    # (solver/documents/plan_request.py), shown in the help.
    d = PlanOptions()
    lim = PlanLimits()
    p.add_argument("--robot", choices=sorted(UR_MODELS), help=f"the UR model (default {d.robot})")
    p.add_argument(
        "--start",
        metavar="X,Y,Z,RX,RY,RZ",
        help="start TCP pose T_base_tcp as a UR pose (m, rad); required unless --check",
    )
    p.add_argument(
        "--check",
        metavar="POSES.json",
        help="check these poses instead of planning (default: plan)",
    )
    p.add_argument("--views", type=int, help=f"positions including the start (default {d.n_views})")
    p.add_argument(
        "--method",
        choices=["affine", "stereo"],
        help=f"the closed form the plan is designed for (default {d.method})",
    )
    p.add_argument(
        "--scene-distance",
        type=float,
        help=f"m along the optical axis at the start (default {d.scene_distance})",
    )
    p.add_argument(
        "--scene-centre",
        metavar="X,Y,Z",
        help="scene centre in the base frame, m (default: on the optical axis at --scene-distance)",
    )
    p.add_argument("--scene-radius", type=float, help=f"m (default {d.scene_radius})")
    p.add_argument(
        "--camera-mount",
        metavar="X,Y,Z,RX,RY,RZ",
        help="the camera's nominal pose in the TCP frame, T_tcp_camera, as a UR pose (m, "
        "rad: where the camera sits on the flange, as a bracket drawing gives it; default "
        "camera axes = TCP axes)",
    )
    p.add_argument(
        "--mount",
        choices=["hand", "fixed"],
        help=f"the camera on the tool, or fixed in the cell watching a scene the tool carries "
        f"(eye-to-hand; default {d.mount})",
    )
    p.add_argument(
        "--camera-pose",
        metavar="X,Y,Z,RX,RY,RZ",
        help="--mount fixed: the camera's nominal pose in the base frame, T_base_camera, as a "
        "UR pose (m, rad); required with it",
    )
    p.add_argument(
        "--image-size",
        metavar="WxH",
        help="px (default {}x{})".format(*d.image_size),
    )
    p.add_argument(
        "--fov", help="horizontal,vertical field of view (deg, default {},{})".format(*d.fov_deg)
    )
    p.add_argument("--max-speed", type=float, help=f"m/s (default {lim.max_speed})")
    p.add_argument("--max-acceleration", type=float, help=f"m/s^2 (default {lim.max_acceleration})")
    p.add_argument(
        "--workspace-min",
        metavar="X,Y,Z",
        help="lower corner of the workspace box, m, base frame (default {})".format(
            ",".join(f"{v:g}" for v in lim.workspace_min)
        ),
    )
    p.add_argument(
        "--workspace-max",
        metavar="X,Y,Z",
        help="upper corner of the workspace box, m, base frame (default {})".format(
            ",".join(f"{v:g}" for v in lim.workspace_max)
        ),
    )
    p.add_argument(
        "--noise", type=float, help=f"pixel noise for the prediction (px, default {d.noise_px})"
    )
    p.add_argument("--seed", type=int, help=f"the planner's random seed (default {d.seed})")
    p.add_argument(
        "--accuracy",
        metavar="ROT,CENTRE,FX",
        help="plan the fewest views whose predicted 1-sigma reach this, e.g. 0.1deg,1mm,0.2%% "
        "(any of the three; --views is then where the search starts; default: --views views "
        "designed for {:g}deg,{:g}mm,{:g}%%)".format(*DEFAULT_ACCURACY),
    )
    p.add_argument("--json", action="store_true", help="print the plan document as JSON")
    add_server_options(p, "plan on a running motioncal service")
    p.set_defaults(func=run)


def _numbers(text: str | None, count: int, option: str) -> list[float] | None:
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise BadInputError(
            f"{option}: expected {count} comma-separated numbers, got {text!r}"
        ) from None
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise BadInputError(f"{option}: expected {count} comma-separated numbers, got {text!r}")
    hint = unit_hint(values) if count == 6 else None
    if hint is not None:
        raise BadInputError(f"{option}: {hint}; got {text!r}")
    return values


def _read_poses(path: str) -> tuple[list[list[float]], dict[str, Any]]:
    """Poses from a plan document or an observations file, and request fields it implies."""
    doc = read_json_file(path)
    if isinstance(doc, dict) and doc.get("format") == FORMAT:
        try:
            obs = parse_observations(doc)
        except ObservationError as exc:
            raise BadInputError(f"{path}: {exc}") from None
        missing = [i for i, v in enumerate(obs.views) if v.tcp_pose is None]
        if missing:
            raise BadInputError(f"{path}: views[{missing[0]}].tcp_pose: required to check poses")
        implied = {
            "image_size": obs.image_size,
            "method": "stereo" if obs.rig == "stereo" else None,
        }
        return [list(v.tcp_pose) for v in obs.views if v.tcp_pose is not None], implied
    if not isinstance(doc, dict) or "poses" not in doc:
        raise BadInputError(
            f'{path}: poses: expected a plan document with "poses" or a {FORMAT} file'
        )
    poses = doc["poses"]
    if not isinstance(poses, list) or not poses:
        raise BadInputError(f"{path}: poses: expected a non-empty list of [x, y, z, rx, ry, rz]")
    for i, pose in enumerate(poses):
        ok = isinstance(pose, list) and len(pose) == 6
        ok = ok and all(isinstance(v, int | float) and not isinstance(v, bool) for v in pose)
        if not ok or not all(math.isfinite(v) for v in pose):
            raise BadInputError(f"{path}: poses[{i}]: expected 6 finite numbers, got {pose!r}")
        hint = unit_hint(pose)
        if hint is not None:
            raise BadInputError(f"{path}: poses[{i}] (pose {i + 1}): {hint}")
    return poses, {}


def _request(args: argparse.Namespace, start: list[float], implied: dict[str, Any]) -> PlanRequest:
    """The plan request of the options given (the others keep the request's defaults)."""
    limits = {
        "max_speed": args.max_speed,
        "max_acceleration": args.max_acceleration,
        "workspace_min": _numbers(args.workspace_min, 3, "--workspace-min"),
        "workspace_max": _numbers(args.workspace_max, 3, "--workspace-max"),
    }
    mount = _numbers(args.camera_mount, 6, "--camera-mount")  # T_tcp_camera
    T_base_camera = _fixed_camera(args)
    size = None if args.image_size is None else parse_image_size(args.image_size)
    fov = _numbers(args.fov, 2, "--fov")
    fields = {
        "robot": args.robot,
        "scene_distance": args.scene_distance,
        "scene_radius": args.scene_radius,
        "scene_centre_base": _numbers(args.scene_centre, 3, "--scene-centre"),
        "n_views": args.views,
        "method": implied.get("method") or args.method,
        "T_camera_tcp_nominal": None if mount is None else _camera_tcp(mount).tolist(),
        "mount": getattr(args, "mount", None),
        "T_base_camera_nominal": T_base_camera,
        "image_size": implied.get("image_size") or size,
        "fov_deg": fov and (fov[0], fov[1]),
        "noise_px": args.noise,
        "seed": args.seed,
        "accuracy": getattr(args, "accuracy", None),
    }
    given = {k: v for k, v in fields.items() if v is not None}
    given_limits = {k: tuple(v) if isinstance(v, list) else v for k, v in limits.items()}
    given_limits = {k: v for k, v in given_limits.items() if v is not None}
    if given_limits:
        given["limits"] = PlanLimits(**given_limits)
    return PlanRequest(start_pose=start, **given)


def _fixed_camera(args: argparse.Namespace) -> list[list[float]] | None:
    """``T_base_camera_nominal`` of ``--camera-pose``; the two options checked together."""
    pose = _numbers(getattr(args, "camera_pose", None), 6, "--camera-pose")
    fixed = getattr(args, "mount", None) == "fixed"
    if fixed and pose is None:
        raise BadInputError("--camera-pose: required with --mount fixed (T_base_camera)")
    if pose is not None and not fixed:
        raise BadInputError(
            "--camera-pose: only with --mount fixed (a camera on the tool: --camera-mount)"
        )
    if fixed and args.camera_mount is not None:
        raise BadInputError("--camera-mount: a camera fixed in the cell is not on the tool")
    return None if pose is None else pose_to_matrix(pose).tolist()


def _camera_tcp(T_tcp_camera_pose: list[float]) -> np.ndarray:
    """The plan request's ``T_camera_tcp`` of ``--camera-mount`` (``T_tcp_camera``)."""
    T_tcp_camera = pose_to_matrix(T_tcp_camera_pose)
    return np.linalg.inv(T_tcp_camera)


_OPTION = {
    "start_pose": "--start",
    "robot": "--robot",
    "scene_distance": "--scene-distance",
    "scene_radius": "--scene-radius",
    "scene_centre_base": "--scene-centre",
    "n_views": "--views",
    "method": "--method",
    "T_camera_tcp_nominal": "--camera-mount",
    "mount": "--mount",
    "T_base_camera_nominal": "--camera-pose",
    "image_size": "--image-size",
    "fov_deg": "--fov",
    "limits.max_speed": "--max-speed",
    "limits.max_acceleration": "--max-acceleration",
    "limits.workspace_min": "--workspace-min",
    "limits.workspace_max": "--workspace-max",
    "noise_px": "--noise",
    "seed": "--seed",
    "accuracy": "--accuracy",
}


def run(args: argparse.Namespace) -> int:
    try:
        if args.check:
            poses, implied = _read_poses(args.check)
            request = _request(args, [float(v) for v in poses[0]], implied)
            result = (
                remote_check(args.server, poses, request, args.insecure_token)
                if args.server
                else check(poses, request)
            )
        else:
            start = _numbers(args.start, 6, "--start")
            if start is None:
                raise BadInputError("--start: required unless --check is given")
            request = _request(args, start, {})
            result = (
                remote_plan(args.server, request, args.insecure_token)
                if args.server
                else plan(request)
            )
    except (BadInputError, ServiceError) as exc:
        return fail(str(exc))
    except PlanError as exc:
        field = "accuracy" if exc.field.startswith("accuracy.") else exc.field
        where = _OPTION.get(field, exc.field)
        if exc.field.startswith("poses"):
            where = f"{args.check}: {exc.field}"
        return fail(f"{where}: {exc.reason}")
    if args.json:
        print(json.dumps(result.to_document(), indent=2))
    else:
        print(summarise(result))
    return EXIT_OK if result.verdict == "ok" else EXIT_VERDICT


def summarise(result: Plan) -> str:
    """A short human-readable account of a plan or a check."""
    pred = result.predicted
    lines = [f"verdict  {result.verdict}"]
    lines += [f"  - {r}" for r in result.reasons]
    lines.append(f"poses    {len(result.poses)} (base<-TCP: {POSE_UNITS}; pose 1 is the start)")
    for i, pose in enumerate(result.poses):
        lines.append(f"  {i + 1:2d}  " + "  ".join(f"{v:+.4f}" for v in pose))
    err = pred.get("rotation_error_deg")
    if err is not None:
        lines.append(
            f"predicted hand-eye rotation error {err:.3f} deg median, "
            f"{pred['rotation_error_p90_deg']:.3f} deg p90 at {pred['noise_px']:g} px "
            f"({pred['tracks']} tracks, affine camera; solver ok in "
            f"{100 * pred['solver_ok_fraction']:.0f}% of {pred['trials']} trials)"
        )
    bias = pred.get("perspective_bias_deg")
    if bias is not None:
        lines.append(f"predicted affine bias on a pinhole camera {bias:.2f} deg (no noise)")
    s9 = pred.get("eq9_singular_values")
    if s9:
        rel = np.asarray(s9) / s9[0]
        lines.append(f"eq. (9) smallest singular values / largest: {rel[-2]:.3g}, {rel[-1]:.3g}")
    if pred.get("eq10_condition") is not None:
        lines.append(f"eq. (10) condition number {pred['eq10_condition']:.3g}")
    motions = pred.get("motions")
    if motions:
        lines.append(
            f"motions  axes up to {motions['max_axis_angle_deg']:.1f} deg apart, fixed-point "
            f"residual {motions['fixed_point_residual']:.3f}, screw fraction "
            f"{motions['max_screw_fraction']:.2f}"
        )
    lines += _bound_lines(pred)
    if "motion_time_s" in pred:
        lines.append(
            f"travel   {pred['travel_m']:.2f} m, "
            f"{pred['motion_time_s']:.1f} s of motion at the speed caps"
        )
    if "planning_time_s" in pred:
        lines.append(f"planned in {pred['planning_time_s']:.2f} s")
    return "\n".join(lines)


def _bound_lines(pred: dict[str, Any]) -> list[str]:
    """The refinement's predicted 1-sigma, and the fewest-views search's outcome."""
    bound = pred.get("refinement_bound")
    lines = []
    if bound:
        figures = ", ".join(f"{bound[k]:.3g} {name}" for k, name in _FIGURES)
        lines.append(
            f"predicted 1-sigma of the refinement {figures} at {pred['noise_px']:g} px "
            "(its Cramer-Rao bound on these poses)"
        )
    acc = pred.get("accuracy")
    if acc:
        goal = ", ".join(f"{acc['goal'][k]:g} {name}" for k, name in _FIGURES if k in acc["goal"])
        tried = ", ".join(
            f"{n}: {'-' if r is None else f'{r:.2f}x'}"
            for n, r in acc["worst_ratio_by_views"].items()
        )
        outcome = f"reached with {acc['views']} views" if acc["reached"] else "not reached"
        lines.append(f"accuracy {goal}: {outcome} (views tried, worst 1-sigma / goal: {tried})")
    return lines

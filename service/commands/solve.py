"""``motioncal solve OBS.json``: run a solver method on an observations file."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from service.client import ServiceError, remote_solve
from service.commands.common import EXIT_OK, EXIT_VERDICT, BadInputError, fail, read_observations
from solver.methods import METHODS, pick_auto_method, solve


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("solve", help="solve an observations file (motioncal.observations/1)")
    p.add_argument("observations", help="path to a motioncal.observations/1 JSON file")
    p.add_argument("--method", default="auto", choices=[*sorted(METHODS), "auto"])
    p.add_argument(
        "--eq10",
        default="substituted",
        choices=["substituted", "paper"],
        help="affine method: eq. (10) with eq. (9) substituted (default) or as printed",
    )
    p.add_argument(
        "--formula",
        default="auto",
        choices=["auto", "eq22", "eq25"],
        help="stereo method: seed 001's eq. (22) (general motions), eq. (25) (needs the "
        "aspect_ratio prior), or auto (from the motions)",
    )
    p.add_argument(
        "--fundamental",
        metavar="F.json",
        help="stereo method: a known fundamental matrix (JSON 3x3, x_right^T F x_left = 0)",
    )
    p.add_argument("--json", action="store_true", help="print the motioncal.result/1 JSON")
    p.add_argument("--server", metavar="URL", help="solve on a running motioncal service")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        obs = read_observations(args.observations)
    except BadInputError as exc:
        return fail(str(exc))
    options: dict[str, Any] = {}
    method = args.method
    if method == "affine" or (method == "auto" and obs.rig == "mono"):
        options["eq10"] = args.eq10
    resolved = pick_auto_method(obs) if method == "auto" else method
    if resolved == "stereo" or (resolved == "refine" and obs.rig == "stereo"):
        # seed 001's closed form: alone, or as the start of the refinement
        options["formula"] = args.formula
        if args.fundamental:
            try:
                options["F"] = json.loads(Path(args.fundamental).read_text())
            except (OSError, ValueError) as exc:
                return fail(f"{args.fundamental}: cannot read a 3x3 JSON matrix: {exc}")
    try:
        if args.server:
            result = remote_solve(args.server, obs, method, args.eq10)
        else:
            result = solve(obs, method, **options)
    except (KeyError, ValueError, ServiceError) as exc:
        return fail(str(exc))
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(summarise(result))
    return EXIT_OK if result["verdict"] == "ok" else EXIT_VERDICT


def summarise(result: dict[str, Any]) -> str:
    """A short human-readable summary of a result document."""
    lines = [f"method   {result['method']}", f"verdict  {result['verdict']}"]
    if result["warnings"]:
        lines.append(f"warnings {', '.join(result['warnings'])}")
    intr = result.get("intrinsics") or {}
    if intr.get("model") == "affine":
        lines.append(
            f"affine   k={intr['k']:.2f} px/m  aspect(fy/fx)={intr['aspect_ratio']:.4f}  "
            f"skew(b/c)={intr['skew']:+.4f}  ({intr['projection']})"
        )
    if "K" in intr:
        lines.append("K        " + np.array2string(np.array(intr["K"]), precision=2))
    for cam in ("left", "right"):
        if cam in intr:
            c = intr[cam]
            lines.append(
                f"{cam:8s} alpha={c['alpha']:.2f} k={c['k']:.4f} u0={c['u0']:.2f} "
                f"v0={c['v0']:.2f} px ({c['motions_used']} motions)"
            )
    if "dist" in intr:
        lines.append(f"dist     {np.array2string(np.array(intr['dist']), precision=5)}")
    if intr.get("uncertainty"):
        u = intr["uncertainty"]
        lines.append(
            f"  1-sigma fx {u['fx']:.3g} fy {u['fy']:.3g} cx {u['cx']:.3g} cy {u['cy']:.3g} px"
        )
    hand_eye = result.get("hand_eye") or {}
    if "R_camera_tcp" in hand_eye:
        R = np.array(hand_eye["R_camera_tcp"])
        rv = Rotation.from_matrix(R).as_rotvec()
        lines.append(
            "R_camera_tcp " + np.array2string(R, precision=4).replace("\n", "\n             ")
        )
        lines.append(f"  as rotation vector (rad) {np.array2string(rv, precision=4)}")
    if "t_camera_tcp" in hand_eye:
        lines.append(
            f"t_camera_tcp (m) {np.array2string(np.array(hand_eye['t_camera_tcp']), precision=4)}"
        )
    if hand_eye.get("uncertainty"):
        u = hand_eye["uncertainty"]
        lines.append(
            f"  1-sigma rotation {u['rotation_deg']:.3g} deg, "
            f"translation {1000 * u['translation_m']:.3g} mm"
        )
    if result.get("points_tcp"):
        lines.append(f"points   {len(result['points_tcp'])} reconstructed (TCP frame of view 1, m)")
    d = result.get("diagnostics", {})
    for key in (
        "views",
        "complete_tracks",
        "dropped_incomplete",
        "affine_rms_px",
        "euclidean_rms_px",
        "planar_ratio",
        "eq9_nullspace_gap",
        "eq10_condition",
        "reprojection_rms_px",
        "inlier_observations",
    ):
        if key in d and d[key] is not None:
            value = d[key]
            lines.append(
                f"  {key:20s} {value:.4g}" if isinstance(value, float) else f"  {key:20s} {value}"
            )
    if d.get("excluded_tracks"):
        lines.append(f"  excluded tracks      {[e['track'] for e in d['excluded_tracks']]}")
    pose = d.get("robot_pose") or {}
    if pose.get("modelled"):
        lines.append(
            f"  robot pose corrections RMS {pose['correction_rms_deg']:.3g} deg, "
            f"{pose['correction_rms_mm']:.3g} mm (prior {pose['prior_sigma_deg']:.3g} deg, "
            f"{pose['prior_sigma_mm']:.3g} mm)"
        )
    return "\n".join(lines)

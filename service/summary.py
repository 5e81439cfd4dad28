"""A ``motioncal.result/1`` document as the few lines the CLI prints.

Used by ``motioncal solve`` and ``motioncal calibrate`` (local or ``--server``).
The estimates are read through :func:`solver.documents.result.decode_result`,
so a mono camera, a refined stereo rig and seed 001's closed form all print:
each camera's ``K`` and distortion with their 1-sigma (the closed form in seed
001's eq. (3) parameters ``alpha``, ``k``, ``u0``, ``v0``), the hand-eye
``T_camera_tcp`` and a stereo rig's ``T_right_left`` with its baseline.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from solver.documents.result import Camera, Estimates, Rigid, decode_result

DIAGNOSTICS = (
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
)
"""The diagnostics the summary shows when the result has them."""


def summarise(result: dict[str, Any]) -> str:
    """A short human-readable summary of a result document."""
    est = decode_result(result)
    lines = [f"method   {est.method}", f"verdict  {est.verdict}"]
    if result["warnings"]:
        lines.append(f"warnings {', '.join(result['warnings'])}")
    lines += _camera_lines(est)
    lines += _rigid_lines(est)
    if result.get("points_tcp"):
        lines.append(f"points   {len(result['points_tcp'])} reconstructed (TCP frame of view 1, m)")
    lines += _diagnostic_lines(result.get("diagnostics") or {})
    return "\n".join(lines)


def _camera_lines(est: Estimates) -> list[str]:
    lines = []
    if est.affine is not None:
        a = est.affine
        lines.append(
            f"affine   k={a.k:.2f} px/m  aspect(fy/fx)={a.aspect_ratio:.4f}  "
            f"skew(b/c)={a.skew:+.4f}  ({a.projection})"
        )
    for name, cam in est.cameras.items():
        if cam.motions_used is not None:  # seed 001's closed form, in its eq. (3) terms
            lines.append(
                f"{name:8s} alpha={cam.fx:.2f} k={cam.fy / cam.fx:.4f} u0={cam.cx:.2f} "
                f"v0={cam.cy:.2f} px ({cam.motions_used} motions)"
            )
            continue
        label = "K" if not est.stereo else f"{name} K"
        lines.append(f"{label:8s} " + np.array2string(cam.K, precision=2))
        lines += _camera_detail(cam)
    return lines


def _camera_detail(cam: Camera) -> list[str]:
    lines = []
    if cam.dist is not None:
        lines.append(f"dist     {np.array2string(cam.dist, precision=5)}")
    u = cam.sigma
    if all(u.get(n) is not None for n in ("fx", "fy", "cx", "cy")):
        lines.append(
            f"  1-sigma fx {u['fx']:.3g} fy {u['fy']:.3g} cx {u['cx']:.3g} cy {u['cy']:.3g} px"
        )
    return lines


def _rigid_lines(est: Estimates) -> list[str]:
    lines = []
    he = est.hand_eye
    if he is not None:
        rv = Rotation.from_matrix(he.R).as_rotvec()
        lines.append(
            "R_camera_tcp " + np.array2string(he.R, precision=4).replace("\n", "\n" + " " * 13)
        )
        lines.append(f"  as rotation vector (rad) {np.array2string(rv, precision=4)}")
        if he.t is not None:
            lines.append(f"t_camera_tcp (m) {np.array2string(he.t, precision=4)}")
        lines += _rigid_sigma(he)
    rl = est.right_left
    if rl is not None and rl.t is not None:
        angle = np.degrees(Rotation.from_matrix(rl.R).magnitude())
        lines.append(
            f"T_right_left baseline {1000 * np.linalg.norm(rl.t):.2f} mm, "
            f"rotation {angle:.3f} deg, t (m) {np.array2string(rl.t, precision=4)}"
        )
        lines += _rigid_sigma(rl)
    return lines


def _rigid_sigma(rigid: Rigid) -> list[str]:
    if rigid.sigma_rotation_deg is None or rigid.sigma_translation_m is None:
        return []
    return [
        f"  1-sigma rotation {rigid.sigma_rotation_deg:.3g} deg, "
        f"translation {1000 * rigid.sigma_translation_m:.3g} mm"
    ]


def _diagnostic_lines(d: dict[str, Any]) -> list[str]:
    lines = []
    for key in DIAGNOSTICS:
        value = d.get(key)
        if value is not None:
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
    return lines

"""Why a result is not ``ok``, in words an operator can act on: a result's ``reasons``.

Every ``motioncal.result/1`` whose verdict is not ``ok`` carries ``reasons``: one
line saying what the diagnostics show, one saying what to do, then a hint when
the robot poses look like a unit mistake. The method that refused may put its
own, more specific lines first (:func:`solver.documents.result.make_result`'s
``reasons``); the lines here are read from the diagnostics every method writes
(``docs/results.md`` lists them), so they need no threshold of any method.

Unit mistakes: a pose is UR's ``[x, y, z, rx, ry, rz]`` (``T_base_tcp``), metres
and a rotation vector in radians (``docs/conventions.md``). A teach pendant set to
millimetres shows positions a thousand times larger, one set to degrees
rotation angles 57 times larger, and a roll-pitch-yaw triple is no rotation
vector at all; each turns the robot's motions into other motions, which the
solvers then refuse as degenerate or fail to fit.
"""

from __future__ import annotations

from typing import Any

import numpy as np

UNIT_HINT_POSITION_M = 2.0
"""A TCP farther than this from the base on any axis is no UR pose in metres: the
largest UR arm (UR20) reaches 1.75 m, so such a pose is likely in millimetres."""

UNIT_HINT_ROTATION_RAD = np.pi + 1e-6
"""A UR rotation vector's angle is at most pi (the controller reports the shorter
way round); a larger one is likely an angle in degrees."""

POSE_UNITS = (
    "robot poses must be UR's [x, y, z, rx, ry, rz]: metres and a rotation vector in "
    "radians (not roll-pitch-yaw, not the millimetres or degrees a pendant may show)"
)

WHAT_TO_DO = {
    "insufficient_views": "record more views (motioncal plan --views 8 designs them)",
    "insufficient_points": "give the camera a textured scene in focus, or drop the views "
    "that lose most tracks",
    "planar_scene": "use a scene with depth (objects of different heights), or a method "
    "that handles a plane (refine, or target with a board)",
    "degenerate_motion": "rotate about at least two clearly different axes: let "
    "motioncal plan design the motions, or check them with motioncal plan --check",
    "scale_unobservable": "add a motion that shifts the scene in the image (a "
    "translation, or a rotation about an axis away from the scene)",
    "degenerate_camera": "check the tracks: mismatched points, or too little image motion",
    "no_valid_motion": "rotate the rig more, about axes clear of the cameras' optical axes",
    "missing_prior": "give the missing prior in the observations, or make general motions",
    "not_converged": "record more varied views; the diagnostics name what the data "
    "cannot tell apart",
}
"""What the operator can do about each verdict (docs/results.md's table)."""

MOTION_VERDICTS = {"degenerate_motion", "scale_unobservable", "no_valid_motion", "not_converged"}
"""Verdicts a unit mistake in the poses produces: they get the pose-units reminder."""


def _what_was_found(verdict: str, d: dict[str, Any]) -> str:
    """The diagnostics behind ``verdict``, in one line."""
    motions = d.get("motions") if isinstance(d.get("motions"), dict) else {}
    if verdict == "insufficient_views":
        n = d.get("views", d.get("target_views"))
        return f"only {n} usable views" if n is not None else "too few usable views"
    if verdict == "insufficient_points":
        n = d.get("complete_tracks", d.get("stereo_matches", d.get("points")))
        return f"only {n} points tracked across the views" if n is not None else "too few points"
    if verdict == "planar_scene":
        ratio = d.get("planar_ratio")
        tail = f" (third-to-second singular value {ratio:.3g})" if ratio is not None else ""
        return "the tracked points lie (nearly) on one plane" + tail
    if verdict == "degenerate_motion":
        spread = motions.get("max_axis_angle_deg")
        if spread is not None:
            return f"the motions' rotation axes spread over only {spread:.1f} deg"
        weak = _weakest(d)
        return "the motions leave part of the calibration undetermined" + (
            f" (the data cannot tell apart {weak})" if weak else ""
        )
    if verdict == "scale_unobservable":
        return "every rotation axis passes through one point (an orbit): the metric scale is lost"
    if verdict == "degenerate_camera":
        return "the recovered camera matrix has lost rank"
    if verdict == "no_valid_motion":
        counts = d.get("rejection_reasons") or {}
        why = "; ".join(
            f"{cam}: " + ", ".join(f"{r} x{n}" for r, n in c.items())
            for cam, c in counts.items()
            if c
        )
        return "no rig motion gave a usable estimate" + (f" ({why})" if why else "")
    if verdict == "missing_prior":
        missing = d.get("missing") or "aspect_ratio"
        return f"the method needs {missing!s} and the observations do not give it"
    if verdict == "not_converged":
        weak = _weakest(d)
        return "the refinement did not converge" + (
            f" (the data cannot tell apart {weak})" if weak else ""
        )
    return verdict.replace("_", " ")


def _weakest(d: dict[str, Any]) -> str:
    weakest = d.get("weakest_direction")
    if not isinstance(weakest, dict) or not weakest:
        return ""
    return ", ".join(str(k) for k in list(weakest)[:3])


def unit_hints(tcp_poses: Any) -> list[str]:
    """A line for each unit mistake the poses suggest (millimetres, degrees)."""
    if tcp_poses is None:
        return []
    poses = np.array([p for p in tcp_poses if p is not None], dtype=float).reshape(-1, 6)
    if not len(poses):
        return []
    hints = []
    far = float(np.max(np.abs(poses[:, :3])))
    if far > UNIT_HINT_POSITION_M:
        hints.append(
            f"a TCP position is {far:.4g} from the base: no UR arm reaches "
            f"{UNIT_HINT_POSITION_M:g} m, so the positions look like millimetres "
            "(divide by 1000)"
        )
    angle = float(np.max(np.linalg.norm(poses[:, 3:], axis=1)))
    if angle > UNIT_HINT_ROTATION_RAD:
        hints.append(
            f"a rotation vector has length {angle:.4g}: a UR rotation is at most pi rad, "
            "so the rotations look like degrees (convert to a rotation vector in radians)"
        )
    return hints


def verdict_reasons(
    verdict: str,
    diagnostics: dict[str, Any],
    specific: list[str] | None = None,
    tcp_poses: Any = None,
) -> list[str]:
    """The ``reasons`` of a result with ``verdict`` (empty for ``ok``): the method's
    ``specific`` lines, what the diagnostics show, what to do, the unit hints."""
    if verdict == "ok":
        return []
    d = diagnostics or {}
    poses = tcp_poses if tcp_poses is not None else d.get("tcp_poses")
    reasons = [*(specific or []), _what_was_found(verdict, d)]
    if verdict in WHAT_TO_DO:
        reasons.append(WHAT_TO_DO[verdict])
    hints = unit_hints(poses)
    if hints:
        reasons += hints
    elif verdict in MOTION_VERDICTS and poses is not None:
        reasons.append(POSE_UNITS)
    return reasons

"""Board-based against target-free on the same views: do the two answers agree?

Observations that carry a board (``target``: its points' known geometry) and the
tracked image points give two calibrations: the ``target`` method's (the board's
metric geometry, OpenCV's ``calibrateCamera`` + ``calibrateHandEye`` as its start)
and the target-free ``refine`` (the same tracks as unknown scene points, the metric
scale from the robot's motions alone). Each compared parameter's difference is
divided by the combined 1-sigma ``sqrt(sigma_board^2 + sigma_free^2)`` (the two fits
share the images, so this treats them as independent: it understates the
significance of a real disagreement, never overstates it). A parameter beyond
:data:`DISAGREE_SIGMAS` gives the :data:`DISAGREEMENT_WARNING`, with the robot-pose
error the target-free fit estimates from the data (``diagnostics.robot_pose_prior``,
variance components), the usual cause on a real cell (issue 13, item 6).

Compared: the hand-eye rotation as the rotation vector of ``R_board R_free^T`` per
axis of the camera frame (deg; the 1-sigma per axis is each result's
``rotation_axes_deg``, in the same frame), ``t_camera_tcp`` per axis (mm), and
``fx, fy, cx, cy`` (px). Frames: ``R_camera_tcp`` maps TCP-frame coordinates to
camera-frame ones.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

DISAGREE_SIGMAS = 2.0
"""Issue 13 item 6: the two answers disagree where a parameter differs by more than
two combined standard deviations (a Gaussian difference exceeds it 4.6 % of the time)."""

DISAGREEMENT_WARNING = "target_free_disagrees_with_board"
"""The warning of a result whose two answers disagree (see the module text)."""


def _combined(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or not (np.isfinite(a) and np.isfinite(b)):
        return None
    return math.hypot(a, b)


def _row(
    name: str, unit: str, board: float, free: float, s_board: Any, s_free: Any, scale: float = 1.0
) -> dict[str, Any]:
    """One compared parameter; ``s_board``, ``s_free`` its two 1-sigma (times ``scale``)."""
    s_b = None if s_board is None else scale * float(s_board)
    s_f = None if s_free is None else scale * float(s_free)
    sigma = _combined(s_b, s_f)
    sigmas = None if sigma is None or sigma <= 0 else (board - free) / sigma
    return {
        "name": name,
        "unit": unit,
        "board": board,
        "target_free": free,
        "sigma_board": s_b,
        "sigma_target_free": s_f,
        "difference": board - free,
        "sigma": sigma,
        "sigmas": sigmas,
        "disagrees": sigmas is not None and abs(sigmas) > DISAGREE_SIGMAS,
    }


def compare_results(board: dict[str, Any], free: dict[str, Any]) -> list[dict[str, Any]]:
    """Each compared parameter of the two ``ok`` results (module text), as rows."""
    he_b, he_f = board["hand_eye"], free["hand_eye"]
    u_b, u_f = he_b.get("uncertainty") or {}, he_f.get("uncertainty") or {}
    R_b, R_f = np.array(he_b["R_camera_tcp"]), np.array(he_f["R_camera_tcp"])
    w = np.degrees(Rotation.from_matrix(R_b @ R_f.T).as_rotvec())
    rows = []
    ax_b = u_b.get("rotation_axes_deg") or [None] * 3
    ax_f = u_f.get("rotation_axes_deg") or [None] * 3
    for k, axis in enumerate("xyz"):
        rows.append(
            _row(f"rotation about camera {axis}", "deg", float(w[k]), 0.0, ax_b[k], ax_f[k])
        )
    t_b, t_f = np.array(he_b["t_camera_tcp"]), np.array(he_f["t_camera_tcp"])
    s_b = u_b.get("t_camera_tcp_m") or [None] * 3
    s_f = u_f.get("t_camera_tcp_m") or [None] * 3
    for k, axis in enumerate("xyz"):
        name = f"t_camera_tcp {axis}"
        rows.append(_row(name, "mm", 1e3 * t_b[k], 1e3 * t_f[k], s_b[k], s_f[k], 1e3))
    i_b, i_f = board["intrinsics"], free["intrinsics"]
    iu_b, iu_f = i_b.get("uncertainty") or {}, i_f.get("uncertainty") or {}
    for name in ("fx", "fy", "cx", "cy"):
        board, free = float(i_b[name]), float(i_f[name])
        rows.append(_row(name, "px", board, free, iu_b.get(name), iu_f.get(name)))
    return rows


def robot_pose_error(free: dict[str, Any]) -> dict[str, float] | None:
    """The robot-pose error the target-free fit estimates (deg, mm), if it has one."""
    prior = (free.get("diagnostics") or {}).get("robot_pose_prior") or {}
    if "estimated_sigma_deg" in prior:
        return {"deg": prior["estimated_sigma_deg"], "mm": prior["estimated_sigma_mm"]}
    if "estimated_sigma_deg_below" in prior:
        return {"deg_below": prior["estimated_sigma_deg_below"],
                "mm_below": prior["estimated_sigma_mm_below"]}  # fmt: skip
    return None


def board_check(board: dict[str, Any], free: dict[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """The comparison as a diagnostics section, and the warnings it gives."""
    if board.get("verdict") != "ok" or free.get("verdict") != "ok":
        why = {"board": board.get("verdict"), "target_free": free.get("verdict")}
        return {"compared": False, "verdicts": why}, []
    rows = compare_results(board, free)
    worst = [r for r in rows if r["disagrees"]]
    worst.sort(key=lambda r: -abs(r["sigmas"]))
    diag = {
        "compared": True,
        "threshold_sigmas": DISAGREE_SIGMAS,
        "rows": rows,
        "disagreeing": [r["name"] for r in worst],
        "robot_pose_error": robot_pose_error(free),
    }
    return diag, [DISAGREEMENT_WARNING] if worst else []


def disagreement_text(diag: dict[str, Any]) -> str:
    """The warning in words: the parameters, their disagreement in sigma, the pose error."""
    rows = {r["name"]: r for r in diag.get("rows", [])}
    parts = [
        f"{n} differs by {rows[n]['difference']:+.3g} {rows[n]['unit']} "
        f"({rows[n]['sigmas']:+.1f} sigma)"
        for n in diag.get("disagreeing", [])
        if n in rows
    ]
    text = "the board-based and the target-free answers disagree: " + "; ".join(parts)
    pose = diag.get("robot_pose_error") or {}
    if "deg" in pose:
        text += (
            f"; the target-free fit estimates a robot-pose error of {pose['deg']:.2g} deg / "
            f"{pose['mm']:.2g} mm per view: check the TCP offset, the pose timing and the arm"
        )
    return text

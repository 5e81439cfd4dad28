"""Eye-to-hand: a camera fixed in the cell, a scene carried by the TCP, solved as eye-in-hand.

The derivation is in docs/eye_to_hand.md. A point ``X_tcp`` fixed on the tool
is seen in view ``i`` at

    x_camera = T_camera_base T_base_tcp_i X_tcp                 (eye-to-hand)

which is the eye-in-hand model of seeds 000 and 001 and of the refinement,

    x_camera = T_camera_tcp T_tcp_base_i X_base                  (eye-in-hand)

with each robot pose inverted and the roles of the two robot frames swapped:
the eye-in-hand solvers, handed the poses ``P_i = T_tcp_base_i`` in place of
``T_base_tcp_i`` (:func:`swapped_observations`), estimate ``T_camera_base`` where
they estimate ``T_camera_tcp``, and the scene in the TCP frame where they
estimate it in the base frame. Seed 000's motions ``B_1i = P_i^-1 P_1`` become
``T_base_tcp_i T_tcp_base_1``: the motion of the base frame as seen from the
TCP, so its eqs. (9)-(10), the QR (LQ) step of eq. (5) and the uniqueness
condition (two rotation axes at a clear angle, axes not all through one
point) apply to those motions unchanged. No solver code is repeated: this
module only converts the observations on the way in and the result's frame
names on the way out (:func:`fixed_result`).

Frames in the result (``mount: "fixed"``):

- ``camera_base``: ``R_camera_base``, ``t_camera_base`` map base-frame
  coordinates to the camera's (the solvers' hand-eye, renamed), with their 1-sigma;
- ``base_camera``: ``R_base_camera``, ``t_base_camera``, the camera's pose in the
  base frame (its inverse), with the 1-sigma propagated through the inverse from
  the joint covariance of rotation and translation (first order);
- ``points_tcp``: the scene in the TCP frame (the same in every view, since
  the scene rides on the tool); ``tcp_target``: a known board's pose on the tool.

The robot-pose error model of the refinement (``y = R(phi_i) x + rho_i`` on
the eye-in-hand side) becomes a small rotation and translation of each view's
pose expressed in the base frame, ``T_base_tcp_i -> exp(phi_i, rho_i) T_base_tcp_i``
(docs/eye_to_hand.md, "The robot-pose error model").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from solver.documents.observations import Observations, View
from solver.documents.result import check_result
from solver.poses import matrix_to_pose

FIXED = "fixed"

_RENAMED_DIAGNOSTICS = {"camera_poses_base": "camera_poses_tcp"}
"""Diagnostics whose frame the swap changes: the eye-in-hand camera poses in the base
frame are, with the frames swapped, the camera's poses in the TCP frame per view."""


def _inverted(view: View) -> View:
    if view.tcp_pose is None:
        return view
    return replace(view, tcp_pose=tuple(matrix_to_pose(np.linalg.inv(view.T_base_tcp))))


def swapped_observations(obs: Observations) -> Observations:
    """The eye-in-hand problem of eye-to-hand observations: every ``tcp_pose``
    replaced by its inverse ``T_tcp_base_i`` (UR's pose form), ``mount`` ``hand``."""
    return replace(obs, views=tuple(_inverted(v) for v in obs.views), mount="hand")


def solve_fixed(
    method: Callable[..., dict[str, Any]], obs: Observations, **options: Any
) -> dict[str, Any]:
    """Run an eye-in-hand ``method`` on eye-to-hand ``obs``; the result in the
    fixed camera's frames (:func:`fixed_result`)."""
    return fixed_result(method(swapped_observations(obs), **options), obs)


# --------------------------------------------------------------------------- the result


def _hat(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def inverse_covariance(R: np.ndarray, t: np.ndarray, cov_w_t: np.ndarray) -> np.ndarray:
    """Covariance of ``(w', t')`` of ``T^-1`` from that of ``(w, t)`` of ``T = (R, t)``.

    ``T`` is perturbed as ``(exp([w]x) R, t + dt)``; its inverse is then
    ``(exp([w']x) R^T, t^-1 + dt')`` with, to first order, ``w' = -R^T w`` and
    ``dt' = -R^T [t]x w - R^T dt`` (docs/eye_to_hand.md, "Uncertainty")."""
    Rt = R.T
    J = np.zeros((6, 6))
    J[:3, :3] = -Rt
    J[3:, :3] = -Rt @ _hat(t)
    J[3:, 3:] = -Rt
    return J @ cov_w_t @ J.T


def _sigmas(cov: np.ndarray, t_name: str) -> dict[str, Any]:
    rot, tr = cov[:3, :3], cov[3:, 3:]
    return {
        "rotation_deg": float(np.degrees(np.sqrt(max(np.trace(rot), 0.0)))),
        "rotation_axes_deg": np.degrees(np.sqrt(np.clip(np.diag(rot), 0, None))).tolist(),
        "rotation_frame": "perturbation exp([w]x) R, w in the frame R maps into",
        t_name + "_m": np.sqrt(np.clip(np.diag(tr), 0, None)).tolist(),
        "translation_m": float(np.sqrt(max(np.trace(tr), 0.0))),
        "covariance_w_t": cov.tolist(),
    }


def _rigid(R: np.ndarray, t: np.ndarray | None, frames: str) -> dict[str, Any]:
    out: dict[str, Any] = {
        f"R_{frames}": R.tolist(),
        "rotvec": Rotation.from_matrix(R).as_rotvec().tolist(),
    }
    if t is not None:
        out[f"t_{frames}"] = t.tolist()
    return out


def camera_sections(hand_eye: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``camera_base`` and ``base_camera`` from the eye-in-hand solvers' ``hand_eye``
    (the swapped problem's ``T_camera_tcp``, which is ``T_camera_base``)."""
    R = np.asarray(hand_eye["R_camera_tcp"], dtype=float)
    t = hand_eye.get("t_camera_tcp")
    t = None if t is None else np.asarray(t, dtype=float)
    R_inv = R.T
    t_inv = None if t is None else -R.T @ t
    forward, inverse = _rigid(R, t, "camera_base"), _rigid(R_inv, t_inv, "base_camera")
    unc = hand_eye.get("uncertainty") or {}
    cov = unc.get("covariance_w_t")
    if cov is not None and t is not None:
        cov = np.asarray(cov, dtype=float)
        forward["uncertainty"] = _sigmas(cov, "t_camera_base")
        inverse["uncertainty"] = _sigmas(inverse_covariance(R, t, cov), "t_base_camera")
    elif unc:  # a rotation-only uncertainty: the same angle both ways round
        forward["uncertainty"] = {k: v for k, v in unc.items() if not k.startswith("t_")}
        inverse["uncertainty"] = {"rotation_deg": unc.get("rotation_deg")}
    return forward, inverse


def _points_in_tcp(points: dict[str, list[float]], obs: Observations) -> dict[str, list[float]]:
    """The swapped solvers' points (in their "TCP frame of view 1", which is the base
    frame) mapped into the TCP frame: ``X_tcp = T_tcp_base_1 X``."""
    T = np.linalg.inv(obs.views[0].T_base_tcp)
    out = {}
    for tid, p in points.items():
        x = np.asarray([np.nan if v is None else v for v in p], dtype=float)
        out[tid] = (T[:3, :3] @ x + T[:3, 3]).tolist()
    return out


def fixed_result(doc: dict[str, Any], obs: Observations) -> dict[str, Any]:
    """The eye-in-hand result ``doc`` of :func:`swapped_observations` (obs) in the fixed
    camera's frames: ``camera_base``, ``base_camera``, ``points_tcp`` in the TCP frame,
    ``tcp_target``; ``hand_eye`` is null (the camera is not on the hand)."""
    out = dict(doc)
    out["mount"] = FIXED
    diag = dict(doc["diagnostics"])
    for old, new in _RENAMED_DIAGNOSTICS.items():
        if old in diag:
            diag[new] = diag.pop(old)
    if "tcp_poses" in diag:
        diag["tcp_poses"] = [list(v.tcp_pose) for v in obs.views if v.tcp_pose is not None]
    diag["mount"] = (
        "fixed: solved as eye-in-hand with every robot pose inverted (docs/eye_to_hand.md); "
        "motions and per-view poses in these diagnostics are of the inverted poses"
    )
    out["diagnostics"] = diag
    he = doc.get("hand_eye")
    out["hand_eye"] = None
    if he is not None:
        out["camera_base"], out["base_camera"] = camera_sections(he)
        if "right_left" in he:
            out["camera_base"]["right_left"] = he["right_left"]
    if doc.get("points_tcp") is not None:
        out["points_tcp"] = _points_in_tcp(doc["points_tcp"], obs)
    target = out.pop("target_pose", None)
    if target is not None:  # the swapped base frame is the TCP frame
        out["tcp_target"] = {k.replace("base_target", "tcp_target"): v for k, v in target.items()}
        unc = out["tcp_target"].get("uncertainty")
        if unc is not None:
            out["tcp_target"]["uncertainty"] = {
                k.replace("base_target", "tcp_target"): v for k, v in unc.items()
            }
    check_result(out)
    return out

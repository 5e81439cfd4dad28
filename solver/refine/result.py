"""The ``motioncal.result/1`` document of a refinement, and its verdict.

Estimates with their 1-sigma uncertainties (:mod:`solver.refine.uncertainty`),
the per-view reprojection residuals, the robot-pose corrections; the verdict
from convergence, the depths, the median residual and the conditioning of the
information (thresholds in :mod:`solver.refine.thresholds`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from solver.documents.observations import Observations
from solver.documents.result import make_result
from solver.poses import matrix_to_pose
from solver.refine import thresholds as rth
from solver.refine.model import BAData, BAModel, BAState, CameraSpec, CameraState, Problem
from solver.refine.optimiser import (
    BAOutcome,
    at_own_solution,
    inlier_mask,
    outcome_pixel_residuals,
)
from solver.refine.uncertainty import Uncertainty, estimate_uncertainty


def assess(outcome: BAOutcome, unc: Uncertainty) -> tuple[str, dict[str, Any]]:
    """The verdict of a refinement and the diagnostics behind it."""
    data, state = outcome.data, outcome.state
    T_camera_base = np.linalg.inv(state.T_base_camera(data))
    X = state.scene_points_base(data)
    depths = [
        np.einsum("lab,lb->la", T_camera_base[data.left.view, :3, :3], X[data.left.point])[:, 2]
        + T_camera_base[data.left.view, 2, 3]
    ]
    if data.right is not None and state.R_right_left is not None:
        T_rl = np.eye(4)
        T_rl[:3, :3], T_rl[:3, 3] = state.R_right_left, state.t_right_left
        T_rb = T_rl @ T_camera_base
        depths.append(
            np.einsum("lab,lb->la", T_rb[data.right.view, :3, :3], X[data.right.point])[:, 2]
            + T_rb[data.right.view, 2, 3]
        )
    behind = int(sum(int(np.sum(d <= 0)) for d in depths))
    r = outcome.objective.residuals(outcome.x)[: outcome.objective.n_pixel_residuals]
    err = np.linalg.norm(r.reshape(-1, 2), axis=1)
    median = float(np.median(err)) if len(err) else 0.0
    diag = {
        "converged": outcome.converged,
        "observations_behind_camera": behind,
        "median_residual_px": median,
        "information_condition": unc.condition,
        "weakest_direction": unc.weakest_direction,
    }
    if not outcome.converged or behind > 0 or median > rth.MAX_MEDIAN_RESIDUAL_PX:
        return "not_converged", diag
    if not np.isfinite(unc.condition) or unc.condition > rth.INFORMATION_CONDITION_MAX:
        return "degenerate_motion", diag
    return "ok", diag


def _camera_description(
    cam: CameraState, spec: CameraSpec, unc: Uncertainty, prefix: str, image_size: tuple[int, int]
) -> dict[str, Any]:
    K = cam.K
    sig = {n: unc.std(prefix + n) for n in spec.intrinsic_names()}
    if spec.fixed_intrinsics:
        sig = {n: 0.0 for n in ("fx", "fy", "cx", "cy")}
    elif spec.aspect_ratio is not None:
        sig["fy"] = sig["fx"] * spec.aspect_ratio
    return {
        "model": "pinhole",
        "image_size": list(image_size),
        "K": K.tolist(),
        "dist": cam.dist.tolist(),
        "fx": float(K[0, 0]),
        "fy": float(K[1, 1]),
        "cx": float(K[0, 2]),
        "cy": float(K[1, 2]),
        "skew": float(K[0, 1]),
        "aspect_ratio": float(K[1, 1] / K[0, 0]),
        "estimated": spec.intrinsic_names() + list(spec.dist_terms),
        "uncertainty": {
            "fx": sig["fx"],
            "fy": sig["fy"],
            "cx": sig["cx"],
            "cy": sig["cy"],
            "skew": sig.get("skew"),
            "dist": {n: unc.std(prefix + n) for n in spec.dist_terms},
        },
    }


def _rigid_description(
    R: np.ndarray, t: np.ndarray, unc: Uncertainty, prefix: str, R_name: str, t_name: str
) -> dict[str, Any]:
    rot = unc.block([f"{prefix}.w{a}" for a in "xyz"])
    tr = unc.block([f"{prefix}.t{a}" for a in "xyz"])
    return {
        R_name: R.tolist(),
        t_name: t.tolist(),
        "rotvec": Rotation.from_matrix(R).as_rotvec().tolist(),
        "uncertainty": {
            "rotation_deg": float(np.degrees(np.sqrt(max(np.trace(rot), 0.0)))),
            "rotation_axes_deg": np.degrees(np.sqrt(np.clip(np.diag(rot), 0, None))).tolist(),
            "rotation_frame": "perturbation exp([w]x) R, w in the frame R maps into",
            t_name + "_m": np.sqrt(np.clip(np.diag(tr), 0, None)).tolist(),
            "translation_m": float(np.sqrt(max(np.trace(tr), 0.0))),
            "covariance_w_t": unc.block([f"{prefix}.{v}{a}" for v in "wt" for a in "xyz"]).tolist(),
            "centre_m": _centre_sigma(R, t, unc, prefix),
        },
    }


def _centre_sigma(R: np.ndarray, t: np.ndarray, unc: Uncertainty, prefix: str) -> list[float]:
    """Per-axis 1-sigma of ``c = -R^T t`` (the origin of the frame ``R`` maps into, in the
    frame it maps from: the camera centre in the TCP frame for ``T_camera_tcp``), from
    the joint covariance of ``(w, t)``: with ``R' = exp([w]x) R``,
    ``dc = -R^T [t]x w - R^T dt``. ``t``'s own 1-sigma carries the rotation's share
    ``|c| sigma_w``, which the centre does not."""
    names = [f"{prefix}.w{a}" for a in "xyz"] + [f"{prefix}.t{a}" for a in "xyz"]
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    J = np.hstack([-R.T @ tx, -R.T])
    return np.sqrt(np.clip(np.diag(J @ unc.block(names) @ J.T), 0, None)).tolist()


def _residual_diagnostics(
    outcome: BAOutcome, problem: Problem, full_data: BAData, model: BAModel
) -> dict[str, Any]:
    """Per-view reprojection RMS and the residual vectors, on every observation
    (the excluded mismatches flagged), for the report."""
    r = outcome_pixel_residuals(outcome, full_data, model)
    inl = inlier_mask(outcome)
    cams = [("left", full_data.left)]
    if full_data.right is not None:
        cams.append(("right", full_data.right))
    out: dict[str, Any] = {}
    start = 0
    n_total = sum(len(o) for _, o in cams)
    stride = max(1, int(np.ceil(n_total / rth.MAX_REPORTED_RESIDUALS)))
    residual_views = []
    per_view_rms, per_view_count, outliers = [], [], []
    n, ids = full_data.n_views, problem.track_ids
    for name, obs in cams:
        rc = r[start : start + len(obs)]
        ic = inl[start : start + len(obs)]
        start += len(obs)
        # per view, in one pass: the inliers' count and sum of squares, and where each
        # view's observations sit in the view-sorted order (the observations' own order)
        count = np.bincount(obs.view[ic], minlength=n)
        squares = np.bincount(obs.view[ic], np.sum(rc[ic] ** 2, axis=1), minlength=n)
        order = np.argsort(obs.view, kind="stable")
        bounds = np.searchsorted(obs.view[order], np.arange(n + 1))
        cnt_v = count.tolist()
        rms_v = [
            float(np.sqrt(sq / c)) if c else None
            for sq, c in zip(squares.tolist(), cnt_v, strict=True)
        ]
        for i in range(n):
            idx = order[bounds[i] : bounds[i + 1]][::stride]
            residual_views.append(
                {
                    "camera": name,
                    "view": i,
                    "tracks": [ids[j] for j in obs.point[idx].tolist()],
                    # arrays: make_result converts them in one pass each
                    "uv": obs.uv[idx],
                    "residual": rc[idx],
                    "inlier": ic[idx],
                }
            )
        for o in np.flatnonzero(~ic):
            outliers.append(
                {
                    "camera": name,
                    "view": int(obs.view[o]),
                    "track": problem.track_ids[obs.point[o]],
                    "residual_px": float(np.linalg.norm(rc[o])),
                }
            )
        per_view_rms.append(rms_v)
        per_view_count.append(cnt_v)
    rin = r[inl]
    out["reprojection_rms_px"] = (
        float(np.sqrt(np.mean(np.sum(rin**2, axis=1)))) if len(rin) else None
    )
    out["per_view_rms_px"] = per_view_rms[0]
    out["per_view_observations"] = per_view_count[0]
    if len(cams) == 2:
        out["per_view_rms_px_right"] = per_view_rms[1]
        out["per_view_observations_right"] = per_view_count[1]
    out["observations"] = n_total
    out["inlier_observations"] = int(inl.sum())
    out["outliers"] = outliers
    out["residuals"] = {"stride": stride, "views": residual_views}
    return out


def _pose_diagnostics(outcome: BAOutcome, model: BAModel) -> dict[str, Any]:
    corr = outcome.state.corrections
    if model.pose_sigma is None or corr is None:
        return {"modelled": False}
    ang = np.degrees(np.linalg.norm(corr[:, :3], axis=1))
    mm = 1000 * np.linalg.norm(corr[:, 3:], axis=1)
    return {
        "modelled": True,
        "prior_sigma_deg": float(np.degrees(model.pose_sigma[0])),
        "prior_sigma_mm": float(1000 * model.pose_sigma[1]),
        "correction_rms_deg": float(np.sqrt(np.mean(ang**2))),
        "correction_rms_mm": float(np.sqrt(np.mean(mm**2))),
        "correction_max_deg": float(ang.max()),
        "correction_max_mm": float(mm.max()),
        "per_view_deg": ang.tolist(),
        "per_view_mm": mm.tolist(),
    }


def _fit_diagnostics(
    obs: Observations, problem: Problem, outcome: BAOutcome, model: BAModel, unc: Uncertainty
) -> dict[str, Any]:
    """What the fit did: stages, noise, residuals, robot-pose corrections, poses, sigmas."""
    state, data = outcome.state, outcome.data
    diag: dict[str, Any] = {}
    diag["views"] = data.n_views
    diag["tracks"] = len(problem.track_ids) + len(problem.dropped_tracks)
    diag["dropped_single_view_tracks"] = problem.dropped_tracks
    diag["refinement"] = [s.__dict__ for s in outcome.stages]
    diag["uncertainty_unavailable"] = unc.unavailable
    diag["residual_sigma_px"] = unc.sigma_px
    diag["track_correlation_inflation"] = unc.track_inflation
    diag["robust_sigma_px"] = outcome.robust_sigma_px
    diag["degrees_of_freedom"] = unc.dof
    diag.update(_residual_diagnostics(outcome, problem, problem.data, model))
    diag["robot_pose"] = _pose_diagnostics(outcome, model)
    diag["tcp_poses"] = [list(v.tcp_pose) for v in obs.views if v.tcp_pose is not None]
    diag["camera_poses_base"] = matrix_to_pose(state.T_base_camera(data))
    diag["parameter_sigma"] = {
        n: float(np.sqrt(max(unc.covariance[i, i], 0.0)))
        for i, n in enumerate(unc.names)
        if not n.startswith("pose[")
    }
    return diag


def _point_diagnostics(
    problem: Problem, outcome: BAOutcome, unc: Uncertainty, point_ids: list[str]
) -> dict[str, Any]:
    """The tracks left out of the scene, and each kept point's 1-sigma (m)."""
    diag: dict[str, Any] = {}
    if outcome.data.target_points is None:
        kept = set(point_ids)
        diag["excluded_tracks"] = [
            {"track": t, "reason": "fewer than 2 inlier observations"}
            for t in problem.track_ids
            if t not in kept
        ]
    if unc.point_sigma_m is not None:
        diag["point_sigma_m"] = dict(zip(point_ids, unc.point_sigma_m.tolist(), strict=True))
    return diag


def _estimates(
    state: BAState, model: BAModel, unc: Uncertainty, image_size: tuple[int, int]
) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """The result's ``intrinsics``, ``hand_eye`` and extra sections (the target's pose)."""
    intrinsics = _camera_description(state.camera, model.left, unc, "", image_size)
    if state.right is not None and model.right is not None:
        intrinsics["right"] = _camera_description(
            state.right, model.right, unc, "right.", image_size
        )
    hand_eye = _rigid_description(
        state.R_camera_tcp, state.t_camera_tcp, unc, "hand_eye", "R_camera_tcp", "t_camera_tcp"
    )
    if state.R_right_left is not None and state.t_right_left is not None:
        hand_eye["right_left"] = _rigid_description(
            state.R_right_left,
            state.t_right_left,
            unc,
            "right_left",
            "R_right_left",
            "t_right_left",
        )
    extra: dict[str, Any] = {}
    if state.T_base_target is not None:
        d = _rigid_description(
            state.T_base_target[:3, :3],
            state.T_base_target[:3, 3],
            unc,
            "target",
            "R_base_target",
            "t_base_target",
        )
        extra["target_pose"] = d
    return intrinsics, hand_eye, extra


def _points_tcp1(state: BAState, data: BAData, point_ids: list[str]) -> dict[str, list[float]]:
    """The scene points in the TCP frame of view 1, by track id."""
    T_tcp1_base = np.linalg.inv(data.T_base_tcp[0])
    X = state.scene_points_base(data)
    X_tcp1 = X @ T_tcp1_base[:3, :3].T + T_tcp1_base[:3, 3]
    return {tid: p.tolist() for tid, p in zip(point_ids, X_tcp1, strict=True)}


def _fit_warnings(diag: dict[str, Any], unc: Uncertainty) -> list[str]:
    """``uncertainty_unavailable``, ``mismatches_excluded``, ``robot_poses_inconsistent``."""
    warnings = []
    if unc.unavailable is not None:
        warnings.append("uncertainty_unavailable")
    if diag["outliers"]:
        warnings.append("mismatches_excluded")
    pose = diag["robot_pose"]
    if pose.get("modelled") and (
        pose["correction_rms_deg"] > 3 * pose["prior_sigma_deg"]
        or pose["correction_rms_mm"] > 3 * pose["prior_sigma_mm"]
    ):
        warnings.append("robot_poses_inconsistent")
    return warnings


def refinement_result(
    method: str,
    obs: Observations,
    problem: Problem,
    outcome: BAOutcome,
    model: BAModel,
    diagnostics: dict[str, Any],
    warnings: list[str] | None = None,
) -> dict[str, Any]:
    """The ``motioncal.result/1`` document of a refinement, verdict included."""
    outcome = at_own_solution(outcome)  # the covariance of a perturbation at the solution
    unc = estimate_uncertainty(outcome, clustered=True)  # track-correlated errors
    verdict, vdiag = assess(outcome, unc)
    state, data = outcome.state, outcome.data
    diag = dict(diagnostics)
    diag.update(vdiag)
    diag.update(_fit_diagnostics(obs, problem, outcome, model, unc))
    point_ids = [problem.track_ids[j] for j in outcome.point_index]
    diag.update(_point_diagnostics(problem, outcome, unc, point_ids))
    intrinsics, hand_eye, extra = _estimates(state, model, unc, obs.image_size)
    return make_result(
        method,
        verdict,
        list(warnings or []) + _fit_warnings(diag, unc),
        diag,
        intrinsics=intrinsics,
        hand_eye=hand_eye,
        points_tcp=_points_tcp1(state, data, point_ids),
        **extra,
    )

"""Calibration with a known target: OpenCV's two-stage baseline, then motioncal's joint refinement.

Beyond the seeds (issue 4, "With a known target"). What users run today is
two separate least-squares problems: ``cv2.calibrateCamera`` for ``K`` and the
distortion (each view's target pose a nuisance), then ``cv2.calibrateHandEye``
on the per-view target poses and the robot poses (five classical methods:
Tsai-Lenz, Park-Martin, Horaud-Dornaika, Andreff, Daniilidis). Neither stage
knows what the other measured, so neither is a maximum-likelihood estimate of
the hand-eye transform. motioncal's ``target`` method starts from OpenCV's
answer and refines everything jointly: the bundle adjustment of
:mod:`solver.refine` with the target's geometry known, so that the target's
pose in the robot base frame (6 numbers) is the only scene unknown.

Frames and conventions: ``T_base_tcp`` (reported robot pose), ``T_camera_tcp``
(TCP to camera coordinates), ``T_camera_target`` (target to camera, OpenCV's
``rvec, tvec``), ``T_base_target``. ``cv2.calibrateHandEye`` takes
gripper-to-base (``T_base_tcp``) and target-to-camera (``T_camera_target``)
and returns camera-to-gripper, ``T_tcp_camera``: the inverse of
``T_camera_tcp`` (docs/seed_notes.md, "For comparison").
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np
import scipy.linalg
from scipy.spatial.transform import Rotation

from solver.board_check import board_check
from solver.camera_model import full_dist, project
from solver.documents.observations import Observations
from solver.documents.result import make_result, to_jsonable
from solver.refine import (
    BAData,
    BAModel,
    BAState,
    CameraState,
    Observed,
    Problem,
    camera_spec,
    fit_model,
    flatten_observations,
    initial_state,
    pose_prior,
    refinement_result,
    solve_refine,
)
from solver.refine import thresholds as rth

HAND_EYE_METHODS: dict[str, int] = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
"""OpenCV's five hand-eye methods, by the names motioncal reports them under."""


@dataclass(frozen=True)
class TargetView:
    """One view's correspondences with the known target."""

    view: int  # index into obs.views
    track_ids: list[str]
    object_points: np.ndarray  # (c, 3) target frame, metres
    image_points: np.ndarray  # (c, 2) pixels


@dataclass
class Baseline:
    """OpenCV's two-stage answer."""

    K: np.ndarray
    dist: np.ndarray
    rms_px: float | None  # calibrateCamera's RMS (None when K was given)
    views: list[int]  # obs.views indices with a target pose
    T_camera_target: np.ndarray  # (v, 4, 4)
    hand_eye: dict[str, np.ndarray] = field(default_factory=dict)  # name -> T_camera_tcp
    T_base_target: dict[str, np.ndarray] = field(default_factory=dict)


def _rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.ravel(t)
    return T


def target_views(obs: Observations) -> list[TargetView]:
    """Each view's points that lie on the target, views with at least
    ``MIN_TARGET_POINTS_PER_VIEW`` of them."""
    assert obs.target is not None
    geometry = obs.target.points
    order = [t for t in obs.track_ids if t in geometry]
    out = []
    for i, view in enumerate(obs.views):
        ids = [t for t in order if t in view.points]
        if len(ids) < rth.MIN_TARGET_POINTS_PER_VIEW:
            continue
        obj = np.array([geometry[t] for t in ids], dtype=float)
        img = np.array([view.points[t] for t in ids], dtype=float)
        out.append(TargetView(i, ids, obj, img))
    return out


def is_planar(points: np.ndarray, rel_tol: float = 1e-6) -> bool:
    """Whether target points ``(k, 3)`` lie in a plane (smallest singular value of
    the centred points below ``rel_tol`` of the largest)."""
    s = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    return bool(s[-1] <= rel_tol * s[0])


def dlt_camera_matrix(object_points: np.ndarray, image_points: np.ndarray) -> np.ndarray:
    """``K`` of one view of a non-planar target by the direct linear transform:
    ``P`` (3x4) from >= 6 correspondences, then ``P[:, :3] = K R`` by an RQ
    decomposition with a positive diagonal (an initial guess for OpenCV, which
    needs one for 3-D targets)."""
    rows = []
    for (X, Y, Z), (u, v) in zip(object_points, image_points, strict=True):
        p = [X, Y, Z, 1.0]
        rows.append([*p, 0, 0, 0, 0, *(-u * np.array(p))])
        rows.append([0, 0, 0, 0, *p, *(-v * np.array(p))])
    _, _, Vt = np.linalg.svd(np.array(rows))
    P = Vt[-1].reshape(3, 4)
    K, _ = scipy.linalg.rq(P[:, :3])
    K = K @ np.diag(np.sign(np.diag(K)))
    return K / K[2, 2]


NO_DISTORTION_FLAGS = (
    cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3
)


def opencv_intrinsics(
    views: list[TargetView], image_size: tuple[int, int], distortion: bool = True
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """``cv2.calibrateCamera`` with its default model (k1, k2, p1, p2, k3), or
    none (``distortion=False``); a 3-D target starts from the DLT's ``K``
    (OpenCV requires a guess for one). Returns ``K``, ``dist``, the RMS (px)
    and the per-view ``T_camera_target``."""
    obj = [v.object_points.astype(np.float32) for v in views]
    img = [v.image_points.astype(np.float32) for v in views]
    flags = 0 if distortion else NO_DISTORTION_FLAGS
    K0 = None
    if not is_planar(np.vstack([v.object_points for v in views])):
        best = max(views, key=lambda v: len(v.track_ids))
        K0 = dlt_camera_matrix(best.object_points, best.image_points)
        K0[0, 1] = 0.0
        flags |= cv2.CALIB_USE_INTRINSIC_GUESS
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, image_size, K0, None, flags=flags)
    T = np.stack(
        [
            _rigid(Rotation.from_rotvec(np.ravel(r)).as_matrix(), t)
            for r, t in zip(rvecs, tvecs, strict=True)
        ]
    )
    return np.asarray(K, float), full_dist(np.ravel(dist)), float(rms), T


def target_poses_pnp(views: list[TargetView], K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Each view's ``T_camera_target`` with a known camera: ``cv2.solvePnPGeneric``
    with SQPnP (a global solver), then ``cv2.solvePnPRefineLM``. OpenCV's default
    ``solvePnP`` (iterative, from a DLT start) flips on a small 3-D target at
    2 px: 7 of 12 views of seed 000's box off by 4-180 degrees, against < 1
    degree with SQPnP."""
    out = []
    for v in views:
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(
            v.object_points, v.image_points, K, dist, flags=cv2.SOLVEPNP_SQPNP
        )
        if not n:
            raise ValueError(f"views[{v.view}]: solvePnP found no target pose")
        rvec, tvec = cv2.solvePnPRefineLM(
            v.object_points, v.image_points, K, dist, rvecs[0].copy(), tvecs[0].copy()
        )
        out.append(_rigid(Rotation.from_rotvec(np.ravel(rvec)).as_matrix(), tvec))
    return np.stack(out)


def _is_rotation(R: np.ndarray, tol: float = 1e-6) -> bool:
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        return False
    return bool(np.max(np.abs(R.T @ R - np.eye(3))) < tol and np.linalg.det(R) > 0)


def opencv_hand_eye(
    T_base_tcp: np.ndarray, T_camera_target: np.ndarray
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """``cv2.calibrateHandEye`` by all five methods: ``T_camera_tcp`` each (the
    inverse of what OpenCV returns), and the target pose in the base frame
    each implies (rotation mean and mean translation over the views). A method
    OpenCV fails on (it raises for some noisy inputs) is left out."""
    R_g2b = [T[:3, :3] for T in T_base_tcp]
    t_g2b = [T[:3, 3].reshape(3, 1) for T in T_base_tcp]
    R_t2c = [T[:3, :3] for T in T_camera_target]
    t_t2c = [T[:3, 3].reshape(3, 1) for T in T_camera_target]
    hand_eye, base_target = {}, {}
    for name, flag in HAND_EYE_METHODS.items():
        try:
            R_c2g, t_c2g = cv2.calibrateHandEye(R_g2b, t_g2b, R_t2c, t_t2c, method=flag)
        except cv2.error:  # e.g. "Rotation normalization issue" on noisy data: no answer
            continue
        if not _is_rotation(R_c2g) or not np.all(np.isfinite(t_c2g)):
            continue  # on noisy input some methods return NaN or a non-rotation
        T_tcp_camera = _rigid(R_c2g, t_c2g)
        hand_eye[name] = np.linalg.inv(T_tcp_camera)
        T_bt = T_base_tcp @ T_tcp_camera @ T_camera_target
        mean = _rigid(
            Rotation.from_matrix(T_bt[:, :3, :3]).mean().as_matrix(), T_bt[:, :3, 3].mean(0)
        )
        base_target[name] = mean
    return hand_eye, base_target


def opencv_baseline(
    obs: Observations,
    K: np.ndarray | None = None,
    dist: np.ndarray | None = None,
    distortion: bool = True,
) -> Baseline:
    """What users run today: ``calibrateCamera`` (or, given ``K``, ``solvePnP``
    per view), then ``calibrateHandEye`` by its five methods."""
    views = target_views(obs)
    if K is None:
        K_est, dist_est, rms, T_ct = opencv_intrinsics(views, obs.image_size, distortion)
    else:
        K_est, dist_est, rms = np.asarray(K, float), full_dist(dist), None
        T_ct = target_poses_pnp(views, K_est, dist_est)
    T_base_tcp = obs.T_base_tcp_all()[[v.view for v in views]]
    hand_eye, base_target = opencv_hand_eye(T_base_tcp, T_ct)
    return Baseline(K_est, dist_est, rms, [v.view for v in views], T_ct, hand_eye, base_target)


# --------------------------------------------------------------------------- motioncal's method


def target_problem(obs: Observations) -> Problem:
    """The bundle adjustment's data with the target's geometry known: every
    observation of a target point (other tracks are not used)."""
    assert obs.target is not None
    geometry = obs.target.points
    seen = {t for v in obs.views for t in v.points if t in geometry}
    ids = [t for t in obs.track_ids if t in seen]
    index = {t: j for j, t in enumerate(ids)}
    uv, vi, pj = [], [], []
    for i, view in enumerate(obs.views):
        for tid, p in view.points.items():
            if tid in index:
                uv.append(p)
                vi.append(i)
                pj.append(index[tid])
    left = Observed(np.array(uv, float).reshape(-1, 2), np.array(vi, int), np.array(pj, int))
    target_points = np.array([geometry[t] for t in ids], dtype=float).reshape(-1, 3)
    data = BAData(left, obs.T_base_tcp_all(), len(ids), target_points=target_points)
    never = sorted(set(geometry) - seen)
    return Problem(data, ids, never)


def reprojection_rms(
    problem: Problem,
    K: np.ndarray,
    dist: np.ndarray,
    T_camera_tcp: np.ndarray,
    T_base_target: np.ndarray,
) -> float:
    """RMS reprojection error (px) of the target through the robot poses."""
    data = problem.data
    assert data.target_points is not None
    X = data.target_points @ T_base_target[:3, :3].T + T_base_target[:3, 3]
    T_cb = T_camera_tcp @ np.linalg.inv(data.T_base_tcp)
    x = np.einsum("lab,lb->la", T_cb[data.left.view, :3, :3], X[data.left.point])
    x += T_cb[data.left.view, :3, 3]
    if np.any(x[:, 2] <= 0):
        return float("inf")
    uv = project(x, K, dist)
    return float(np.sqrt(np.mean(np.sum((uv - data.left.uv) ** 2, axis=1))))


def implied_corrections(obs: Observations, base: Baseline, name: str) -> np.ndarray:
    """Per-view robot pose corrections ``(n, 6)`` (rotation vector, translation;
    the convention of :mod:`solver.refine`) that make each reported TCP pose
    agree with OpenCV's target pose of that view, given hand-eye method
    ``name``'s ``T_camera_tcp`` and ``T_base_target``: what the images say the
    robot got wrong. Views without a target pose get zero."""
    T_ct, T_bt = base.hand_eye[name], base.T_base_target[name]
    out = np.zeros((len(obs.views), 6))
    for i, T_cam_target in zip(base.views, base.T_camera_target, strict=True):
        T_tcp_base = np.linalg.inv(T_ct) @ T_cam_target @ np.linalg.inv(T_bt)
        C = T_tcp_base @ obs.views[i].T_base_tcp
        out[i] = [*Rotation.from_matrix(C[:3, :3]).as_rotvec(), *C[:3, 3]]
    return out


def measured_pose_sigma(corrections: np.ndarray) -> tuple[float, float]:
    """``(deg, mm)`` per axis: the RMS of the implied corrections, floored at the
    named defaults (a robot cannot be trusted beyond its own accuracy)."""
    deg = float(np.degrees(np.sqrt(np.mean(corrections[:, :3] ** 2))))
    mm = float(1000 * np.sqrt(np.mean(corrections[:, 3:] ** 2)))
    return max(deg, rth.ROBOT_POSE_SIGMA_DEG), max(mm, rth.ROBOT_POSE_SIGMA_MM)


def _target_free_start(obs: Observations) -> BAState | None:
    """Initial values from the target-free closed form (seed 000's, or the general
    initialisation), the target placed by aligning its geometry with the
    reconstructed points (``Rotation.align_vectors`` on the centred sets)."""
    assert obs.target is not None
    free = flatten_observations(obs)
    state, _, _ = initial_state(obs, free, "auto", 0.5)
    if state is None or state.points_base is None:
        return None
    ids = [t for t in free.track_ids if t in obs.target.points]
    if len(ids) < 3:
        return None
    X = state.points_base[[free.track_ids.index(t) for t in ids]]
    P = np.array([obs.target.points[t] for t in ids], dtype=float)
    R, _ = Rotation.align_vectors(X - X.mean(axis=0), P - P.mean(axis=0))
    T_bt = _rigid(R.as_matrix(), X.mean(axis=0) - R.apply(P.mean(axis=0)))
    return replace(state, points_base=None, T_base_target=T_bt)


def _opencv_start(
    obs: Observations, base: Baseline, problem: Problem, K_known: np.ndarray | None
) -> tuple[str | None, float, Baseline, dict[str, Any]]:
    """The start: the best of OpenCV's hand-eye answers through the robot poses;
    without a known K also from calibrateCamera without distortion, which a small
    target's five-coefficient fit can spoil at high noise. Returns the chosen
    answer's name (``None`` when OpenCV gave none), its RMS, the baseline it came
    from, and the ``baseline`` section of the result."""
    baseline: dict[str, Any] = {
        "calibrate_camera": {
            "K": base.K.tolist(),
            "dist": base.dist.tolist(),
            "rms_px": base.rms_px,
        },
        "hand_eye": {},
    }
    candidates = {"": base}
    if K_known is None:
        candidates[" without distortion"] = opencv_baseline(obs, distortion=False)
    best, best_rms, start = None, float("inf"), base
    for label, cand in candidates.items():
        for name, T_ct in cand.hand_eye.items():
            rms = reprojection_rms(problem, cand.K, cand.dist, T_ct, cand.T_base_target[name])
            if not label:
                baseline["hand_eye"][name] = {
                    "R_camera_tcp": T_ct[:3, :3].tolist(),
                    "t_camera_tcp": T_ct[:3, 3].tolist(),
                    "reprojection_rms_px": rms,
                }
            if rms < best_rms:
                best, best_rms, start = name, rms, cand
                baseline["start"] = name + label
    if best is None and base.hand_eye:
        best = "park" if "park" in base.hand_eye else next(iter(base.hand_eye))
        baseline["start"] = best
    return best, best_rms, start, baseline


def _start_state(
    obs: Observations,
    problem: Problem,
    base: Baseline,
    best: str,
    best_rms: float,
    K_known: np.ndarray | None,
    baseline: dict[str, Any],
) -> tuple[BAState, str | None]:
    """The initial state from OpenCV's answer ``best``; when it does not reproject
    (calibrateCamera fails on a small 3-D target at high noise) and ``K`` is not
    known, from motioncal's target-free closed form. Returns the state and the
    OpenCV answer it came from (``None`` for the target-free start)."""
    T_ct = base.hand_eye[best]
    state = BAState(
        CameraState(base.K, base.dist),
        T_ct[:3, :3],
        T_ct[:3, 3],
        T_base_target=base.T_base_target[best],
    )
    if best_rms < rth.MAX_INIT_RMS_PX or K_known is not None:
        return state, best
    free_start = _target_free_start(obs)
    if free_start is None:
        return state, best
    baseline["start"] = "target-free closed form (OpenCV's answers do not reproject)"
    return free_start, None


def _robot_pose_prior(
    obs: Observations,
    base: Baseline,
    best: str | None,
    robot_pose_sigma: tuple[float, float] | str | None,
    state: BAState,
    diag: dict[str, Any],
) -> tuple[tuple[float, float] | str | None, BAState]:
    """``robot_pose_sigma="auto"``: the prior as wide as the inconsistency the target
    measures against OpenCV's answer ``best``, the start carrying those corrections
    (``"default"`` when there is no per-view target pose to measure against)."""
    if robot_pose_sigma == "auto" and best is None:
        robot_pose_sigma = "default"  # no per-view target poses to measure against
    if robot_pose_sigma == "auto":
        assert best is not None
        corrections = implied_corrections(obs, base, best)
        robot_pose_sigma = measured_pose_sigma(corrections)
        state = replace(state, corrections=corrections)
        diag["robot_pose_measured"] = {
            "sigma_deg": robot_pose_sigma[0],
            "sigma_mm": robot_pose_sigma[1],
            "source": f"reported poses against OpenCV's target poses ({best})",
        }
    return robot_pose_sigma, state


def solve_target(
    obs: Observations,
    distortion: str = "auto",
    robot_pose_sigma: tuple[float, float] | str | None = "auto",
    robust: bool = True,
    K: np.ndarray | list | None = None,
    dist: np.ndarray | list | None = None,
    compare_target_free: bool = True,
) -> dict[str, Any]:
    """``--method target``: OpenCV's baseline, then the joint refinement from it.

    The result is motioncal's refined answer; OpenCV's (``calibrateCamera``'s
    ``K``, ``dist`` and RMS, and the five hand-eye answers with their
    reprojection RMS through the robot poses) is in ``baseline``. With a known
    camera (``K``, optionally ``dist``) OpenCV's stage one is ``solvePnP`` and
    the refinement estimates the hand-eye transform and the target pose only.

    ``robot_pose_sigma``: ``"auto"`` (default) models per-view robot pose errors
    with a prior as wide as the inconsistency the target measures (the RMS of
    :func:`implied_corrections`, floored at the UR-level defaults), starting
    from those corrections; ``None`` treats the poses as exact; ``"default"`` or
    ``(deg, mm)`` as in :func:`solver.refine.solve_refine`.
    ``compare_target_free``: also solve the same views target-free and compare
    (:mod:`solver.board_check`: ``diagnostics.board_check``, a warning where they
    disagree by more than two combined sigma).
    """
    if obs.target is None:
        return make_result(
            "target", "missing_prior", [], {"missing": "target", "reason": "no target geometry"}
        )
    if obs.rig != "mono":
        raise ValueError("target: only a mono rig is supported")
    views = target_views(obs)
    diag: dict[str, Any] = {"target": obs.target.name, "target_views": len(views)}
    if len(views) < rth.MIN_VIEWS_REFINE:
        poses = [v.tcp_pose for v in obs.views]
        return make_result("target", "insufficient_views", [], diag, tcp_poses=poses)
    K_known = None if K is None else np.asarray(K, dtype=float)
    if K_known is not None and K_known.shape != (3, 3):
        raise ValueError(f"K: expected a 3x3 matrix, got shape {K_known.shape}")
    base = opencv_baseline(obs, K_known, None if dist is None else np.asarray(dist, float))
    problem = target_problem(obs)
    best, best_rms, base, baseline = _opencv_start(obs, base, problem, K_known)
    if best is None:  # OpenCV gave no hand-eye answer at all
        why = ["OpenCV's calibrateHandEye gave no answer on these views"]
        poses = [v.tcp_pose for v in obs.views]
        result = make_result(
            "target", "not_converged", ["opencv_failed"], diag, reasons=why, tcp_poses=poses
        )
        result["baseline"] = to_jsonable(baseline)
        return result
    state, measured_from = _start_state(obs, problem, base, best, best_rms, K_known, baseline)
    spec = camera_spec(obs)
    if K_known is not None:
        spec = replace(spec, fixed_intrinsics=True)
    robot_pose_sigma, state = _robot_pose_prior(
        obs, base, measured_from, robot_pose_sigma, state, diag
    )
    model = BAModel(spec, pose_sigma=pose_prior(robot_pose_sigma))
    outcome, model, ddiag = fit_model(problem.data, model, state, distortion, robust)
    diag["distortion_selection"] = ddiag
    diag["initialisation"] = {"method": baseline["start"]}
    untracked = {t for v in obs.views for t in v.points} - set(obs.target.points)
    diag["tracks_not_on_target"] = len(untracked)
    result = refinement_result("target", obs, problem, outcome, model, diag)
    result["baseline"] = to_jsonable(baseline)
    if compare_target_free and result["verdict"] == "ok":
        check, warnings = board_check(result, solve_refine(obs, distortion=distortion))
        result["diagnostics"]["board_check"] = check
        result["warnings"] = [*result["warnings"], *warnings]
    return result

"""Checking a calibration at poses it did not use: prediction, its covariance, two tests.

A calibration (a ``motioncal.result/1`` of the perspective refinement) says
where every scene point it reconstructed must appear from any TCP pose: a
point ``X`` (``points_tcp``, the TCP frame of the calibration's first view,
``T_base_tcp1``) seen from the TCP pose ``T_base_tcpk`` is at

    y = T_tcpk_tcp1 X,  T_tcpk_tcp1 = T_base_tcpk^-1 T_base_tcp1,
    x = R_camera_tcp y + t_camera_tcp,  uv = pi(K, dist, x)

(``pi``: :mod:`solver.camera_model`, OpenCV's model). Everything here is the
linearisation of that prediction.

**A stereo rig** (the refinement's ``intrinsics.right`` and ``right_left``): the right
camera sees ``x_right = R_right_left x + t_right_left``; its estimated intrinsics and
``T_right_left`` are parameters of the model (after the points and the fixed
distortion terms), the covariance is rebuilt from both cameras' observations (one
robot-pose correction per view for both) and the checks test both cameras' points
together.

**A camera fixed in the cell** (``mount: "fixed"``, :mod:`solver.eye_to_hand`):
a point ``X_tcp`` on the carried scene is at ``x = T_camera_base T_base_tcpk X_tcp``,
which is the prediction above with every robot pose inverted, as the eye-to-hand
solvers see it (``P_k = T_tcp_base_k`` in place of ``T_base_tcpk``,
``T_camera_base`` in place of the hand-eye, the points ``X = T_base_tcp1 X_tcp``
in the inverted first view's frame). :func:`calibrated_model` builds that model
from ``camera_base``, ``points_tcp`` and the poses reached, and everything below
runs on it unchanged: the hand-eye perturbation is then ``T_camera_base``'s
(camera frame), the pose test's correction the camera's, the robot-pose prior the
refinement's on the inverted poses. A drift check reports the change of the
camera's pose in the base frame (``T_base_camera``: ``w' = -R^T w``,
``dt' = -R^T ([t]x w + dt)``, :func:`solver.eye_to_hand.inverse_covariance`).

**The calibration's covariance.** The result keeps marginal 1-sigma values
only; the test needs the joint covariance of what the prediction depends on
(the estimated intrinsics, the hand-eye and the scene points are strongly
correlated: the points were reconstructed through the hand-eye). It is rebuilt
at the calibration's estimate from the observations it fitted (its inliers):
``Sigma = (J^T J / sigma^2 + P)^-1`` over the estimated intrinsics, the hand-eye
perturbation (``R = exp([w]x) R0``, ``t = t0 + dt``, ``w`` and ``dt`` in the
camera frame, the result's own convention), the points and a 6-dof correction
of every calibration view's TCP pose with the result's robot-pose prior ``P``
(Gauss-Newton, as :mod:`solver.refine.uncertainty`; ``sigma`` the result's
residual standard deviation), and the distortion coefficients the calibration
fixed at zero as nuisance parameters with the prior :data:`DISTORTION_PRIOR_SIGMA`
(the new views' points fall elsewhere in the image, where a distortion the
calibration could not see would otherwise be an unaccounted bias).
:func:`calibrated_model` returns it with the marginal 1-sigma values, which
agree with the result's own.

**Verification** (:func:`verify_views`). At new poses the tracked points
``uv`` are compared with the prediction: ``r = uv - uv_pred`` has, if the
calibration is right, covariance

    S = J Sigma J^T + sigma^2 I + J_pose Sigma_pose J_pose^T

(the calibration's uncertainty propagated, the tracking noise, the robot's
repeatability at the new poses; with the error shared within a view below). Two
tests, each at half of the stated false alarm rate :data:`FALSE_ALARM_RATE`
(Bonferroni: the pair at most that rate):

- the whole residual, ``r^T S^-1 r ~ chi2(n)``;
- the pose through the scene: the 6-dof correction of the camera pose (in the
  camera frame) that best explains ``r`` in generalised least squares,
  ``d = (A^T S^-1 A)^-1 A^T S^-1 r``, ``d^T (A^T S^-1 A) d ~ chi2(6)`` (the
  focused test of a wrong hand-eye or a moved camera; it is also reported in mm
  and degrees).

**Errors shared within a view.** The tracker's errors are not independent across the
tracks of a view: part of them moves all the tracks of a view together, as a small rigid
motion of the scene would (on the eye-to-hand cell, with the true camera and poses, a
view's six rigid-motion components of the track errors have chi2 about 10 where
independent errors give 6, and up to 66-198 on single views; docs/eye_to_hand.md). A
pose test over few views sees that error as a camera-pose error. It is measured, not
assumed: ``kappa`` (:func:`_view_excess`) is the ratio of the calibration's own residuals
along each view's six rigid-motion directions (``P_v``, :func:`_view_projection`), about
the camera-pose correction common to the views, to what independent errors of 1-sigma
``sigma`` leave there; a view's tracking error is then ``sigma^2 (I + (kappa - 1) P_v)``.
The rebuilt covariance carries it as the sandwich of the estimate that weighed the
views' errors as independent, ``H^-1 (H + B) H^-1`` (``B`` the shared part seen through
the Jacobian), the new views' noise as that term, and the check adds its own views'
excess where they show more (:func:`_check_excess`: the same measure on the new views,
about their common camera-pose correction, which a wrong camera pose moves and the
scatter about it does not). The pose test's reference is then ``6 F(6, nu_eff)``, the
estimated share of its covariance counted with the degrees of freedom it was estimated
from (:func:`_pose_test_dof`); the whole-residual test's the scaled chi-square of the
residuals' own fourth moment (:func:`_residual_p_value`: a few tracks several sigma
off and most well inside spread a sum of squares more than ``chi2(n)``).

**Drift**: :mod:`solver.drift` estimates the change of the camera parameters from
re-check views on this model.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2
from scipy.stats import f as f_dist

from solver.camera_model import (
    DIST_TERMS,
    INTRINSIC_TERMS,
    camera_matrix,
    full_dist,
    project_with_jacobians,
)
from solver.eye_to_hand import FIXED, camera_sections
from solver.poses import pose_to_matrix

FALSE_ALARM_RATE = 0.01
"""Probability that a right calibration (or one that has not drifted) is flagged:
1 %, split equally between a check's tests (Bonferroni, so the check as a whole
stays at or below it). 20 checks of right calibrations then flag none with
probability 0.82 and at most one with 0.98."""

OUTLIER_Z = 6.0
"""A verification coordinate whose residual exceeds 6 of its predicted standard
deviations is a tracking mismatch (probability 2e-9 per coordinate for a right
calibration), set aside and counted rather than tested."""

MAX_OUTLIER_FRACTION = 0.1
"""More than 10 % of the coordinates set aside is not mismatches: the check fails."""

DISTORTION_PRIOR_SIGMA = {"k1": 0.05, "k2": 0.05, "p1": 0.001, "p2": 0.001, "k3": 0.05}
"""1-sigma of a distortion coefficient the calibration did not estimate (fixed at zero,
e.g. ``distortion_unobservable``: the points cover the image centre only): what a
machine-vision lens has (the simulated OAK's k1 = -0.035, k2 = 0.012, tangential
terms under 0.001: about 4 px at the corners). Without it the new views' points,
elsewhere in the image, carry the unmodelled distortion as a bias the covariance
knows nothing of (bench/drift.py: the intrinsics test's p-values were skewed low)."""

HAND_EYE_TERMS = ("wx", "wy", "wz", "tx", "ty", "tz")
"""The hand-eye perturbation: rotation ``w`` (rad) and translation ``dt`` (m),
both in the camera frame (``R = exp([w]x) R0``, ``t = t0 + dt``); for a fixed camera
the perturbation of ``T_camera_base``, the same way."""

CAMERA_PARAMETERS = {"hand": "hand_eye", FIXED: "camera_base"}
"""The name of the camera's pose among the model's parameters, by mount: the hand-eye
(``T_camera_tcp``'s perturbation) on the arm, ``T_camera_base``'s fixed in the cell
(a drift check reports the latter as ``base_camera``, the camera's pose in the base
frame: :data:`solver.drift.DRIFT_POSE_NAMES`)."""


class VerificationError(ValueError):
    """The result cannot be checked (not a refined calibration, no points, ...)."""


@dataclass
class RightCamera:
    """A stereo rig's right camera: ``x_right = R_right_left x + t_right_left`` (``x`` in
    the left camera's frame), its intrinsics; the estimated ones are parameters of the
    model, as is ``T_right_left`` (perturbed as the hand-eye: ``exp([w]x) R``, ``t + dt``,
    in the right camera's frame)."""

    K: np.ndarray
    dist: np.ndarray
    R_right_left: np.ndarray
    t_right_left: np.ndarray
    intrinsic_terms: list[str]

    @property
    def n_parameters(self) -> int:
        return len(self.intrinsic_terms) + 6


@dataclass
class CalibratedModel:
    """A calibration as the linear model of its predictions (see the module docstring)."""

    K: np.ndarray
    dist: np.ndarray
    R_camera_tcp: np.ndarray  # mount fixed: R_camera_base (module docstring)
    t_camera_tcp: np.ndarray  # mount fixed: t_camera_base
    T_base_tcp1: np.ndarray  # mount fixed: T_tcp_base of view 1 (the poses inverted)
    point_ids: list[str]
    points: np.ndarray  # (k, 3) in the TCP frame of view 1
    sigma_px: float
    intrinsic_terms: list[str]  # the estimated ones, among INTRINSIC_TERMS + DIST_TERMS
    covariance: np.ndarray  # (p, p) over intrinsics, hand-eye, points (pose corrections out)
    pose_sigma: tuple[float, float]  # robot repeatability: metres, radians (0: exact)
    nuisance_terms: list[str] = field(default_factory=list)  # fixed distortion, with a prior
    mount: str = "hand"  # "fixed": a camera fixed in the cell (module docstring)
    right: RightCamera | None = None  # a stereo rig's right camera (module docstring)
    view_excess: float = 1.0  # the tracks' error shared within a view (module docstring)
    error_moment4: float = 3.0  # E[(r / sigma)^4] of the tracks' errors (3: normal)
    excess_views: int = 0  # the views view_excess was measured on

    def robot_pose(self, tcp_pose: Any) -> np.ndarray:
        """The pose of a view as the model sees it: ``T_base_tcpk``, or for a fixed
        camera its inverse ``T_tcp_base_k`` (the eye-to-hand solvers' swap)."""
        T = pose_to_matrix(tcp_pose)
        return np.linalg.inv(T) if self.mount == FIXED else T

    @property
    def names(self) -> list[str]:
        """The parameters: camera (intrinsics, hand-eye), points, fixed distortion terms."""
        pts = [f"X{i}.{a}" for i in self.point_ids for a in "xyz"]
        nuisance = [f"dist.{t}" for t in self.nuisance_terms]
        pose = CAMERA_PARAMETERS[self.mount]
        right = []
        if self.right is not None:
            right = [f"right.{t}" for t in self.right.intrinsic_terms]
            right += [f"right_left.{t}" for t in HAND_EYE_TERMS]
        return [
            *self.intrinsic_terms, *(f"{pose}.{t}" for t in HAND_EYE_TERMS), *pts, *nuisance,
            *right,
        ]  # fmt: skip

    @property
    def n_camera(self) -> int:
        """Intrinsics and hand-eye: the parameters a drift check estimates."""
        return len(self.intrinsic_terms) + 6

    def sigma(self) -> dict[str, float]:
        """Marginal 1-sigma of the intrinsics and the hand-eye (rad, m)."""
        names = self.names[: self.n_camera]
        return {n: float(np.sqrt(self.covariance[i, i])) for i, n in enumerate(names)}


@dataclass
class ViewPrediction:
    """One view's prediction of some points and its derivatives (``m`` points)."""

    uv: np.ndarray  # (m, 2)
    depth: np.ndarray  # (m,) camera-frame z, metres
    d_camera: np.ndarray  # (2m, n_camera): intrinsics then hand-eye
    d_points: np.ndarray  # (2m, 3m): block diagonal in the points, dense here
    d_pose: np.ndarray  # (2m, 6): the TCP pose correction (translation m, rotation rad)
    d_nuisance: np.ndarray  # (2m, len(nuisance_terms)): the fixed distortion terms
    d_right: np.ndarray  # (2m, right.n_parameters): a stereo rig's right camera


def _skew(v: np.ndarray) -> np.ndarray:
    """``[v]x`` for a stack ``(m, 3)`` -> ``(m, 3, 3)``."""
    z = np.zeros(len(v))
    return np.stack(
        [
            np.stack([z, -v[:, 2], v[:, 1]], axis=1),
            np.stack([v[:, 2], z, -v[:, 0]], axis=1),
            np.stack([-v[:, 1], v[:, 0], z], axis=1),
        ],
        axis=1,
    )


def _intrinsic_columns(proj: Any, terms: list[str]) -> list[np.ndarray]:
    return [
        proj.d_intrinsics[:, :, INTRINSIC_TERMS.index(t)]
        if t in INTRINSIC_TERMS
        else proj.d_dist[:, :, DIST_TERMS.index(t)]
        for t in terms
    ]


def _stacked(cols: list[np.ndarray], m: int) -> np.ndarray:
    return np.stack(cols, axis=2) if cols else np.zeros((m, 2, 0))


def predict_view(
    model: CalibratedModel, tcp_pose: Any, idx: np.ndarray, camera: str = "left"
) -> ViewPrediction:
    """The prediction of points ``idx`` (indices into ``model.points``) seen from
    ``tcp_pose`` (UR pose of ``T_base_tcpk``) by ``camera`` (``right``: a stereo rig's
    right camera, through ``T_right_left``) and its Jacobians (``d_right``: the right
    camera's parameters, empty for the left one)."""
    T_k1 = np.linalg.inv(model.robot_pose(tcp_pose)) @ model.T_base_tcp1
    X = model.points[idx]
    y = X @ T_k1[:3, :3].T + T_k1[:3, 3]
    R = model.R_camera_tcp
    x = y @ R.T + model.t_camera_tcp
    m, rig = len(idx), model.right
    if camera == "right":
        if rig is None:
            raise VerificationError("a right-camera view of a calibration with no right camera")
        x_seen = x @ rig.R_right_left.T + rig.t_right_left
        proj = project_with_jacobians(x_seen, rig.K, rig.dist)
        d_x = proj.d_x @ rig.R_right_left  # d uv / d x (left camera frame)
        d_intr = np.zeros((m, 2, len(model.intrinsic_terms)))
        d_rl = np.concatenate([proj.d_x @ -_skew(x_seen - rig.t_right_left), proj.d_x], axis=2)
        d_right = np.concatenate([_stacked(_intrinsic_columns(proj, rig.intrinsic_terms), m),
                                  d_rl], axis=2)  # fmt: skip
        d_nuisance = np.zeros((m, 2, len(model.nuisance_terms)))
    else:
        x_seen = x
        proj = project_with_jacobians(x, model.K, model.dist)
        d_x = proj.d_x
        d_intr = _stacked(_intrinsic_columns(proj, model.intrinsic_terms), m)
        d_right = np.zeros((m, 2, 0 if rig is None else rig.n_parameters))
        d_nuisance = proj.d_dist[:, :, [DIST_TERMS.index(t) for t in model.nuisance_terms]]
    d_w = d_x @ -_skew(x - model.t_camera_tcp)  # (m, 2, 3)
    d_camera = np.concatenate([d_intr, d_w, d_x], axis=2)
    d_X = d_x @ (R @ T_k1[:3, :3])  # (m, 2, 3)
    d_points = np.zeros((2 * m, 3 * m))
    for j in range(m):
        d_points[2 * j : 2 * j + 2, 3 * j : 3 * j + 3] = d_X[j]
    # T_base_tcpk exp(xi): y' = exp(-[phi]x)(y - rho)
    d_y = np.concatenate([-np.broadcast_to(np.eye(3), (m, 3, 3)), _skew(y)], axis=2)
    d_pose = d_x @ R @ d_y
    return ViewPrediction(
        proj.uv, x_seen[:, 2], d_camera.reshape(2 * m, -1), d_points, d_pose.reshape(2 * m, 6),
        d_nuisance.reshape(2 * m, -1), d_right.reshape(2 * m, -1),
    )  # fmt: skip


# --------------------------------------------------------------------------- the calibration


def _intrinsic_terms(result: dict[str, Any]) -> list[str]:
    estimated = (result.get("intrinsics") or {}).get("estimated") or []
    return [t for t in (*INTRINSIC_TERMS, *DIST_TERMS) if t in estimated]


def _fitted_views(result: dict[str, Any]) -> list[tuple[list[float], dict, dict | None]]:
    """The calibration's inlier observations by view: (TCP pose, points by track, the
    right camera's points by track or ``None``)."""
    diag = result.get("diagnostics") or {}
    residuals = diag.get("residuals") or {}
    poses = diag.get("tcp_poses") or []
    if residuals.get("stride", 1) != 1 or not residuals.get("views"):
        raise VerificationError("the result does not keep every residual (stride != 1)")
    by_view: dict[int, dict[str, dict]] = {}
    for rv in residuals["views"]:
        pts = {
            str(t): (float(uv[0]), float(uv[1]))
            for t, uv, inl in zip(rv["tracks"], rv["uv"], rv["inlier"], strict=True)
            if inl
        }
        by_view.setdefault(int(rv["view"]), {})[rv.get("camera", "left")] = pts
    return [
        (list(poses[v]), cams.get("left") or {}, cams.get("right"))
        for v, cams in sorted(by_view.items())
    ]


def _right_camera(result: dict[str, Any], mount: str) -> RightCamera | None:
    """A stereo result's right camera and ``T_right_left`` (``None`` for a mono one)."""
    right = (result.get("intrinsics") or {}).get("right")
    pose = (result.get("camera_base" if mount == FIXED else "hand_eye") or {}).get("right_left")
    if not right or not pose:
        return None
    return RightCamera(
        K=camera_matrix(
            right["fx"], right["fy"], right["cx"], right["cy"], right.get("skew") or 0.0
        ),
        dist=full_dist(right.get("dist")),
        R_right_left=np.asarray(pose["R_right_left"], float),
        t_right_left=np.asarray(pose["t_right_left"], float),
        intrinsic_terms=[
            t for t in (*INTRINSIC_TERMS, *DIST_TERMS) if t in (right.get("estimated") or [])
        ],
    )


def calibrated_model(result: dict[str, Any], distortion_prior: bool = True) -> CalibratedModel:
    """The calibration in ``result`` as the linear model of its predictions, its joint
    covariance rebuilt from the observations it fitted (module docstring);
    ``distortion_prior=False`` takes the fixed distortion as exact (for comparison)."""
    if result.get("verdict") != "ok" or result.get("method") not in ("refine", "target"):
        raise VerificationError(
            f"a calibration to check must be a refined one with verdict 'ok' "
            f"(this is {result.get('method')!r}, {result.get('verdict')!r})"
        )
    mount = result.get("mount", "hand")
    R_camera, t_camera = _camera_pose(result, mount)
    intr = result["intrinsics"]
    pts = result.get("points_tcp") or {}
    if not pts:
        raise VerificationError("the result has no reconstructed scene points")
    diag = result["diagnostics"]
    pose = diag.get("robot_pose") or {}
    pose_sigma = (
        float(pose.get("prior_sigma_mm") or 0.0) * 1e-3,
        np.radians(float(pose.get("prior_sigma_deg") or 0.0)),
    )
    ids = list(pts)
    points = np.array([pts[i] for i in ids], float)
    T_first = pose_to_matrix(diag["tcp_poses"][0])
    if mount == FIXED:  # the swap of solver.eye_to_hand: X = T_base_tcp1 X_tcp, P_1 = T_tcp1_base
        points = points @ T_first[:3, :3].T + T_first[:3, 3]
        T_first = np.linalg.inv(T_first)
    model = CalibratedModel(
        K=camera_matrix(intr["fx"], intr["fy"], intr["cx"], intr["cy"], intr.get("skew") or 0.0),
        dist=full_dist(intr.get("dist")),
        R_camera_tcp=R_camera,
        t_camera_tcp=t_camera,
        T_base_tcp1=T_first,
        point_ids=ids,
        points=points,
        sigma_px=float(diag["residual_sigma_px"]),
        intrinsic_terms=_intrinsic_terms(result),
        nuisance_terms=[t for t in DIST_TERMS if t not in _intrinsic_terms(result)]
        if distortion_prior
        else [],
        covariance=np.zeros((0, 0)),
        pose_sigma=pose_sigma,
        mount=mount,
        right=_right_camera(result, mount),
    )
    fitted = _fitted_views(result)
    rows = [_view_rows(model, view) for view in fitted]
    idx, inv = _inverse_information(model, rows)
    keep = len(model.names)
    model.view_excess = _view_excess(model, rows, inv[:keep, :keep])
    model.error_moment4 = _error_moment4(model, rows)
    model.excess_views = len(fitted)
    if model.view_excess > 1.0:
        inv = _sandwich(model, rows, idx, inv)
    model.covariance = _as_reported(model, inv[:keep, :keep], result)
    return model


def _view_projection(d_pose: np.ndarray) -> np.ndarray:
    """``D (D^T D)^-1 D^T``: the projection of a view's coordinates onto the six directions
    an apparent rigid motion of its points takes (``D`` its pose-correction columns)."""
    return d_pose @ np.linalg.solve(d_pose.T @ d_pose, d_pose.T)


def _view_excess(model: CalibratedModel, rows: list, cov: np.ndarray) -> float:
    """How much more of the tracking error lies along each view's six rigid-motion
    directions than independent errors put there: ``kappa = sum_v q_v / sum_v e_v``
    over the calibration's own views (``rows``, their :func:`_view_rows`; at least 1), with
    ``q_v = r_v^T P_v r_v / sigma^2``
    (``r_v`` the view's residuals at the calibration's estimate, ``P_v``
    :func:`_view_projection`) and ``e_v = 6 - tr(P_v H_vv)`` its expectation for
    independent errors of 1-sigma ``sigma`` (the hat matrix ``H_vv = J_v cov J_v^T /
    sigma^2``, ``cov`` the plain rebuilt covariance: what the shared parameters absorb of
    the view). Module docstring, "errors shared within a view"."""
    s2, nc = model.sigma_px**2, model.n_camera
    used = []
    for uv, preds, J in rows:
        if preds and len(uv) > 6:
            r = uv - np.concatenate([pred.uv.ravel() for _, _, pred in preds])
            used.append((r, J, np.vstack([pred.d_pose for _, _, pred in preds])))
    if not used:
        return 1.0
    # the camera pose's correction common to the views taken out first: the excess is the
    # views' scatter about it (a result whose camera pose alone was moved, as the
    # benchmark's wrong calibrations, keeps its kappa)
    A = np.vstack([J[:, nc - 6 : nc] for _, J, _ in used])
    common = np.linalg.lstsq(A, np.concatenate([r for r, _, _ in used]), rcond=None)[0]
    q = e = 0.0
    for r, J, d_pose in used:
        r = r - J[:, nc - 6 : nc] @ common
        P = _view_projection(d_pose)
        q += float(r @ P @ r) / s2
        e += 6.0 - float(np.sum(P * (J @ cov @ J.T))) / s2
    return max(1.0, q / e) if e > 0 else 1.0


def _error_moment4(model: CalibratedModel, rows: list) -> float:
    """``E[(r / sigma)^4]`` of the calibration's residuals (its inliers, at its estimate;
    ``rows`` its views' :func:`_view_rows`):
    the tails of the tracking error, which set the spread of the whole-residual test's
    sum of squares (:func:`_residual_p_value`); 3 for normal errors, and never taken
    below it."""
    z = []
    for uv, preds, _ in rows:
        if preds:
            z.append(uv - np.concatenate([pred.uv.ravel() for _, _, pred in preds]))
    if not z:
        return 3.0
    return max(3.0, float(np.mean((np.concatenate(z) / model.sigma_px) ** 4)))


def _residual_p_value(
    t2: float, dof: int, moment4: float, alpha: float = FALSE_ALARM_RATE
) -> tuple[float, float]:
    """The whole-residual test's p-value and its threshold at ``alpha / 2``, as a scaled
    chi-square ``g chi2(h)`` with the statistic's mean ``dof`` and variance
    ``dof (m4 - 1)`` (``m4`` :func:`_error_moment4`; Satterthwaite): with normal errors
    ``m4 = 3``, ``g = 1``, ``h = dof``, the plain ``chi2(dof)``. Heavy-tailed tracking
    errors (a few tracks several sigma off, most well inside) spread a sum of squares
    more than ``chi2`` does."""
    g = (moment4 - 1.0) / 2.0
    h = dof / g
    return float(chi2.sf(t2 / g, h)), g * float(chi2.isf(alpha / 2, h))


def _pose_test_dof(cov_d: np.ndarray, cov_known: np.ndarray, n_views: int) -> float:
    """The pose test's denominator degrees of freedom: ``q / 6 ~ F(6, nu_eff)``. The share
    ``f = 1 - tr(cov_d^-1 cov_known) / 6`` of the correction's covariance is the error
    shared within a view, whose size was estimated from ``n_views`` views (``6 (n - 1)``
    degrees of freedom: each view's six rigid-motion components about the common
    camera-pose correction, :func:`_view_excess`, :func:`_check_excess`);
    Welch-Satterthwaite, ``nu_eff = nu / f^2`` (infinite, the plain ``chi2(6)``, when
    nothing was estimated)."""
    nu_eff = _satterthwaite_dof(cov_d, cov_known, 6.0 * max(n_views - 1, 1))
    return 1e12 if nu_eff is None else nu_eff


def _satterthwaite_dof(cov: np.ndarray, cov_known: np.ndarray, nu: float) -> float | None:
    """Welch-Satterthwaite's degrees of freedom of a ``k x k`` covariance ``cov`` whose
    part beyond ``cov_known`` was estimated with ``nu`` degrees of freedom: ``nu / f^2``,
    ``f = 1 - tr(cov^-1 cov_known) / k`` the estimated share; None where nothing was
    estimated (``f`` at most 1e-9: the plain chi-square)."""
    share = 1.0 - float(np.trace(np.linalg.solve(cov, cov_known))) / len(cov)
    return float(nu / share**2) if share > 1e-9 else None


def _n_views(model: CalibratedModel) -> int:
    """How many views the calibration's excess was measured on."""
    return model.excess_views


def _view_noise(
    model: CalibratedModel, d_pose: np.ndarray, projection: np.ndarray | None = None
) -> np.ndarray:
    """A view's tracking-error covariance beyond the independent ``sigma^2 I``: the error
    shared by its tracks, ``(kappa - 1) sigma^2 P_v`` (:func:`_view_excess`; ``projection``
    the view's ``P_v`` where the caller has it)."""
    if model.view_excess <= 1.0:
        return np.zeros((len(d_pose), len(d_pose)))
    P = _view_projection(d_pose) if projection is None else projection
    return (model.view_excess - 1.0) * model.sigma_px**2 * P


def _as_reported(model: CalibratedModel, cov: np.ndarray, result: dict[str, Any]) -> np.ndarray:
    """The rebuilt covariance with each camera parameter's 1-sigma raised to the one the
    result reports where that is larger (rows and columns scaled: the correlations kept).
    The refinement reports, per parameter, the larger of ``sigma^2 (J^T J)^-1`` and the
    track-clustered (sandwich) covariance (``diagnostics.track_correlation_inflation``):
    errors shared along a track, which the rebuild from independent residuals does not
    see (on the eye-to-hand cell the rebuilt camera-pose 1-sigma were 0.6-0.8 of the
    reported ones, and 3 of 5 right calibrations failed the pose test)."""
    reported = (result.get("diagnostics") or {}).get("parameter_sigma") or {}
    names = [n.replace(f"{CAMERA_PARAMETERS[model.mount]}.", "hand_eye.") for n in model.names]
    scale = np.ones(len(names))
    for i, name in enumerate(names[: model.n_camera]):
        stated = reported.get(name)
        if stated is not None and np.isfinite(stated) and cov[i, i] > 0:
            scale[i] = max(1.0, float(stated) / np.sqrt(cov[i, i]))
    return cov * np.outer(scale, scale)


def _camera_pose(result: dict[str, Any], mount: str) -> tuple[np.ndarray, np.ndarray]:
    """The calibrated camera pose the prediction uses: ``T_camera_tcp`` (the hand-eye) on
    the arm, ``T_camera_base`` fixed in the cell."""
    if mount == FIXED and (result.get("camera_base") or {}).get("t_camera_base") is not None:
        cb = result["camera_base"]
        return np.asarray(cb["R_camera_base"], float), np.asarray(cb["t_camera_base"], float)
    he = result.get("hand_eye") or {}
    if mount == "hand" and he.get("t_camera_tcp") is not None:
        return np.asarray(he["R_camera_tcp"], float), np.asarray(he["t_camera_tcp"], float)
    raise VerificationError(
        f"the result has no camera pose to predict with (mount {mount!r}: "
        f"{'camera_base' if mount == FIXED else 'hand_eye'} with a translation)"
    )


def _observed(view: tuple) -> list[tuple[str, dict]]:
    """A view's points by camera: ``(pose, points)`` or ``(pose, points, points_right)``."""
    right = view[2] if len(view) > 2 else None
    return [("left", view[1])] + ([("right", right)] if right else [])


def _view_rows(model: CalibratedModel, view: tuple) -> tuple[np.ndarray, list, np.ndarray]:
    """One view's rows over every camera that saw it: the observed ``uv`` stacked, the
    predictions (camera, point indices, :class:`ViewPrediction`), the Jacobian over the
    kept parameters (camera, points, fixed distortion, right camera; module docstring)."""
    index = {t: i for i, t in enumerate(model.point_ids)}
    nc, k, nn = model.n_camera, len(model.point_ids), len(model.nuisance_terms)
    width = len(model.names)
    uvs, preds, Js = [], [], []
    for camera, points in _observed(view):
        ids = [t for t in points if t in index and (model.right is not None or camera == "left")]
        if not ids:
            continue
        idx = np.array([index[t] for t in ids], dtype=int)
        pred = predict_view(model, view[0], idx, camera)
        J = np.zeros((2 * len(idx), width))
        J[:, :nc] = pred.d_camera
        J[:, nc + (3 * idx[:, None] + np.arange(3)).ravel()] = pred.d_points
        J[:, nc + 3 * k : nc + 3 * k + nn] = pred.d_nuisance
        J[:, nc + 3 * k + nn :] = pred.d_right
        uvs.append(np.array([points[t] for t in ids], float).ravel())
        preds.append((camera, idx, pred))
        Js.append(J)
    if not Js:
        return np.zeros(0), [], np.zeros((0, width))
    return np.concatenate(uvs), preds, np.vstack(Js)


def _covariance(model: CalibratedModel, views: list) -> np.ndarray:
    """The rebuilt covariance over camera, points, the fixed distortion terms and a stereo
    rig's right camera, the view poses marginalised (:func:`_inverse_information`), with
    the errors shared within a view carried where ``model.view_excess`` says so
    (:func:`_sandwich`)."""
    rows = [_view_rows(model, view) for view in views]
    idx, inv = _inverse_information(model, rows)
    if model.view_excess > 1.0:
        inv = _sandwich(model, rows, idx, inv)
    keep = len(model.names)
    return inv[:keep, :keep]


def _whitened_views(model: CalibratedModel, rows: list):
    """Per view with points (``rows`` the views' :func:`_view_rows`): its rows whitened,
    ``[J | d_pose] / sigma``, the unknowns they are of (all but the poses, then its own
    pose's six) and its pose-correction columns ``d_pose``."""
    keep = len(model.names)
    for v, (_, preds, J) in enumerate(rows):
        if not preds:
            continue
        d_pose = np.vstack([pred.d_pose for _, _, pred in preds])
        cols = np.concatenate([np.arange(keep), keep + 6 * v + np.arange(6)])
        yield np.hstack([J, d_pose]) / model.sigma_px, cols, d_pose


def _inverse_information(model: CalibratedModel, rows: list) -> tuple[np.ndarray, np.ndarray]:
    """``(J^T J / sigma^2 + P)^-1`` over camera, points, the fixed distortion terms (their
    prior :data:`DISTORTION_PRIOR_SIGMA`), a stereo rig's right camera and the view poses
    (the robot-pose prior, one correction per pose for both cameras), from the views'
    :func:`_view_rows`; ``(idx, inverse)``, ``idx`` the unknowns it is over (without the
    poses where they are exact). Its first ``len(model.names)`` rows and columns are the
    covariance with the poses marginalised."""
    nc, k, n = model.n_camera, len(model.point_ids), len(rows)
    keep = len(model.names)
    info = np.zeros((keep + 6 * n, keep + 6 * n))
    for Jw, cols, _ in _whitened_views(model, rows):
        info[np.ix_(cols, cols)] += Jw.T @ Jw
    nn = len(model.nuisance_terms)
    prior = [DISTORTION_PRIOR_SIGMA[t] for t in model.nuisance_terms]
    info[nc + 3 * k : nc + 3 * k + nn, nc + 3 * k : nc + 3 * k + nn] += np.diag(
        1.0 / np.square(prior)
    )
    rho, phi = model.pose_sigma
    if rho > 0 and phi > 0:
        info[keep:, keep:] += np.diag(1.0 / np.tile([rho] * 3 + [phi] * 3, n) ** 2)
        idx = np.arange(len(info))
    else:
        idx = np.arange(keep)  # exact poses: no corrections
    return idx, np.linalg.inv(info[np.ix_(idx, idx)])


def _sandwich(model: CalibratedModel, rows: list, idx: np.ndarray, inv: np.ndarray) -> np.ndarray:
    """``inv + inv S inv``, the errors shared within a view (:func:`_view_noise`) carried
    through the estimate, which weighs the views as independent: ``S = sum_v J_v^T N_v
    J_v / sigma^2`` (``J_v`` the view's whitened rows; ``inv`` and ``idx``
    :func:`_inverse_information`'s)."""
    keep, n = len(model.names), len(rows)
    shared = np.zeros((keep + 6 * n, keep + 6 * n))
    for Jw, cols, d_pose in _whitened_views(model, rows):
        shared[np.ix_(cols, cols)] += Jw.T @ _view_noise(model, d_pose) @ Jw / model.sigma_px**2
    return inv + inv @ shared[np.ix_(idx, idx)] @ inv


# --------------------------------------------------------------------------- new views


@dataclass
class _Stacked:
    """The new views' residuals and their derivatives, stacked."""

    r: np.ndarray  # (N,)
    J: np.ndarray  # (N, p): camera and points
    noise: np.ndarray  # (N, N): tracking noise and robot repeatability
    views: list[tuple[int, slice, np.ndarray]]  # (view, rows, depth)
    count: int  # points
    cameras: list[str]  # the cameras whose points are in r
    rigid: np.ndarray  # (N, N): each view's rigid-motion projection, by block
    d_pose: list[np.ndarray]  # per entry of views: its rows' derivative by a TCP-pose correction


def _stack(model: CalibratedModel, views: list) -> _Stacked:
    rs, Js, noise_blocks, rows, start, cameras, rigid = [], [], [], [], 0, set(), []
    d_poses = []
    rho, phi = model.pose_sigma
    pose_cov = np.diag([rho**2] * 3 + [phi**2] * 3)
    for v, view in enumerate(views):
        uv, preds, J = _view_rows(model, view)
        if not preds:
            continue
        d_pose = np.vstack([pred.d_pose for _, _, pred in preds])
        rs.append(uv - np.concatenate([pred.uv.ravel() for _, _, pred in preds]))
        Js.append(J)
        d_poses.append(d_pose)
        rigid.append(_view_projection(d_pose))
        noise_blocks.append(
            model.sigma_px**2 * np.eye(len(uv))
            + d_pose @ pose_cov @ d_pose.T
            + _view_noise(model, d_pose, rigid[-1])
        )
        depth = np.concatenate([pred.depth for _, _, pred in preds])
        cameras.update(camera for camera, _, _ in preds)
        rows.append((v, slice(start, start + len(uv)), depth))
        start += len(uv)
    if not rs:
        raise VerificationError(
            "none of the calibration's scene points was tracked in the new views"
        )
    N = start
    noise, projection = np.zeros((N, N)), np.zeros((N, N))
    for (_, sl, _), block, P in zip(rows, noise_blocks, rigid, strict=True):
        noise[sl, sl], projection[sl, sl] = block, P
    return _Stacked(
        np.concatenate(rs), np.vstack(Js), noise, rows, N // 2, sorted(cameras), projection,
        d_poses,
    )  # fmt: skip


def _check_excess(
    model: CalibratedModel, S: np.ndarray, r: np.ndarray, A: np.ndarray, W: np.ndarray
) -> float:
    """The new views' own excess of error shared within a view, beyond what ``S`` (their
    predicted covariance) holds: ``delta`` such that the views' rigid-motion components
    about the camera-pose correction common to them (``r' = (I - H) r``, ``H`` the
    least-squares fit of ``A``, the camera pose's columns) have the size they show,
    ``E[r'^T W r'] = tr(W M S M^T) + delta sigma^2 tr(W M W M^T)`` with ``M = I - H`` and
    ``W`` the views' rigid-motion projections (:func:`_view_projection`, by block); 0
    when they show no more. A wrong camera pose moves the views together: the common
    fit takes it, the scatter about it does not grow (module docstring)."""  # fmt: skip
    M = -A @ np.linalg.solve(A.T @ A, A.T)
    M[np.diag_indices_from(M)] += 1.0
    rp = M @ r
    WM = W @ M
    expected = float(np.sum(WM * (S @ M.T).T))  # tr(W M S M^T)
    per_unit = model.sigma_px**2 * float(np.sum(WM * WM.T))  # sigma^2 tr(W M W M)
    return max(0.0, (float(rp @ W @ rp) - expected) / per_unit)


def _gls(A: np.ndarray, S: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Generalised least squares ``r ~ A d`` with covariance ``S``: ``d`` and ``cov(d)``."""
    L = np.linalg.cholesky(S)
    Aw = np.linalg.solve(L, A)
    rw = np.linalg.solve(L, r)
    cov = np.linalg.inv(Aw.T @ Aw)
    return cov @ (Aw.T @ rw), cov


def _pose_report(d: np.ndarray, cov: np.ndarray) -> dict[str, Any]:
    """A camera-pose correction (w rad, dt m) in degrees and millimetres."""
    sd = np.sqrt(np.diag(cov))
    return {
        "rotation_deg": float(np.degrees(np.linalg.norm(d[:3]))),
        "translation_mm": float(1e3 * np.linalg.norm(d[3:])),
        "rotation_deg_xyz": np.degrees(d[:3]).tolist(),
        "translation_mm_xyz": (1e3 * d[3:]).tolist(),
        "sigma_rotation_deg_xyz": np.degrees(sd[:3]).tolist(),
        "sigma_translation_mm_xyz": (1e3 * sd[3:]).tolist(),
    }


def _per_view(st: _Stacked, f: float) -> list[dict[str, Any]]:
    """Each view's error: RMS and largest in px, RMS in mm at the scene (px * depth / f)."""
    out = []
    for v, sl, depth in st.views:
        norm = np.linalg.norm(st.r[sl].reshape(-1, 2), axis=1)
        out.append(
            {
                "view": v,
                "points": len(norm),
                "rms_px": float(np.sqrt(np.mean(norm**2))),
                "max_px": float(norm.max()),
                "rms_mm": float(1e3 * np.sqrt(np.mean((norm * depth / f) ** 2))),
            }
        )
    return out


def verify_views(
    model: CalibratedModel, views: list, alpha: float = FALSE_ALARM_RATE
) -> dict[str, Any]:
    """Check ``model`` against ``views`` (``(tcp_pose, {track: (u, v)})`` at poses it did
    not use): errors in px, mm at the scene and degrees, the two tests, ``passed``."""
    st = _stack(model, views)
    nc = model.n_camera
    S = st.J @ model.covariance @ st.J.T + st.noise
    z = st.r / np.sqrt(np.diag(S))
    keep = np.abs(z) <= OUTLIER_Z
    outlier_fraction = float(1.0 - keep.mean())
    if outlier_fraction > MAX_OUTLIER_FRACTION:  # not mismatches: every coordinate tested
        keep = np.ones_like(keep)
    Sk, rk = S[np.ix_(keep, keep)], st.r[keep]
    A = st.J[keep][:, nc - 6 : nc]
    Wk = st.rigid[np.ix_(keep, keep)]
    delta = _check_excess(model, Sk, rk, A, Wk)
    shared = (model.view_excess - 1.0 + delta) * model.sigma_px**2 * Wk  # estimated
    Sk = Sk + delta * model.sigma_px**2 * Wk
    L = np.linalg.cholesky(Sk)
    w = np.linalg.solve(L, rk)
    t2, dof = float(w @ w), int(keep.sum())
    d, cov_d = _gls(A, Sk, rk)
    q = float(d @ np.linalg.solve(cov_d, d))
    _, cov_known = _gls(A, Sk - shared, rk)  # without the estimated shared error
    n_views = len(st.views) if delta > 0 else _n_views(model)
    pose_dof = _pose_test_dof(cov_d, cov_known, n_views)
    p_all, residual_threshold = _residual_p_value(t2, dof, model.error_moment4, alpha)
    p_pose = float(f_dist.sf(q / 6.0, 6, pose_dof))
    f = 0.5 * (model.K[0, 0] + model.K[1, 1])
    per_view = _per_view(st, f)
    e = st.r.reshape(-1, 2)
    depth = np.concatenate([dep for _, _, dep in st.views])
    passed = p_all > alpha / 2 and p_pose > alpha / 2 and outlier_fraction <= MAX_OUTLIER_FRACTION
    return {
        "passed": bool(passed),
        "verdict": "pass" if passed else "fail",
        "false_alarm_rate": alpha,
        "views": len(st.views),
        "points": st.count,
        "cameras": st.cameras,
        "rms_px": float(np.sqrt(np.mean(np.sum(e**2, axis=1)))),
        "max_px": float(np.linalg.norm(e, axis=1).max()),
        "rms_mm": float(1e3 * np.sqrt(np.mean(np.sum(e**2, axis=1) * (depth / f) ** 2))),
        "predicted_sigma_px": float(np.sqrt(np.mean(np.diag(S)))),
        "tracking_sigma_px": model.sigma_px,
        "outliers": round(outlier_fraction * len(z)),
        "outlier_fraction": outlier_fraction,
        "view_excess": {"calibration": model.view_excess, "check": model.view_excess + delta},
        "tests": {
            "residual": {
                "chi2": t2,
                "dof": dof,
                "p_value": p_all,
                "threshold": residual_threshold,
                "error_moment4": model.error_moment4,
            },
            "pose": {
                "chi2": q,
                "dof": 6,
                "p_value": p_pose,
                "threshold": 6.0 * float(f_dist.isf(alpha / 2, 6, pose_dof)),
                "denominator_dof": pose_dof,
            },
        },
        "camera_pose_error": _pose_report(d, cov_d),
        "per_view": per_view,
    }


def shifted(model: CalibratedModel, step: np.ndarray) -> CalibratedModel:
    """``model`` moved by ``step`` in its own parameters (:attr:`CalibratedModel.names`:
    intrinsics, the hand-eye perturbation, the points, the fixed distortion terms); the
    covariance is kept."""
    ni, nc = len(model.intrinsic_terms), model.n_camera
    K, dist = model.K.copy(), model.dist.copy()
    where = {"fx": (0, 0), "fy": (1, 1), "cx": (0, 2), "cy": (1, 2), "skew": (0, 1)}
    for term, value in zip(model.intrinsic_terms, step[:ni], strict=True):
        if term in where:
            K[where[term]] += value
        else:
            dist[DIST_TERMS.index(term)] += value
    nn = len(model.nuisance_terms)
    fixed = step[nc + 3 * len(model.points) : nc + 3 * len(model.points) + nn]
    for term, value in zip(model.nuisance_terms, fixed, strict=True):
        dist[DIST_TERMS.index(term)] += value
    R = Rotation.from_rotvec(step[ni : ni + 3]).as_matrix() @ model.R_camera_tcp
    return dataclasses.replace(
        model, K=K, dist=dist, R_camera_tcp=R, t_camera_tcp=model.t_camera_tcp + step[ni + 3 : nc],
        points=model.points + step[nc : nc + 3 * len(model.points)].reshape(-1, 3),
    )  # fmt: skip


def perturbed_result(result: dict[str, Any], w: np.ndarray, dt: np.ndarray) -> dict[str, Any]:
    """``result`` with its camera pose perturbed (``R = exp([w]x) R0``, ``t = t0 + dt``,
    camera frame: the hand-eye, or ``T_camera_base`` for a fixed camera, ``base_camera``
    its inverse), everything else as it was: a calibration whose camera pose is wrong."""
    out = dict(result)
    fixed = result.get("mount") == FIXED
    frames = "camera_base" if fixed else "camera_tcp"
    he = dict(result["camera_base"] if fixed else result["hand_eye"])
    R = Rotation.from_rotvec(w).as_matrix() @ np.asarray(he[f"R_{frames}"], float)
    he[f"R_{frames}"] = R.tolist()
    he[f"t_{frames}"] = (np.asarray(he[f"t_{frames}"], float) + dt).tolist()
    he["rotvec"] = Rotation.from_matrix(R).as_rotvec().tolist()
    if not fixed:
        out["hand_eye"] = he
        return out
    as_hand_eye = {"R_camera_tcp": he["R_camera_base"], "t_camera_tcp": he["t_camera_base"]}
    _, out["base_camera"] = camera_sections(as_hand_eye)
    out["base_camera"]["uncertainty"] = result["base_camera"].get("uncertainty")
    out["camera_base"] = he
    return out

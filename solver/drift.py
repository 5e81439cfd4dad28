"""Has the camera moved since its calibration? The change of every camera parameter.

On the linear model of a stored calibration's predictions
(:class:`solver.verification.CalibratedModel`: the prediction, its Jacobians and the
calibration's joint covariance ``Sigma`` rebuilt from the observations it fitted), a
short re-check run's views give the residuals

    r = J_c delta - J e + n

``delta`` the change of the camera parameters (intrinsics, hand-eye) since the
calibration, ``e`` the stored calibration's error (covariance ``Sigma``, the scene
points held at the stored ones), ``n`` the new views' noise. The best linear unbiased
estimate of the change is the generalised least-squares fit
``d = (J_c^T V^-1 J_c)^-1 J_c^T V^-1 r`` with ``V = J Sigma J^T + N`` (the
verification's ``S``), and ``(J_c^T V^-1 J_c)^-1`` its covariance: the stored
calibration's own uncertainty is part of the 1-sigma of the change, which is never
smaller than the stored 1-sigma. Significance per block (intrinsics, hand-eye rotation,
hand-eye translation) as ``chi2`` at :data:`~solver.verification.FALSE_ALARM_RATE`
split over the blocks (Bonferroni: the check as a whole at most that rate).

**A stereo rig**: the right camera's estimated intrinsics and ``T_right_left`` (its
perturbation ``exp([w]x) R``, ``t + dt`` in the right camera's frame, as the model's)
are in ``J_c`` too when the re-check saw the right camera: their change is reported
with its 1-sigma like the left camera's, in three more blocks (right intrinsics,
``T_right_left`` rotation and translation) over which the false-alarm rate is split as
well; ``right_left_change`` gives ``T_right_left``'s change in degrees and mm (its
translation's covariance too).

**A camera fixed in the cell** (``mount: "fixed"``): the model's camera pose is
``T_camera_base``; the change is reported as that of ``T_base_camera`` (its rotation in
the base frame, the camera's position in the cell: ``w' = -R^T w``,
``dt' = -R^T ([t]x w + dt)``, :func:`_pose_jacobian`).

**The new views' own pose errors.** ``N`` is the tracking noise and the robot's
repeatability at the new poses as the stored calibration modelled it (often none: its
poses were found exact), with the calibration's measured error shared within a view,
``(kappa_cal - 1) sigma^2 P_v`` (:func:`solver.verification._view_noise`). A re-check
view can still be off as a whole by more than that, as if the TCP pose were (on the
simulated eye-to-hand cell each new view's 6-dof pose-like residual had ``chi2`` 48-110
on 6 dof on the right calibrations that the check flagged): an error the fit of the
change half absorbs, so the change looks significant. It is carried as a variance
component, ``N_v + kappa^2 sigma^2 P_v F_v^-1 P_v^T`` per view (``P_v`` the view's
derivative by a correction of its TCP pose, ``F_v = P_v^T P_v``), ``kappa^2`` by moments
from the fit's residuals, whitened by the full ``N_v``, beyond what ``V`` already holds
(:func:`_view_pose_excess`: the calibration's shared error is counted once), where their
pose-like part is significant (:data:`VIEW_POSE_TEST_LEVEL`), refitted until it
settles; reported as ``view_pose_excess``. A camera moved is one pose change common to
all views: the fit takes it, it is not counted as pose error.

Tracking mismatches are set aside one at a time (:func:`_robust_gls`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.stats import chi2
from scipy.stats import f as f_dist

from solver.camera_model import DIST_TERMS
from solver.eye_to_hand import FIXED
from solver.verification import (
    FALSE_ALARM_RATE,
    HAND_EYE_TERMS,
    MAX_OUTLIER_FRACTION,
    OUTLIER_Z,
    CalibratedModel,
    _gls,
    _pose_report,
    _satterthwaite_dof,
    _skew,
    _stack,
    _Stacked,
)

DRIFT_BLOCKS = ("intrinsics", "hand_eye_rotation", "hand_eye_translation")
"""The left camera's blocks, each tested on its own (a mono calibration with no
intrinsics estimated has the two pose blocks only)."""

RIGHT_DRIFT_BLOCKS = ("right_intrinsics", "right_left_rotation", "right_left_translation")
"""A stereo rig's right camera's blocks: its intrinsics and ``T_right_left``."""

DRIFT_POSE_NAMES = {"hand": "hand_eye", FIXED: "base_camera"}
"""The camera pose's parameters a drift check reports, by mount: the hand-eye's
perturbation on the arm, the change of the camera's pose in the base frame
(``T_base_camera``: its rotation in the base frame, its position) fixed in the cell."""


VIEW_POSE_ROUNDS = 5
"""Rounds of the new views' pose-error estimate and the refit it changes (it settles in
2-3 on the simulated eye-to-hand cell)."""

VIEW_POSE_TEST_LEVEL = 0.2
"""The new views' pose errors are estimated only where their residuals' pose-like part is
significant at 20 % against the noise held (:func:`_view_pose_excess`): views that fit as
the model says keep the model's noise and its answers. Not 5 %: a pre-test that passes
pose errors too small to be found but large enough to move the change made false alarms
(synthetic hand cell, 4 new views with 0.02 mm / 0.002 deg pose errors, the truth drawn
from the stored covariance: 5 of 60 still runs called drift at 5 %, 2 of 60 at 20 % and
at 50 % and with no pre-test; without pose errors 1 of 60 at every level)."""


def _robust_gls(
    A: np.ndarray, V: np.ndarray, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`solver.verification._gls` with tracking mismatches set aside one at a time
    (Baarda's data snooping): while the point worst fitted is beyond
    :data:`~solver.verification.OUTLIER_Z` of its predicted 1-sigma after the fit, it goes
    (both coordinates) and the fit is redone, for at most
    :data:`~solver.verification.MAX_OUTLIER_FRACTION` of the points; ``d``, ``cov(d)`` and
    the coordinates kept. A real drift moves every point and the fit follows it: only
    mismatches stay off (one, hundreds of sigma off, made a 1 mm shift of the simulated
    mount read as 20-sigma rotations)."""
    sigma = np.sqrt(np.diag(V))
    keep = np.ones(len(r), bool)
    for _ in range(int(MAX_OUTLIER_FRACTION * len(r) / 2)):
        d, cov = _gls(A[keep], V[np.ix_(keep, keep)], r[keep])
        off = (np.abs(r - A @ d) / sigma).reshape(-1, 2).max(axis=1)
        off[~keep[::2]] = 0.0
        worst = int(np.argmax(off))
        if off[worst] <= OUTLIER_Z:
            return d, cov, keep
        keep[2 * worst : 2 * worst + 2] = False
    d, cov = _gls(A[keep], V[np.ix_(keep, keep)], r[keep])
    return d, cov, keep


def _estimated_columns(model: CalibratedModel, right: bool) -> np.ndarray:
    """The model's columns a drift check estimates: the left camera's (intrinsics, pose),
    then, with ``right``, the right camera's (its intrinsics, ``T_right_left``: the last
    ones of :attr:`CalibratedModel.names`)."""
    columns = np.arange(model.n_camera)
    if right and model.right is not None:
        width = len(model.names)
        columns = np.concatenate([columns, np.arange(width - model.right.n_parameters, width)])
    return columns


def _blocks(model: CalibratedModel, right: bool) -> dict[str, np.ndarray]:
    """Each block's indices among the estimated parameters (:func:`_estimated_columns`)."""
    ni = len(model.intrinsic_terms)
    blocks = {
        "hand_eye_rotation": np.arange(ni, ni + 3),
        "hand_eye_translation": np.arange(ni + 3, ni + 6),
    }
    if ni:
        blocks = {"intrinsics": np.arange(ni), **blocks}
    if right and model.right is not None:
        start, nr = model.n_camera, len(model.right.intrinsic_terms)
        if nr:
            blocks["right_intrinsics"] = np.arange(start, start + nr)
        blocks["right_left_rotation"] = np.arange(start + nr, start + nr + 3)
        blocks["right_left_translation"] = np.arange(start + nr + 3, start + nr + 6)
    return blocks


def _block_tests(
    d: np.ndarray,
    cov: np.ndarray,
    blocks: dict[str, np.ndarray],
    alpha: float,
    known: tuple[np.ndarray, float] | None = None,
) -> dict[str, dict[str, Any]]:
    """``d^T cov^-1 d`` per block against ``chi2`` at ``alpha`` split over the blocks.
    ``known``: where part of ``cov`` comes from the new views' pose errors estimated on
    them, the covariance without it and the estimate's degrees of freedom ``nu``: the
    block's ``q / k ~ F(k, nu / f^2)``, ``f = 1 - tr(cov^-1 cov_known) / k`` the estimated
    share (Welch-Satterthwaite, :func:`solver.verification._satterthwaite_dof`)."""
    level = alpha / len(blocks)
    tests = {}
    for name, idx in blocks.items():
        k, block = len(idx), cov[np.ix_(idx, idx)]
        q = float(d[idx] @ np.linalg.solve(block, d[idx]))
        test = {"chi2": q, "dof": k}
        nu = (
            None
            if known is None
            else _satterthwaite_dof(block, known[0][np.ix_(idx, idx)], known[1])
        )
        if nu is not None:
            p = float(f_dist.sf(q / k, k, nu))
            test.update(threshold=k * float(f_dist.isf(level, k, nu)), denominator_dof=nu)
        else:
            p = float(chi2.sf(q, k))
            test["threshold"] = float(chi2.isf(level, k))
        tests[name] = {**test, "p_value": p, "significant": bool(p < level)}
    return tests


def drift_estimate(
    model: CalibratedModel, views: list, alpha: float = FALSE_ALARM_RATE
) -> dict[str, Any]:
    """The change of every estimated camera parameter since ``model``'s calibration,
    from ``views`` (re-check views, the scene points held), its 1-sigma (the stored
    calibration's uncertainty included), significance and a verdict (module docstring);
    a stereo rig's right camera too when the views hold its points."""
    st = _stack(model, views)
    right = model.right is not None and "right" in st.cameras
    V = st.J @ model.covariance @ st.J.T + st.noise
    A = st.J[:, _estimated_columns(model, right)]
    d, cov, keep = _robust_gls(A, V, st.r)
    V0, kappa2, nu = V, 0.0, 0.0
    for round_ in range(VIEW_POSE_ROUNDS):  # the new views' own pose errors (module docstring)
        estimate, p_value, nu = _view_pose_excess(model, st, A, V, V0, keep)
        if round_ == 0 and p_value > VIEW_POSE_TEST_LEVEL:
            break  # no evidence of pose errors beyond the noise held: the model's answers
        settled = abs(estimate - kappa2) <= 1e-3 * kappa2
        kappa2 = estimate
        V = V0 + kappa2 * model.sigma_px**2 * st.rigid  # P_v (kappa^2 sigma^2 F_v^-1) P_v^T
        d, cov, keep = _robust_gls(A, V, st.r)
        if settled:
            break
    nc = model.n_camera
    position = _mount_position_change(model, d[nc - 6 : nc], cov[nc - 6 : nc, nc - 6 : nc])
    right_left = _pose_report(d[-6:], cov[-6:, -6:]) if right else None
    known = None
    if kappa2 > 0.0:  # the 1-sigma without the estimated pose errors, for the F reference
        known = (
            _reported(model, d, _gls(A[keep], V0[np.ix_(keep, keep)], st.r[keep])[1], right)[1],
            nu,
        )
    d, cov, names = _reported(model, d, cov, right)
    sd = np.sqrt(np.diag(cov))
    values = _camera_values(model, right)
    parameters = [
        {
            "name": n,
            "stored": float(values[i]),
            "recheck": float(values[i] + d[i]),
            "change": float(d[i]),
            "sigma": float(sd[i]),
            "z": float(d[i] / sd[i]),
        }
        for i, n in enumerate(names)
    ]
    tests = _block_tests(d, cov, _blocks(model, right), alpha, known)
    drift = any(t["significant"] for t in tests.values())
    report = {
        "verdict": "drift" if drift else "no_drift",
        "false_alarm_rate": alpha,
        "views": len(st.views),
        "points": st.count,
        "cameras": st.cameras,
        "parameters": parameters,
        "tests": tests,
        "mount_position_change_mm": position,
        "outliers": int((~keep).sum() // 2),
        "view_pose_excess": kappa2,
    }
    if right_left is not None:
        C = 1e6 * cov[-3:, -3:]  # T_right_left's translation, mm^2 (not in the fixed rotation)
        report["right_left_change"] = {
            **right_left, "covariance_translation_mm2": C.tolist(), "frame": "right camera"
        }  # fmt: skip
    return report


def _view_pose_excess(
    model: CalibratedModel,
    st: _Stacked,
    A: np.ndarray,
    V: np.ndarray,
    V0: np.ndarray,
    keep: np.ndarray,
) -> tuple[float, float, float]:
    """``kappa^2``, the new views' pose errors beyond the noise ``V0`` already holds, the
    p-value of their pose-like residuals against ``V0`` (meaningful where ``V`` is
    ``V0``: the test of the first round) and the degrees of freedom of the pose-like
    variance they measure at ``V`` (``h`` below with ``V`` for ``V0``).

    Each view's pose-like part is whitened by the view's full noise ``N_v`` (tracking,
    the robot's repeatability, the calibration's error shared within a view,
    ``(kappa_cal - 1) sigma^2 P_v``): ``q = sum_v |U_v^T e_v|^2`` with ``U_v = N_v^-1 P_v
    L_v^-T``, ``L_v L_v^T = P_v^T N_v^-1 P_v`` (the GLS statistic of the view's best 6-dof
    pose correction, ``chi2(6)`` for a view alone), ``e = M r`` the residuals of the fit
    of the change (``M = I - A (A^T V^-1 A)^-1 A^T V^-1``, which absorbs the camera pose's
    common part). With ``U`` the views' ``U_v`` by block, ``Z = M^T U``, the moments give
    ``E[q] = tr(Z^T V0 Z) + kappa^2 sigma^2 tr(Z^T R Z)`` (``R`` the views' rigid-motion
    projections, by block, the component's shape), so ``kappa^2 = max(0, (q - tr(Z^T V0
    Z)) / (sigma^2 tr(Z^T R Z)))``: 0 on average where the data hold exactly the noise
    the model carries (the calibration's ``kappa`` counted once), like
    :func:`solver.verification._check_excess`. The test: ``q`` against the scaled
    ``g chi2(h)`` of its mean ``tr G`` and variance ``2 |G|_F^2``, ``G = Z^T V0 Z``
    (Satterthwaite; ``chi2(6 n - 6)`` where the noise is white and the stored
    calibration exact)."""
    rows = np.flatnonzero(keep)
    position = np.full(len(keep), -1)
    position[rows] = np.arange(len(rows))
    U = np.zeros((len(rows), 6 * len(st.views)))
    for v, ((_, sl, _), P) in enumerate(zip(st.views, st.d_pose, strict=True)):
        kept = keep[sl]
        if kept.sum() <= 6:
            continue
        at = position[np.arange(sl.start, sl.stop)[kept]]
        N_inv_P = np.linalg.solve(st.noise[sl, sl][np.ix_(kept, kept)], P[kept])
        L = np.linalg.cholesky(P[kept].T @ N_inv_P)
        U[at, 6 * v : 6 * v + 6] = np.linalg.solve(L, N_inv_P.T).T
    Ak, rk = A[rows], st.r[rows]
    Vk, V0k, Rk = (X[np.ix_(rows, rows)] for X in (V, V0, st.rigid))
    V_inv_A = np.linalg.solve(Vk, Ak)
    B = np.linalg.solve(Ak.T @ V_inv_A, V_inv_A.T)  # (A^T V^-1 A)^-1 A^T V^-1
    Z = U - B.T @ (Ak.T @ U)  # M^T U
    q = float(np.sum((Z.T @ rk) ** 2))  # |U^T M r|^2
    G = Z.T @ V0k @ Z
    expected = float(np.trace(G))
    if expected <= 0.0:
        return 0.0, 1.0, 0.0
    per_unit = model.sigma_px**2 * float(np.sum(Z * (Rk @ Z)))
    g = float(np.sum(G * G)) / expected
    p_value = float(chi2.sf(q / g, expected / g))
    G = Z.T @ Vk @ Z
    nu = float(np.trace(G)) ** 2 / float(np.sum(G * G))
    return max(0.0, (q - expected) / per_unit), p_value, nu


def _pose_jacobian(model: CalibratedModel) -> np.ndarray:
    """``d(w', dt') / d(w, dt)``: the perturbation of ``T^-1`` from ``T``'s (module
    docstring; rows 3-5 are the change of the camera centre ``-R^T t``)."""
    R0, t0 = model.R_camera_tcp, model.t_camera_tcp
    J = np.zeros((6, 6))
    J[:3, :3] = -R0.T
    J[3:] = -R0.T @ np.hstack([_skew(t0[None, :])[0], np.eye(3)])
    return J


def _reported(
    model: CalibratedModel, d: np.ndarray, cov: np.ndarray, right: bool
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The change ``d`` and its covariance in the parameters a drift check reports
    (:data:`DRIFT_POSE_NAMES`; the right camera's as the model's), and their names."""
    ni = len(model.intrinsic_terms)
    names = [
        *model.intrinsic_terms,
        *(f"{DRIFT_POSE_NAMES[model.mount]}.{t}" for t in HAND_EYE_TERMS),
    ]
    if right and model.right is not None:
        names += [f"right.{t}" for t in model.right.intrinsic_terms]
        names += [f"right_left.{t}" for t in HAND_EYE_TERMS]
    if model.mount != FIXED:
        return d, cov, names
    A = np.eye(len(d))
    A[ni : ni + 6, ni : ni + 6] = _pose_jacobian(model)
    return A @ d, A @ cov @ A.T, names


def _intrinsic_values(K: np.ndarray, dist: np.ndarray, terms: list[str]) -> list[float]:
    table = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "skew": K[0, 1]}
    table.update(dict(zip(DIST_TERMS, dist, strict=False)))
    return [float(table[t]) for t in terms]


def _camera_values(model: CalibratedModel, right: bool) -> np.ndarray:
    """The stored values of the estimated parameters (a pose perturbation is 0)."""
    values = _intrinsic_values(model.K, model.dist, model.intrinsic_terms) + [0.0] * 6
    if right and model.right is not None:
        rig = model.right
        values += _intrinsic_values(rig.K, rig.dist, rig.intrinsic_terms) + [0.0] * 6
    return np.array(values)


def _mount_position_change(
    model: CalibratedModel, d: np.ndarray, cov: np.ndarray
) -> dict[str, Any]:
    """The camera's position on the tool (``-R^T t``, TCP frame; fixed in the cell: in
    the base frame) change, mm, with 1-sigma and covariance: ``dc = -R0^T ([t0]x w + dt)``
    (the axes are correlated: the depth along the optical axis is the least certain)."""
    M = _pose_jacobian(model)[3:]
    c, C = M @ d, M @ cov @ M.T
    return {
        "xyz": (1e3 * c).tolist(),
        "sigma_xyz": (1e3 * np.sqrt(np.diag(C))).tolist(),
        "covariance_mm2": (1e6 * C).tolist(),
        "frame": "base" if model.mount == FIXED else "tcp",
    }

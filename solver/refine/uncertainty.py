"""The refinement's uncertainty: the covariance ``sigma^2 (J^T J)^-1`` at the solution.

``sigma^2`` is the residual variance; the scene points are eliminated by a
Schur complement (their 3x3 blocks inverted one by one) so that the Jacobian
is never densified. The robot motions leave no gauge freedom: the Fisher
information is full rank (docs/seed_notes.md, "Refinement").

Errors correlated along a track (a tracked point that slides over the surface
from view to view, the same in every view) are not independent pixel noise:
``sigma^2 (J^T J)^-1`` then under-states the spread. :func:`track_clustered_covariance`
is the cluster-robust ("sandwich") covariance with the tracks as clusters
(Liang & Zeger 1986; Cameron & Miller 2015, "A practitioner's guide to
cluster-robust inference", eq. 11 and its ``G/(G-1)`` correction): any
correlation within a track is taken from the residuals themselves, and with
independent noise it agrees with ``sigma^2 (J^T J)^-1`` on average.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.refine.jacobian import Objective
from solver.refine.optimiser import BAOutcome
from solver.refine.schur import normal_equations, reduced_system


@dataclass
class Uncertainty:
    """Covariance of the non-point parameters, and 1-sigma of the scene points."""

    names: list[str]  # of the non-point parameters
    covariance: np.ndarray  # (g, g)
    sigma_px: float  # residual standard deviation per coordinate
    dof: int
    condition: float  # of the column-normalised reduced information
    weakest_direction: dict[str, float]  # largest components, normalised parameters
    point_sigma_m: np.ndarray | None  # (k,) RMS 1-sigma position of each point
    unavailable: str | None = None  # why there is no covariance (then all NaN)
    track_inflation: float | None = None  # clustered / independent, RMS over the 1-sigmas

    def std(self, name: str) -> float:
        """1-sigma of one parameter; NaN (``null`` in JSON) when unavailable."""
        i = self.names.index(name)
        v = float(self.covariance[i, i])
        return float(np.sqrt(max(v, 0.0))) if np.isfinite(v) else float("nan")

    def block(self, names: list[str]) -> np.ndarray:
        idx = [self.names.index(n) for n in names]
        return self.covariance[np.ix_(idx, idx)]


def information_of(objective: Objective, x: np.ndarray):
    """``J^T J`` of ``objective`` at ``x`` with the scene points eliminated (Schur
    complement, :mod:`solver.refine.schur`, from the dense per-observation blocks).

    Returns the reduced information ``S`` of the non-point parameters, and what
    is needed for the points' marginals: ``H_gp`` (dense, g x 3k), the
    inverted 3x3 point blocks ``(k, 3, 3)`` and the mask of undetermined
    points ``(k,)`` (the last three ``None`` without points). Never raises on
    a degenerate point block (:func:`solver.refine.schur.invert_point_blocks`); ``S`` may then
    be ill-conditioned or, from a diverged fit, not finite.
    """
    r, groups = objective.blocks(x)
    ne = normal_equations(objective, r, groups)
    S, _, C_inv, undetermined = reduced_system(ne)
    H_gp = None if ne.H_pc_rows is None else ne.H_pc_rows.T
    return S, H_gp, C_inv, undetermined


def information_problem(S: np.ndarray) -> str | None:
    """Why the reduced information ``S`` gives no covariance, or ``None``:
    entries that are not finite (a diverged fit: points at hundreds of metres,
    whose Schur complement overflows), or a diagonal entry that is not positive
    (a parameter with no information, or all of it cancelled by round-off)."""
    if not np.all(np.isfinite(S)):
        return "information matrix not finite"
    if np.any(np.diag(S) <= 0):
        return "information matrix has a non-positive diagonal entry"
    return None


def _weakest_direction(S: np.ndarray, names: list[str]) -> tuple[float, dict[str, float]]:
    """Condition of the column-normalised ``S`` and its weakest eigenvector's
    largest components (which parameters the data cannot tell apart).

    An information matrix that :func:`information_problem` rejects, or whose
    eigen-decomposition fails (LAPACK's "did not converge" on a matrix of
    ~1e300 dynamic range), has an infinite condition; its weakest direction is
    then the parameters without positive information (empty if none is known).
    """
    problem = information_problem(S)
    if problem is not None:
        d = np.diag(S)
        bad = np.flatnonzero(~(np.isfinite(d) & (d > 0)))[:4]
        return float("inf"), {names[i]: 1.0 for i in bad}
    d = np.sqrt(np.diag(S))
    with np.errstate(all="ignore"):
        Sn = S / np.outer(d, d)
    if not np.all(np.isfinite(Sn)):
        return float("inf"), {}
    try:
        evals, evecs = np.linalg.eigh(Sn)
    except np.linalg.LinAlgError:
        return float("inf"), {}
    cond = float(evals[-1] / evals[0]) if evals[0] > 0 else float("inf")
    v = evecs[:, 0]
    order = np.argsort(-np.abs(v))[:4]
    return cond, {names[i]: float(v[i]) for i in order if abs(v[i]) > 0.1}


def track_clustered_covariance(
    objective: Objective, x: np.ndarray, S_inv: np.ndarray, dof: int
) -> np.ndarray:
    """The cluster-robust covariance ``S^-1 (sum_i u_i u_i^T) S^-1`` of the non-point
    parameters (module text): ``u_i`` is track ``i``'s share of the gradient
    ``J_c^T r`` (its observations in either camera; with the points at their optimum
    this is also its share of the points-eliminated score), each view's robot-pose
    prior rows a cluster of their own. Scaled by ``rows / dof`` (what the points and
    the parameters absorb of the residuals, as ``sigma^2`` is) and ``G / (G - 1)``."""
    layout = objective.layout
    point_mask = layout.is_point_column()
    to_c = np.full(layout.size, -1)
    to_c[np.flatnonzero(~point_mask)] = np.arange(int((~point_mask).sum()))
    r, groups = objective.blocks(x)
    nc = len(S_inv)
    # the tracks (or a known target's points) seen, by index
    k = 1 + max((int(g.observed.point.max()) for g in groups if len(g.observed)), default=0)
    U = np.zeros((k, nc))
    offset = 0
    for group in groups:
        m = len(group.observed)
        r_g = r[offset : offset + 2 * m].reshape(m, 2)
        offset += 2 * m
        if not m:
            continue
        share = np.einsum("cal,la->cl", group.by_column, r_g)  # (width, m)
        point = group.observed.point
        i = 0
        for run in group.runs:  # each column's unknown per row
            for q in range(run.width):
                if run.index is None:  # shared by every row: a sum per track
                    if to_c[run.start + q] >= 0:
                        U[:, to_c[run.start + q]] += np.bincount(point, share[i], minlength=k)
                else:
                    c = to_c[run.start + q + run.stride * run.index]
                    if c[0] >= 0 and np.all(c == c[0]):  # the same for every row
                        U[:, c[0]] += np.bincount(point, share[i], minlength=k)
                    elif np.all(c >= 0):  # a view's correction
                        np.add.at(U, (point, c), share[i])
                i += 1
    clusters = [U]
    if objective.model.pose_sigma is not None:
        corr = to_c[np.arange(layout.size)[layout.blocks["corr"]]]
        prior = np.zeros((len(corr) // 6, nc))
        g = objective.prior_weights() * r[offset:]
        prior[np.repeat(np.arange(len(corr) // 6), 6), corr] = g
        clusters.append(prior)
    U = np.concatenate(clusters)
    U = U[np.any(U != 0, axis=1)]
    n_clusters = len(U)
    meat = U.T @ U * (len(r) / max(dof, 1)) * n_clusters / max(n_clusters - 1, 1)
    return S_inv @ meat @ S_inv


def estimate_uncertainty(
    outcome: BAOutcome, sigma_px: float | None = None, clustered: bool = False
) -> Uncertainty:
    """Covariance ``sigma^2 (J^T J)^-1`` at the solution.

    ``sigma^2`` is the residual variance (RSS over the degrees of freedom)
    unless ``sigma_px`` is given (the Cramer-Rao bound at a known noise).
    ``clustered`` (a posteriori only): the covariance is the larger, parameter by
    parameter, of that and the track-clustered one (:func:`track_clustered_covariance`,
    the correlations scaled to match), and ``track_inflation`` says by how much.
    Never raises: an information matrix that is not finite or not positive on
    its diagonal (:func:`information_problem`), or singular, gives a NaN
    covariance (``null`` sigmas in the result) with ``unavailable`` saying
    why, and an infinite condition; undetermined points get an infinite sigma.
    """
    obj = outcome.objective
    r = obj.residuals(outcome.x)
    mask = obj.layout.is_point_column()
    S, H_gp, C_inv, undetermined = information_of(obj, outcome.x)
    names = [n for n, m in zip(obj.layout.names, mask, strict=True) if not m]
    dof = max(len(r) - obj.layout.size, 1)
    sigma = float(np.sqrt(r @ r / dof)) if sigma_px is None else float(sigma_px)
    cond, weakest = _weakest_direction(S, names)
    unavailable = information_problem(S)
    S_inv = np.full_like(S, np.nan)
    if unavailable is None:
        try:
            S_inv = np.linalg.inv(S)
        except np.linalg.LinAlgError:
            unavailable = "information matrix singular"
    if unavailable is None and not np.all(np.diag(S_inv) > 0):
        # round-off on a nearly singular S (condition ~1e17) gives an inverse with
        # negative variances: no covariance to stand behind
        unavailable = "information matrix not positive definite"
        S_inv = np.full_like(S, np.nan)
    cov = sigma**2 * S_inv
    inflation = None
    if clustered and sigma_px is None and unavailable is None:
        robust = track_clustered_covariance(obj, outcome.x, S_inv, dof)
        d = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
        ratio = np.maximum(np.sqrt(np.clip(np.diag(robust), 0, None)) / d, 1.0)
        inflation = float(np.sqrt(np.mean(ratio**2)))
        cov = cov * np.outer(ratio, ratio)
    point_sigma = None
    if H_gp is not None and C_inv is not None and undetermined is not None:
        k, g = len(C_inv), len(names)
        with np.errstate(all="ignore"):
            B = np.matmul(C_inv, H_gp.T.reshape(k, 3, g))  # C^-1 H_pg, (k, 3, g)
            BS = (B.reshape(3 * k, g) @ S_inv).reshape(k, 3, g)  # one BLAS product
            extra = np.matmul(BS, B.transpose(0, 2, 1))  # C^-1 H_pg S^-1 H_gp C^-1
            point_cov = sigma**2 * (C_inv + extra)
            point_sigma = np.sqrt(np.clip(np.trace(point_cov, axis1=1, axis2=2), 0, None))
        point_sigma[undetermined] = np.inf
    return Uncertainty(names, cov, sigma, dof, cond, weakest, point_sigma, unavailable, inflation)

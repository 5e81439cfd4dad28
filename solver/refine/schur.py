"""The refinement's normal equations with the scene points eliminated (Schur complement).

The way bundle-adjustment engines solve them (Triggs et al., "Bundle
adjustment -- a modern synthesis", 2000, section 6.1; Ceres' and COLMAP's
Schur solvers). The unknowns split into the reduced set ``c`` (intrinsics,
distortion, hand-eye, right camera, target pose, robot-pose corrections) and
the scene points ``p``; the damped normal equations

    [H_cc + lambda D_c   H_cp             ] [dc]   [-g_c]
    [H_pc                H_pp + lambda D_p] [dp] = [-g_p]

(``H = J^T W J``, ``g = J^T W r``, ``D = diag(H)``: Marquardt's scaling) have a
block-diagonal ``H_pp``, one 3x3 block per point, so the points are eliminated:

    S = H_cc - H_cp H_pp^-1 H_pc,      S dc = -(g_c - H_cp H_pp^-1 g_p),
    dp = -H_pp^-1 (g_p + H_pc dc).

``S`` is small (15-30 camera and hand-eye unknowns, plus 6 per view with the
robot-pose model) and is solved densely. ``H`` and ``g`` are accumulated
from the dense Jacobian columns (:class:`solver.refine.jacobian.JacobianBlock`,
column-major, each column's rows contiguous): the unknowns every row shares by
one product of whole columns, a view's corrections by one small product per
view, the points' parts (``H_pp``, ``g_p`` and ``H_pc`` over the shared
unknowns) by one sparse product per camera, and each observation's block of
its point by its view's corrections written as one contiguous row of
``NormalEquations.H_point`` (``H_pc`` stored ``(k, nc, 3)``).
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from solver.refine import thresholds as rth
from solver.refine.jacobian import JacobianBlock, Objective


@dataclass
class NormalEquations:
    """``J^T W J`` and ``J^T W r`` split into the reduced unknowns ``c`` and the points."""

    H_cc: np.ndarray  # (nc, nc)
    g_c: np.ndarray  # (nc,)
    H_point: np.ndarray | None  # (k, nc, 3): H_pc[j, a, c] at [j, c, a]; None without points
    H_pp: np.ndarray | None  # (k, 3, 3) the points' information blocks
    g_p: np.ndarray | None  # (k, 3)
    c_index: np.ndarray  # parameter-vector index of each reduced unknown
    p_index: np.ndarray  # parameter-vector index of each point coordinate (3j + a order)

    @property
    def H_pc(self) -> np.ndarray | None:
        """``H_pc`` as ``(k, 3, nc)``, point-major (a view of :attr:`H_point`, which keeps
        each observation's block of a view's corrections contiguous)."""
        return None if self.H_point is None else self.H_point.transpose(0, 2, 1)

    @functools.cached_property
    def H_pc_rows(self) -> np.ndarray | None:
        """``H_pc`` as a row-major ``(3k, nc)`` matrix (a copy, made once: the damped
        steps of one evaluation share it)."""
        return None if self.H_point is None else self.H_pc.reshape(-1, self.H_point.shape[1])

    @property
    def H_cp(self) -> np.ndarray | None:
        """``H_cp`` as ``(nc, k, 3)`` (a view of :attr:`H_point`)."""
        return None if self.H_point is None else self.H_point.transpose(1, 0, 2)

    def gradient(self) -> np.ndarray:
        """``J^T W r`` in parameter-vector order."""
        g = np.empty(len(self.c_index) + len(self.p_index))
        g[self.c_index] = self.g_c
        if self.g_p is not None:
            g[self.p_index] = self.g_p.ravel()
        return g

    def diagonal(self) -> np.ndarray:
        """``diag(J^T W J)`` in parameter-vector order."""
        d = np.empty(len(self.c_index) + len(self.p_index))
        d[self.c_index] = np.diag(self.H_cc)
        if self.H_pp is not None:
            d[self.p_index] = np.einsum("kaa->ka", self.H_pp).ravel()
        return d


@dataclass(frozen=True)
class _GroupPlan:
    """Where one camera's Jacobian columns go, fixed for an objective: the positions
    (within a row's columns) of the unknowns every row shares, of those that
    depend on the view (robot-pose corrections) and of the point; the observations
    of each view (contiguous when they are in view order, else gathered once); the
    rows' point columns, transposed (``P^T``: a CSC structure, the CSR one of ``P``
    read by columns, whose values are refilled every evaluation, so that no
    evaluation transposes a sparse matrix); and where each observation's
    per-view-by-point products go in ``H_pc``."""

    shared: np.ndarray | slice  # positions (a slice where contiguous: no copy)
    per_view: np.ndarray | slice
    point: np.ndarray | slice
    shared_c: np.ndarray | slice  # reduced index of the shared unknowns
    view_rows: list[tuple[slice, np.ndarray | slice]]  # (observations in view order, reduced index)
    by_view: np.ndarray | None  # observation order by view (m,); None when already in it
    point_jacobian_t: list[tuple[slice, sp.csc_matrix]] | None  # per chunk of rows: P^T's columns
    cross: _CrossPlan | None  # the per-view-by-point blocks of H_pc; None without them


@dataclass(frozen=True)
class _CrossPlan:
    """Where each observation's block of ``H_pc`` by its view's corrections goes: the
    ``6 x 3`` at ``H_point[point, c0 + 6 view : c0 + 6 view + 6]`` (the corrections in
    view order), contiguous, so one row copy per observation (a scatter of single
    elements costs about twice as much)."""

    point: np.ndarray  # (m,)
    view: np.ndarray  # (m,)
    c0: int  # reduced index of view 0's first correction
    n_views: int


def _positions(idx: np.ndarray) -> np.ndarray | slice:
    """``idx`` as a slice where it is a contiguous ascending range (a view, no copy)."""
    idx = np.asarray(idx)
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


def _group_plan(
    group: JacobianBlock, point_mask: np.ndarray, to_c: np.ndarray, k: int, n_views: int
) -> _GroupPlan:
    runs, m = group.runs, len(group.observed)
    # per column of a row: whether it is a point's, and whether every row has the same
    # unknown there (a run without an index, or whose rows all index the same one)
    width = [run.width for run in runs]
    first = group.first_columns if m else np.zeros(sum(width), int)
    is_point = point_mask[first] if m else np.zeros(len(first), bool)
    same_run = [r.index is None or not m or bool(np.all(r.index == r.index[0])) for r in runs]
    same = np.repeat(np.array(same_run, dtype=bool), width)
    shared, per_view = same & ~is_point, ~same & ~is_point
    view = group.observed.view
    in_order = bool(np.all(view[1:] >= view[:-1]))
    order = np.arange(m) if in_order else np.argsort(view, kind="stable")
    sorted_view = view[order]
    starts = np.concatenate([[0], np.flatnonzero(np.diff(sorted_view)) + 1, [m]]).astype(int)
    view_rows = []
    varying = [r for r, same_r in zip(runs, same_run, strict=True) if not same_r]
    c0 = 0
    if per_view.any():
        # the per-view unknowns are the corrections, 6 per view in view order
        (corr,) = [r for r in varying if not point_mask[r.start]]
        assert corr.width == corr.stride == 6 and np.array_equal(corr.index, view)
        step = np.arange(corr.start, corr.start + 6)
        c0 = int(to_c[corr.start])
        assert np.array_equal(
            to_c[corr.stride * np.arange(n_views)[:, None] + step],
            c0 + 6 * np.arange(n_views)[:, None] + np.arange(6),
        )
        for a, b in itertools.pairwise(starts.tolist()):
            if b > a:
                v = int(sorted_view[a])
                view_rows.append((slice(a, b), slice(c0 + 6 * v, c0 + 6 * v + 6)))
    point_jacobian_t = cross = None
    if k:
        point = group.observed.point
        # the rows in the Jacobian's column order: every u row, then every v row
        columns = np.empty((2, m, 3), dtype=np.int32)
        columns[:] = 3 * point.astype(np.int32)[:, None] + np.arange(3, dtype=np.int32)
        columns = columns.ravel()
        indptr = np.arange(0, 6 * m + 1, 3, dtype=np.int32)
        point_jacobian_t = [
            (
                slice(a, b),
                sp.csc_matrix(
                    (np.zeros(3 * (b - a)), columns[3 * a : 3 * b], indptr[: b - a + 1]),
                    (3 * k, b - a),
                ),
            )
            for a, b in _chunks(2 * m, _POINT_CHUNK)
        ]
        if per_view.any():
            cross = _CrossPlan(point, view, c0, n_views)
    return _GroupPlan(
        _positions(np.flatnonzero(shared)),
        _positions(np.flatnonzero(per_view)),
        _positions(np.flatnonzero(is_point)),
        _positions(to_c[first[shared]]),
        view_rows,
        None if in_order else order,
        point_jacobian_t,
        cross,
    )


def _plans(objective: Objective, groups: list[JacobianBlock], to_c: np.ndarray) -> list[_GroupPlan]:
    """The plans of ``objective``'s cameras, made once and kept in its ``derived`` (they
    live and go with the objective)."""
    if "schur_plans" in objective.derived:
        return objective.derived["schur_plans"]
    point_mask = objective.layout.is_point_column()
    k = int(point_mask.sum()) // 3
    n = objective.data.n_views
    plans = [_group_plan(group, point_mask, to_c, k, n) for group in groups]
    objective.derived["schur_plans"] = plans
    return plans


_POINT_CHUNK = 8192
"""Rows per chunk of the point product ``P^T [A | P | r]``: its row-major operand is made
one chunk at a time (1.2 MB at 14 shared unknowns, in cache for the sparse product
that reads it) instead of whole (25-30 MB at 50 x 2000, whose fresh pages cost more
than the product)."""


def _chunks(n: int, size: int) -> list[tuple[int, int]]:
    return [(a, min(a + size, n)) for a in range(0, n, size)]


_TRANSPOSE_CHUNK = 2048
"""Rows per chunk of a blocked transpose copy (the chunk's source and destination stay
in cache: twice as fast as one strided copy at 2 x 10^5 rows)."""


def _transpose_into(src: np.ndarray, out: np.ndarray) -> None:
    """``out[...] = src.T`` for ``src`` ``(w, n)``, ``out`` ``(n, w)``, chunk by chunk."""
    for a in range(0, src.shape[1], _TRANSPOSE_CHUNK):
        out[a : a + _TRANSPOSE_CHUNK] = src[:, a : a + _TRANSPOSE_CHUNK].T


def normal_equations(
    objective: Objective,
    r: np.ndarray,
    groups: list[JacobianBlock],
    row_scale: np.ndarray | None = None,
) -> NormalEquations:
    """``H`` and ``g`` of residuals ``r`` and Jacobian ``groups`` (:meth:`Objective.blocks`),
    every residual row multiplied by ``row_scale`` (``sqrt(W)``) when given."""
    layout = objective.layout
    point_mask = layout.is_point_column()
    c_index, p_index = np.flatnonzero(~point_mask), np.flatnonzero(point_mask)
    to_c = np.full(layout.size, -1)
    to_c[c_index] = np.arange(len(c_index))
    nc, k = len(c_index), len(p_index) // 3
    ne = NormalEquations(
        np.zeros((nc, nc)),
        np.zeros(nc),
        np.zeros((k, nc, 3)) if k else None,
        np.zeros((k, 3, 3)) if k else None,
        np.zeros((k, 3)) if k else None,
        c_index,
        p_index,
    )
    offset, crossed = 0, False
    for group, plan in zip(groups, _plans(objective, groups, to_c), strict=True):
        m = len(group.observed)
        # (width, 2m), a view, and the residuals in its row order (u rows, then v rows)
        V = group.by_column.reshape(len(group.by_column), 2 * m)
        r_g = r[offset : offset + 2 * m].reshape(m, 2).T.ravel()
        if row_scale is not None:
            s = row_scale[offset : offset + 2 * m].reshape(m, 2).T.ravel()
            V, r_g = V * s, r_g * s
        offset += 2 * m
        if m:
            _accumulate(ne, plan, V, r_g, crossed)
            crossed |= plan.cross is not None
    if objective.model.pose_sigma is not None:
        # the prior's rows: residual w * correction, Jacobian diag(w)
        corr = to_c[np.arange(layout.size)[layout.blocks["corr"]]]
        w, r_prior = objective.prior_weights(), r[offset:]
        if row_scale is not None:
            w, r_prior = w * row_scale[offset:], r_prior * row_scale[offset:]
        ne.H_cc[corr, corr] += w**2
        ne.g_c[corr] += w * r_prior
    return ne


def _accumulate(
    ne: NormalEquations, plan: _GroupPlan, V: np.ndarray, r: np.ndarray, crossed: bool
) -> None:
    """Add one camera's Jacobian columns ``V`` ``(width, 2m)`` (column-major: each
    column's rows contiguous, u rows then v rows) and residuals ``r`` ``(2m,)`` in that
    order: every block by BLAS
    products of whole columns or one sparse product per point, no scatter per view.
    ``crossed``: an earlier camera wrote the per-view cross blocks (else they are zero)."""
    A = V[plan.shared]  # (n_s, 2m)
    s = plan.shared_c
    ne.H_cc[s, s] += A @ A.T
    ne.g_c[s] += A @ r
    B = V[plan.per_view]  # (w_v, 2m)
    if plan.view_rows:
        # per view: the rows' per-view unknowns are one block (a view's corrections)
        m = A.shape[1] // 2
        A3, B3, r3 = A.reshape(len(A), 2, m), B.reshape(len(B), 2, m), r.reshape(2, m)
        o = plan.by_view
        if o is not None:
            A3, B3, r3 = A3[:, :, o], B3[:, :, o], r3[:, o]
        for rows, c in plan.view_rows:
            # the view's u rows and v rows, one BLAS product each
            A_u, A_v, B_u, B_v = A3[:, 0, rows], A3[:, 1, rows], B3[:, 0, rows], B3[:, 1, rows]
            AB = A_u @ B_u.T + A_v @ B_v.T
            ne.H_cc[s, c] += AB
            ne.H_cc[c, s] += AB.T
            ne.H_cc[c, c] += B_u @ B_u.T + B_v @ B_v.T
            ne.g_c[c] += B_u @ r3[0, rows] + B_v @ r3[1, rows]
    if ne.H_point is None or ne.H_pp is None or ne.g_p is None:
        return
    assert plan.point_jacobian_t is not None
    k, n_s = ne.H_point.shape[0], A.shape[0]
    P = V[plan.point]  # (3, 2m)
    # P^T [A | P | r] (P: the (2m, 3k) point Jacobian), chunk by chunk of rows: per point
    # its H_pc over the shared unknowns, its 3x3 block of H_pp and g_p
    together = (
        isinstance(plan.shared, slice)
        and isinstance(plan.point, slice)
        and (plan.point.start == plan.shared.stop)
    )
    D = np.empty((min(_POINT_CHUNK, P.shape[1]), n_s + 4))
    sums = None
    for rows, P_t in plan.point_jacobian_t:
        d = D[: rows.stop - rows.start]
        if together:
            _transpose_into(V[plan.shared.start : plan.point.stop, rows], d[:, : n_s + 3])
        else:
            _transpose_into(A[:, rows], d[:, :n_s])
            _transpose_into(P[:, rows], d[:, n_s : n_s + 3])
        d[:, -1] = r[rows]
        P_t.data = P[:, rows].T.ravel()
        if sums is None:
            sums = P_t @ d
        else:
            sums += P_t @ d
    assert sums is not None
    sums = sums.reshape(k, 3, n_s + 4)
    ne.H_point[:, s, :] += sums[:, :, :n_s].transpose(0, 2, 1)
    ne.H_pp += sums[:, :, n_s : n_s + 3]
    ne.g_p += sums[:, :, -1]
    if plan.cross is not None:
        # per observation, the sum over its u and v rows of B[c] P[a], (6, 3, m), written
        # as its (m, 18) rows; (view, point) pairs are unique within a camera: no block
        # written twice
        cross, n = plan.cross, plan.cross.n_views
        P3, B3 = P.reshape(3, 2, -1), B.reshape(6, 2, -1)
        PB = B3[:, None, 0] * P3[None, :, 0]
        PB += B3[:, None, 1] * P3[None, :, 1]
        H_corr = ne.H_point[:, cross.c0 : cross.c0 + 6 * n].reshape(k, n, 18)
        if crossed:
            H_corr[cross.point, cross.view] += PB.reshape(18, -1).T
        else:
            H_corr[cross.point, cross.view] = PB.reshape(18, -1).T


CHOLESKY_MIN_UNKNOWNS = 64
"""From this many reduced unknowns the undamped Schur complement is formed as ``H - U^T U``
(the point blocks' Cholesky factors, one symmetric product) rather than ``H - H_cp
(H_pp^-1 H_pc)``: measured at 50 x 2000 (issue 14), 315 unknowns (the corrections' score
test) 30.5 -> 21.0 ms, but 14 unknowns 3.7 -> 5.0 ms (the batched 3 x 3 factorisations
cost more than the product they save)."""


def invert_point_blocks(blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverses of the 3x3 point information blocks ``(k, 3, 3)``, and which
    points they leave undetermined ``(k,)`` bool.

    A block that is not finite, or whose condition exceeds
    ``POINT_BLOCK_CONDITION_MAX`` (a point seen along one ray only, or driven
    far away by a diverged fit), gets the pseudo-inverse (zero where not
    finite): exact for a null direction, which carries no information on the
    other parameters either (``J_p v = 0`` implies ``H_gp v = 0``).
    """
    finite = np.isfinite(blocks).all(axis=(1, 2))
    safe = np.where(finite[:, None, None], blocks, 0.0)
    sv = np.linalg.svd(safe, compute_uv=False)
    good = finite & (sv[:, -1] > sv[:, 0] / rth.POINT_BLOCK_CONDITION_MAX)
    C_inv = np.empty_like(safe)
    C_inv[good] = np.linalg.inv(safe[good])
    C_inv[~good] = np.linalg.pinv(safe[~good], hermitian=True)
    return C_inv, ~good


def _inverse(blocks: np.ndarray, damping: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`invert_point_blocks`, or, for damped blocks (positive definite), their
    plain inverses when they are all finite and invertible."""
    if damping and np.all(np.isfinite(blocks)):
        try:
            return np.linalg.inv(blocks), np.zeros(len(blocks), dtype=bool)
        except np.linalg.LinAlgError:
            pass
    return invert_point_blocks(blocks)


def reduced_system(
    ne: NormalEquations, damping: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """The Schur complement ``S`` (with Marquardt's damping ``lambda D``), its
    right-hand side ``-(g_c - H_cp H_pp^-1 g_p)``, the inverted (damped) point
    blocks and the mask of undetermined points (the last two ``None`` without points)."""
    H = ne.H_cc
    if damping:
        d = np.clip(np.diag(H), rth.LM_MIN_DIAGONAL, None)
        H = H + damping * np.diag(d)
    if ne.H_point is None or ne.H_pp is None or ne.g_p is None:
        return H, -ne.g_c, None, None
    blocks = ne.H_pp
    if damping:
        d_p = np.clip(np.einsum("kaa->ka", blocks), rth.LM_MIN_DIAGONAL, None)
        blocks = blocks + damping * d_p[:, :, None] * np.eye(3)
    nc = len(ne.c_index)
    if damping and np.all(np.isfinite(blocks)):
        try:
            return _reduced_by_cholesky(ne, H, blocks)
        except np.linalg.LinAlgError:
            pass
    C_inv, undetermined = _inverse(blocks, damping)
    if not damping and nc >= CHOLESKY_MIN_UNKNOWNS and not undetermined.any():
        # every block well conditioned: positive definite but for round-off
        try:
            return _reduced_by_cholesky(ne, H, blocks)
        except np.linalg.LinAlgError:
            pass
    with np.errstate(all="ignore"):
        H_pc = ne.H_pc_rows
        assert H_pc is not None
        W = np.matmul(C_inv, ne.H_pc).reshape(-1, nc)  # H_pp^-1 H_pc, (3k, nc)
        S = H - H_pc.T @ W
        rhs = -(ne.g_c - W.T @ ne.g_p.ravel())
    return S, rhs, C_inv, undetermined


def _reduced_by_cholesky(
    ne: NormalEquations, H: np.ndarray, blocks: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`reduced_system` for positive definite (damped) point blocks ``C_j = L_j L_j^T``:
    ``U_j = L_j^-1 H_jc`` (one batched product over the point-major ``H_pc``), then
    ``S = H - U^T U`` as one BLAS product. Raises ``LinAlgError`` where a block is not
    positive definite."""
    assert ne.H_point is not None and ne.g_p is not None
    k, nc, _ = ne.H_point.shape
    L_inv = np.linalg.inv(np.linalg.cholesky(blocks))  # (k, 3, 3) lower triangular
    assert ne.H_pc_rows is not None  # contiguous: one BLAS product per point
    U = np.matmul(L_inv, ne.H_pc_rows.reshape(k, 3, nc)).reshape(3 * k, nc)
    S = H - U.T @ U
    rhs = -(ne.g_c - U.T @ np.matmul(L_inv, ne.g_p[:, :, None]).ravel())
    C_inv = np.matmul(L_inv.transpose(0, 2, 1), L_inv)
    return S, rhs, C_inv, np.zeros(k, dtype=bool)


def damped_step(ne: NormalEquations, damping: float) -> np.ndarray:
    """The Levenberg-Marquardt step ``dx`` (parameter-vector order) of the damped
    normal equations; NaN when the reduced system cannot be solved."""
    S, rhs, C_inv, _ = reduced_system(ne, damping)
    if not (np.all(np.isfinite(S)) and np.all(np.isfinite(rhs))):
        return np.full(len(ne.c_index) + len(ne.p_index), np.nan)
    try:
        dc = scipy.linalg.cho_solve(scipy.linalg.cho_factor(S, check_finite=False), rhs)
    except np.linalg.LinAlgError:  # not positive definite (round-off): least squares
        dc = np.linalg.lstsq(S, rhs, rcond=None)[0]
    dx = np.empty(len(ne.c_index) + len(ne.p_index))
    dx[ne.c_index] = dc
    if C_inv is not None and ne.H_point is not None and ne.g_p is not None:
        # the (3k, nc) row-major product (a copy of H_pc): its summation order is the one
        # the stored answers of a diverged fit (tests/solver/refine/test_refine.py's
        # wrong robot pose) were reached with
        assert ne.H_pc_rows is not None
        b_p = ne.g_p + (ne.H_pc_rows @ dc).reshape(-1, 3)
        dx[ne.p_index] = -np.matmul(C_inv, b_p[:, :, None]).ravel()
    return dx

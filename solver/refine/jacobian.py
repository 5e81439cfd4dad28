"""The refinement's objective: residuals ``[left px, right px, robot-pose prior]``
and their analytic sparse Jacobian.

Pixels by OpenCV's pinhole model with distortion (:mod:`solver.camera_model`,
whose derivatives this module chains); the rotation derivative is Gallego and
Yezzi's closed form (:func:`solver.camera_model.rotation_derivatives`). The
same sparsity structure is the ``jac_sparsity`` of the finite-difference option.

The values are kept column-major per camera, ``(width, 2, m)``: every block of
columns is a product of the pixel derivative's three columns with per-view
matrices (one BLAS product) or per-observation directions (three products
along the observations), written in place, none strided.
"""

from __future__ import annotations

import copy
import functools
import itertools
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.spatial.transform import Rotation

from solver.camera_model import (
    ProjectionColumns,
    project,
    project_columns,
    rotation_derivatives,
    rotation_derivatives_batch,
)
from solver.refine.layout import Layout, Reference, make_reference, pack, unpack
from solver.refine.model import BAData, BAModel, BAState, CameraSpec, Observed


@dataclass(frozen=True)
class ColumnRun:
    """A run of ``width`` consecutive columns of every row of one camera's observations:
    the unknowns ``start .. start + width`` of every row (``index`` ``None``: unknowns
    every row shares), or ``start + stride index[l] ..`` for row ``l`` (a point's
    coordinates, ``index`` the rows' points, or a view's corrections, their views)."""

    start: int
    width: int
    stride: int = 0
    index: np.ndarray | None = None  # (m,) int


@dataclass(frozen=True)
class JacobianBlock:
    """The Jacobian rows of one camera's observations, dense and column-major:
    ``by_column[c, a, l]`` is the derivative of pixel coordinate ``a`` of observation
    ``l`` by unknown ``columns[l, c]`` (the columns of :meth:`Objective._row_runs`,
    described by ``runs``), so that each column's ``2m`` values are contiguous, every u
    row then every v row (the normal equations are products of whole columns,
    :mod:`solver.refine.schur`; each product over the observations runs along a
    contiguous axis of length ``m``)."""

    observed: Observed
    by_column: np.ndarray  # (width, 2, m)
    runs: tuple[ColumnRun, ...]

    @property
    def values(self) -> np.ndarray:
        """The same values row-major, ``values[l, a, c]`` ``(m, 2, width)`` (a view)."""
        return self.by_column.transpose(2, 1, 0)

    @functools.cached_property
    def columns(self) -> np.ndarray:
        """Column indices ``(m, width)`` of each observation's two residual rows (made
        when first asked for: the normal equations read the runs)."""
        return run_columns(self.runs, len(self.observed))

    @property
    def first_columns(self) -> np.ndarray:
        """The column indices ``(width,)`` of the first observation's rows (the first row
        of :attr:`columns`, without making the others); at least one observation."""
        first = tuple(r if r.index is None else replace(r, index=r.index[:1]) for r in self.runs)
        return run_columns(first, 1)[0]


def run_columns(runs: tuple[ColumnRun, ...], m: int) -> np.ndarray:
    """The ``(m, width)`` column indices of ``runs``."""
    parts = []
    for run in runs:
        step = np.arange(run.start, run.start + run.width)
        if run.index is None:
            parts.append(np.broadcast_to(step, (m, run.width)))
        else:
            parts.append(run.stride * run.index[:, None] + step)
    if not parts:
        return np.zeros((m, 0), dtype=int)
    return np.concatenate(parts, axis=1)


class Objective:
    """Residuals ``[left px, right px, robot-pose prior]`` and their sparse Jacobian.

    The Jacobian's structure (which unknowns each residual row depends on) is
    fixed at construction; each evaluation only fills in the values.
    """

    def __init__(self, data: BAData, model: BAModel, ref: Reference) -> None:
        self.data, self.model, self.ref = data, model, ref
        self.layout = Layout(data, model)
        self._cache_x: np.ndarray | None = None
        self._cache: tuple[np.ndarray, list[JacobianBlock] | None, Any] | None = None
        self._runs = [self._row_runs(obs, right) for obs, right in self._cameras()]
        self._dist_at = [self._dist_position(right) for _, right in self._cameras()]
        self._by_view = [_ByView(obs.view, data.n_views) for obs, _ in self._cameras()]
        self._T_tcp_base = np.linalg.inv(data.T_base_tcp)
        self.derived: dict[str, Any] = {}
        """What a solver derives once from the fixed structure (e.g. the normal equations'
        plan, :mod:`solver.refine.schur`), kept for the objective's life."""

    # ---- structure

    def _row_runs(self, obs: Observed, right: bool) -> tuple[ColumnRun, ...]:
        """The columns of each observation's two residual rows, as runs (:class:`ColumnRun`)."""
        b = self.layout.blocks

        def block(name: str) -> ColumnRun:
            return ColumnRun(b[name].start, b[name].stop - b[name].start)

        if right:
            runs = [block("he"), block("intr_r"), block("dist_r"), block("rl")]
        else:
            runs = [block("intr"), block("dist"), block("he")]
        if self.data.target_points is not None:
            runs.append(block("scene"))
        else:
            runs.append(ColumnRun(b["scene"].start, 3, 3, obs.point))
        if self.model.pose_sigma is not None:
            runs.append(ColumnRun(b["corr"].start, 6, 6, obs.view))
        return tuple(run for run in runs if run.width)

    def _dist_position(self, right: bool) -> int:
        """Where a camera's distortion columns start among its row's columns."""
        b = self.layout.blocks
        if right:
            return 6 + (b["intr_r"].stop - b["intr_r"].start)
        return b["intr"].stop - b["intr"].start

    @functools.cached_property
    def _structure(self) -> tuple[np.ndarray, np.ndarray, int]:
        """CSR ``indices`` and ``indptr`` of the Jacobian, and the number of rows (built
        when first asked for: only the sparse Jacobian and scipy's engine use it)."""
        idx, counts = [], []
        for (obs, _), runs in zip(self._cameras(), self._runs, strict=True):
            cols = run_columns(runs, len(obs))
            idx.append(np.repeat(cols[:, None, :], 2, axis=1).ravel())
            counts.append(np.full(2 * len(obs), cols.shape[1]))
        if self.model.pose_sigma is not None:
            c = self.layout.blocks["corr"]
            idx.append(np.arange(c.start, c.stop))
            counts.append(np.ones(c.stop - c.start, dtype=int))
        counts_all = np.concatenate(counts)
        indptr = np.concatenate([[0], np.cumsum(counts_all)])
        return np.concatenate(idx).astype(np.int64), indptr.astype(np.int64), len(counts_all)

    def _cameras(self) -> list[tuple[Observed, bool]]:
        cams = [(self.data.left, False)]
        if self.data.right is not None and self.model.right is not None:
            cams.append((self.data.right, True))
        return cams

    def jac_sparsity(self) -> sp.csr_matrix:
        """The Jacobian's structure as a 0/1 sparse matrix (``least_squares``'s
        ``jac_sparsity`` for the finite-difference options)."""
        indices, indptr, rows = self._structure
        data = np.ones(len(indices))
        return sp.csr_matrix((data, indices, indptr), shape=(rows, self.layout.size))

    @property
    def n_pixel_residuals(self) -> int:
        return 2 * sum(len(obs) for obs, _ in self._cameras())

    # ---- evaluation

    def residuals(self, x: np.ndarray) -> np.ndarray:
        return self._evaluate(x, with_jacobian=False)[0]

    def jacobian(self, x: np.ndarray) -> sp.csr_matrix:
        """The Jacobian as a sparse matrix (rows as :meth:`residuals`)."""
        self._evaluate(x, with_jacobian=True)
        assert self._cache is not None
        if self._cache[2] is None:
            groups = self._cache[1]
            assert groups is not None
            indices, indptr, rows = self._structure
            parts = [g.values.ravel() for g in groups]
            if self.model.pose_sigma is not None:
                parts.append(self.prior_weights())
            J = sp.csr_matrix((np.concatenate(parts), indices, indptr), (rows, self.layout.size))
            self._cache = (self._cache[0], groups, J)
        return self._cache[2]

    def blocks(self, x: np.ndarray) -> tuple[np.ndarray, list[JacobianBlock]]:
        """The residuals and the Jacobian as dense per-observation blocks (one per
        camera), the form the Schur-complement solver (:mod:`solver.refine.schur`)
        reduces without a sparse matrix."""
        r, groups = self._evaluate(x, with_jacobian=True)
        assert groups is not None
        return r, groups

    def remember(self, x: np.ndarray, r: np.ndarray, groups: list[JacobianBlock]) -> None:
        """Take ``r`` and ``groups`` (:meth:`blocks` at ``x``) as the cached evaluation again:
        an optimiser's accepted point, after a rejected trial step replaced it."""
        self._cache_x, self._cache = x.copy(), (r, groups, None)

    def with_reference(self, ref: Reference) -> Objective:
        """The same objective (data, model, structure, what solvers derived from it)
        about other reference rotations, nothing evaluated yet."""
        other = copy.copy(self)
        other.ref, other._cache_x, other._cache = ref, None, None
        return other

    def _evaluate(
        self, x: np.ndarray, with_jacobian: bool
    ) -> tuple[np.ndarray, list[JacobianBlock] | None]:
        """Residuals and (``with_jacobian``) the Jacobian blocks; the last evaluation cached."""
        if (
            self._cache_x is not None
            and self._cache is not None
            and np.array_equal(x, self._cache_x)
            and (self._cache[1] is not None or not with_jacobian)
        ):
            return self._cache[0], self._cache[1]
        r, groups = self._compute(x, with_jacobian)
        self._cache_x, self._cache = x.copy(), (r, groups, None)
        return r, groups

    def _compute(
        self, x: np.ndarray, with_jacobian: bool
    ) -> tuple[np.ndarray, list[JacobianBlock] | None]:
        data, model, ref, b = self.data, self.model, self.ref, self.layout.blocks
        state = unpack(x, self.layout, ref)
        n = data.n_views
        T_tcp_base = self._T_tcp_base
        if model.pose_sigma is not None:
            assert state.corrections is not None
            phi = state.corrections[:, :3]
            R_corr = Rotation.from_rotvec(phi).as_matrix()
            rho = state.corrections[:, 3:]
        else:
            R_corr, rho = np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3))
        X = state.scene_points_base(data)
        R_ct, t_ct = state.R_camera_tcp, state.t_camera_tcp
        # per view: x_camera = M_i X + m_i with M_i = R_ct R_corr_i R_tb_i
        R_tb, t_tb = T_tcp_base[:, :3, :3], T_tcp_base[:, :3, 3]
        M = R_ct @ R_corr @ R_tb

        residual_parts: list[np.ndarray] = []
        groups: list[JacobianBlock] = []
        cameras = zip(self._cameras(), self._runs, self._by_view, strict=True)
        for i, ((obs, right), runs, by_view) in enumerate(cameras):
            v, j = obs.view, obs.point
            x_tcp = by_view.rows(X[j], R_tb.transpose(0, 2, 1)) + t_tb[v]
            y = x_tcp
            if model.pose_sigma is not None:
                y = by_view.rows(x_tcp, R_corr.transpose(0, 2, 1)) + rho[v]
            x_cam = y @ R_ct.T + t_ct
            if right:
                assert state.right is not None and state.R_right_left is not None
                assert state.t_right_left is not None and model.right is not None
                cam, spec = state.right, model.right
                x_eval = x_cam @ state.R_right_left.T + state.t_right_left
            else:
                cam, spec = state.camera, model.left
                x_eval = x_cam
            if not with_jacobian:
                residual_parts.append((project(x_eval, cam.K, cam.dist) - obs.uv).ravel())
                continue
            # every block of columns below is column-major, (columns, 2, m)
            cols = _Columns(np.empty((sum(run.width for run in runs), 2, len(obs))))
            terms = () if spec.fixed_intrinsics else spec.dist_terms
            at = self._dist_at[i]
            proj = project_columns(
                x_eval, cam.K, cam.dist, terms, cols.values[at : at + len(terms)]
            )
            residual_parts.append((proj.uv - obs.uv).ravel())
            d_x = proj.d_x  # d px / d x_eval
            # d px / d x_camera (through the right-from-left transform for the right camera)
            Jx = _chain(state.R_right_left, d_x) if right else d_x
            if right:
                self._hand_eye_columns(cols, Jx, y, x)
                self._intrinsic_columns(cols, proj, spec)
                assert ref.R_right_left is not None
                dR_rl = rotation_derivatives(x[b["rl"]][:3]) @ ref.R_right_left
                _combine(d_x, _directions(dR_rl, x_cam), cols.slot(3))
                cols.put(d_x)
            else:
                self._intrinsic_columns(cols, proj, spec)
                self._hand_eye_columns(cols, Jx, y, x)
            self._scene_columns(cols, by_view, Jx, M, obs, x)
            if model.pose_sigma is not None:
                assert state.corrections is not None
                G = rotation_derivatives_batch(state.corrections[:, :3])
                # d x_camera / d phi_ik = R_ct G_i[k] x_tcp (a product per view); d / d rho_i = R_ct
                GR = np.matmul(R_ct, G).reshape(n, 9, 3)  # rows (k, a) of R_ct G_i[k]
                _combine(Jx, by_view.columns(GR, x_tcp).reshape(3, 3, -1), cols.slot(3))
                _chain(R_ct, Jx, out=cols.slot(3))
            groups.append(JacobianBlock(obs, cols.done(), runs))
        if model.pose_sigma is not None:
            assert state.corrections is not None
            w = self.prior_weights()
            residual_parts.append(state.corrections.ravel() * w)
        r = np.concatenate(residual_parts)
        return r, groups if with_jacobian else None

    def prior_weights(self) -> np.ndarray:
        assert self.model.pose_sigma is not None
        s_rot, s_trans = self.model.pose_sigma
        w = np.array([1 / s_rot] * 3 + [1 / s_trans] * 3) * self.model.prior_scale_px
        return np.tile(w, self.data.n_views)

    def _intrinsic_columns(self, cols: _Columns, proj: ProjectionColumns, spec: CameraSpec):
        """The intrinsics' columns (u row, v row): fx ``(xd, aspect yd)`` (``(xd, 0)`` with
        fy free), fy ``(0, yd)``, cx ``(1, 0)``, cy ``(0, 1)``, skew ``(yd, 0)``; then the
        distortion's, which :func:`project_columns` wrote in place."""
        if spec.fixed_intrinsics:
            return
        fx = cols.slot(1)[0]
        fx[0] = proj.xd
        if spec.aspect_ratio:
            np.multiply(spec.aspect_ratio, proj.yd, out=fx[1])
        else:
            fx[1] = 0.0
        if spec.aspect_ratio is None:
            fy = cols.slot(1)[0]
            fy[0], fy[1] = 0.0, proj.yd
        c = cols.slot(2)
        c[0, 0], c[0, 1], c[1, 0], c[1, 1] = 1.0, 0.0, 0.0, 1.0
        if spec.estimate_skew:
            skew = cols.slot(1)[0]
            skew[0], skew[1] = proj.yd, 0.0
        cols.slot(len(spec.dist_terms))  # written by the projection

    def _hand_eye_columns(self, cols: _Columns, Jx: np.ndarray, y: np.ndarray, x: np.ndarray):
        w = x[self.layout.blocks["he"]][:3]
        dR = rotation_derivatives(w) @ self.ref.R_camera_tcp  # (3, 3, 3), k first
        _combine(Jx, _directions(dR, y), cols.slot(3))  # d / d w
        cols.put(Jx)

    def _scene_columns(
        self,
        cols: _Columns,
        by_view: _ByView,
        Jx: np.ndarray,
        M: np.ndarray,
        obs: Observed,
        x: np.ndarray,
    ) -> None:
        """``Jx``: d px / d x_camera (columns); ``M``: d x_camera / d X_base per view."""
        if self.data.target_points is not None:
            assert self.ref.R_base_target is not None
            d_w, d_t = cols.slot(3), cols.slot(3)
            by_view.chain(M, Jx, out=d_t)  # d px / d X_base
            w = x[self.layout.blocks["scene"]][:3]
            dR = rotation_derivatives(w) @ self.ref.R_base_target
            _combine(d_t, _directions(dR, self.data.target_points[obs.point]), d_w)
        else:
            by_view.chain(M, Jx, out=cols.slot(3))


class _Columns:
    """One camera's Jacobian values, column-major ``(width, 2, m)``, filled block by
    block in the order of :meth:`Objective._row_runs`, each block written in place
    (every column's rows contiguous)."""

    def __init__(self, values: np.ndarray) -> None:
        self.values = values
        self.at = 0

    def slot(self, width: int) -> np.ndarray:
        """The next ``width`` columns ``(width, 2, m)`` (contiguous), to be written."""
        out = self.values[self.at : self.at + width]
        self.at += width
        return out

    def put(self, block: np.ndarray) -> None:
        """Write the columns ``block`` ``(w, 2, m)`` into the next ``w``."""
        self.slot(len(block))[...] = block

    def done(self) -> np.ndarray:
        assert self.at == len(self.values), (self.at, self.values.shape)
        return self.values


class _ByView:
    """Products of per-observation rows with per-view matrices: one BLAS product per
    view where the observations are in view order (as
    :func:`solver.refine.model.flatten_observations` makes them), a gathered batched
    product otherwise."""

    def __init__(self, view: np.ndarray, n_views: int) -> None:
        self.view = view
        self.segments: list[tuple[int, slice]] | None = None
        if len(view) and np.all(np.diff(view) >= 0):
            bounds = np.searchsorted(view, np.arange(n_views + 1)).tolist()
            self.segments = [
                (i, slice(a, b)) for i, (a, b) in enumerate(itertools.pairwise(bounds)) if b > a
            ]

    def rows(self, X: np.ndarray, mats: np.ndarray) -> np.ndarray:
        """``X_l mats[view_l]`` for rows ``X`` ``(m, p)``, matrices ``(n, p, q)``: ``(m, q)``."""
        if self.segments is None:
            return np.matmul(X[:, None, :], mats[self.view])[:, 0, :]
        out = np.empty((len(X), mats.shape[2]))
        for i, sl in self.segments:
            np.matmul(X[sl], mats[i], out=out[sl])
        return out

    def columns(self, mats: np.ndarray, X: np.ndarray) -> np.ndarray:
        """``mats[view_l] X_l`` for rows ``X`` ``(m, q)``, matrices ``(n, p, q)``, as
        columns ``(p, m)``."""
        if self.segments is None:
            return np.einsum("lpq,lq->pl", mats[self.view], X)
        out = np.empty((mats.shape[1], len(X)))
        for i, sl in self.segments:
            np.matmul(mats[i], X[sl].T, out=out[:, sl])
        return out

    def chain(self, mats: np.ndarray, J: np.ndarray, out: np.ndarray) -> None:
        """:func:`_chain` by each observation's view's matrix of ``mats`` ``(n, 3, q)``:
        ``out`` ``(q, 2, m)`` the columns of ``J`` ``(3, 2, m)`` times ``mats[view]``."""
        if self.segments is None:
            out[...] = np.einsum("lab,arl->brl", mats[self.view], J)
            return
        for i, sl in self.segments:
            # a view's u rows and v rows of every column, one BLAS product each
            for a in range(2):
                out[:, a, sl] = mats[i].T @ J[:, a, sl]


def _chain(R: np.ndarray, J: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """The columns ``(q, 2, m)`` of ``d px / d u`` where ``x = R u`` (``R`` ``(3, q)``),
    from those of ``d px / d x``, ``J`` ``(3, 2, m)``: ``J R`` row by row, one BLAS product."""
    flat = None if out is None else out.reshape(len(out), -1)
    res = np.matmul(R.T, J.reshape(3, -1), out=flat)
    return res.reshape(-1, *J.shape[1:])


def _directions(dR: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``E[k, a, l] = (dR[k] x_l)_a``: the derivatives ``(3, 3, m)`` of ``R x`` by the
    three rotation-vector components, ``dR`` ``(3, 3, 3)`` (k first), ``x`` ``(m, 3)``."""
    return (dR.reshape(9, 3) @ x.T).reshape(3, 3, -1)


def _combine(J: np.ndarray, E: np.ndarray, out: np.ndarray) -> None:
    """``out[q] = sum_a J[a] E[q, a]``: the columns ``(q, 2, m)`` of d px / d u_q from
    those of d px / d x, ``J`` ``(3, 2, m)``, and each observation's d x / d u_q,
    ``E`` ``(q, 3, m)`` (every product along the observations' contiguous axis)."""
    np.multiply(J[0], E[:, 0, None, :], out=out)
    out += J[1] * E[:, 1, None, :]
    out += J[2] * E[:, 2, None, :]


def pixel_residuals(state: BAState, data: BAData, model: BAModel) -> np.ndarray:
    """Reprojection residuals ``(m, 2)`` of ``state`` on every observation
    (left, then right), robot-pose corrections included."""
    ref = make_reference(state, model)
    obj = Objective(data, model, ref)
    return obj.residuals(pack(state, obj.layout, ref))[: obj.n_pixel_residuals].reshape(-1, 2)

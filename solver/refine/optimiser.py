"""Perspective refinement: a bundle adjustment with the robot motions known.

Beyond the seeds (issue 4). The closed forms (seed 000's affine method,
seed 001's stereo closed form, or :mod:`solver.initialise` for planar
scenes) give initial values; this module fits the full perspective model by
maximum likelihood and reports how far to trust every parameter.

Model (frames named as everywhere in motioncal). For a scene point ``X`` in
the robot base frame seen in view ``i``:

- ``x_tcp = T_tcp_base_i X`` with ``T_tcp_base_i`` the inverse of the
  reported TCP pose; optionally corrected, ``y = R(phi_i) x_tcp + rho_i``, by
  a small per-view robot pose error ``(phi_i, rho_i)`` with a Gaussian prior;
- ``x_camera = R_camera_tcp y + t_camera_tcp``; for a stereo rig the right
  camera sees ``x_right = R_right_left x_camera + t_right_left``;
- pixels by OpenCV's pinhole model with distortion (:mod:`solver.camera_model`).

Unknowns: ``K`` (fx, fy, cx, cy; skew optional; fy tied to fx when the
aspect ratio is given), the chosen distortion coefficients, ``T_camera_tcp``
(rotation and translation: the perspective camera makes the translation
observable), the right camera and ``T_right_left`` for a stereo rig, and the
scene: the points in the base frame, or, with a known target
(:mod:`solver.target`), the target's pose ``T_base_target`` alone. The
robot motions have no gauge freedom to remove: the Fisher information is full
rank (SEED_NOTES.md, "Refinement").

Solver: ``scipy.optimize.least_squares`` (trust-region reflective) with an
analytic sparse Jacobian whose structure is explicit (the same structure is
the ``jac_sparsity`` of the finite-difference option), ``lsmr`` with
``atol = btol = 1e-12`` (SEED_NOTES.md), the linear loss first and, when
any residual is beyond the outlier limit, Huber's loss (in its smooth,
pseudo-Huber form, see ``refine_thresholds.ROBUST_LOSS``) from that minimum,
then a final linear fit without the mismatches it found. Uncertainty: the
covariance ``sigma^2 (J^T J)^-1`` at the solution, ``sigma^2`` the residual
variance, with the scene points eliminated by a Schur complement so that the
Jacobian is never densified.

Rotations are parameterised as ``R = exp([w]_x) R_0`` about the initial
``R_0`` (``w`` starts at zero and stays far from pi); every conversion goes
through ``scipy.spatial.transform.Rotation``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from solver import refine_thresholds as rth
from solver.affine import AffineSolution, Eq10Form, solve_affine_arrays
from solver.camera_model import (
    DIST_TERMS,
    camera_matrix,
    full_dist,
    project,
    project_with_jacobians,
    rotation_derivatives,
)
from solver.initialise import (
    TrackedPoints,
    camera_poses,
    collapsed_view,
    initialise,
    triangulate,
)
from solver.observations import Observations, complete_tracks, matrix_to_pose
from solver.result import make_result, to_jsonable
from solver.stereo import solve_stereo

JacobianKind = Literal["analytic", "2-point", "3-point"]

# --------------------------------------------------------------------------- data and model


@dataclass(frozen=True)
class CameraSpec:
    """Which intrinsics of one camera are estimated."""

    estimate_skew: bool = False
    aspect_ratio: float | None = None  # fixed fy / fx; None: fy free
    dist_terms: tuple[str, ...] = ()  # estimated subset of DIST_TERMS; the rest fixed at 0
    fixed_intrinsics: bool = False  # K and distortion known: nothing of the camera estimated

    def intrinsic_names(self) -> list[str]:
        if self.fixed_intrinsics:
            return []
        names = ["fx"] + ([] if self.aspect_ratio is not None else ["fy"]) + ["cx", "cy"]
        return names + (["skew"] if self.estimate_skew else [])


@dataclass(frozen=True)
class Observed:
    """The image observations of one camera, flattened: ``uv[l]`` is the image of
    scene point ``point[l]`` in view ``view[l]``."""

    uv: np.ndarray  # (m, 2) pixels
    view: np.ndarray  # (m,) int
    point: np.ndarray  # (m,) int

    def subset(self, keep: np.ndarray) -> Observed:
        return Observed(self.uv[keep], self.view[keep], self.point[keep])

    def __len__(self) -> int:
        return len(self.uv)


@dataclass(frozen=True)
class BAData:
    """What the bundle adjustment fits: observations, the robot poses, the scene size."""

    left: Observed
    T_base_tcp: np.ndarray  # (n, 4, 4) reported TCP poses
    n_points: int
    right: Observed | None = None
    target_points: np.ndarray | None = None  # (k, 3) target frame, known geometry

    @property
    def n_views(self) -> int:
        return len(self.T_base_tcp)


@dataclass(frozen=True)
class BAModel:
    """What is estimated, and the robot-pose prior."""

    left: CameraSpec = field(default_factory=CameraSpec)
    right: CameraSpec | None = None
    pose_sigma: tuple[float, float] | None = None  # (rad, m) 1-sigma per view; None: exact
    prior_scale_px: float = 1.0  # pixel noise that puts the prior in pixel units


@dataclass(frozen=True)
class CameraState:
    K: np.ndarray  # 3x3
    dist: np.ndarray  # (5,) k1, k2, p1, p2, k3


@dataclass(frozen=True)
class BAState:
    """A full set of parameter values."""

    camera: CameraState
    R_camera_tcp: np.ndarray
    t_camera_tcp: np.ndarray
    points_base: np.ndarray | None = None  # (k, 3)
    T_base_target: np.ndarray | None = None  # 4x4 with a known target
    corrections: np.ndarray | None = None  # (n, 6): rotvec (rad), translation (m)
    right: CameraState | None = None
    R_right_left: np.ndarray | None = None
    t_right_left: np.ndarray | None = None

    def T_camera_tcp(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.R_camera_tcp
        T[:3, 3] = self.t_camera_tcp
        return T

    def scene_points_base(self, data: BAData) -> np.ndarray:
        """The scene points in the base frame (the target's, mapped by its pose)."""
        if self.points_base is not None:
            return self.points_base
        assert self.T_base_target is not None and data.target_points is not None
        T = self.T_base_target
        return data.target_points @ T[:3, :3].T + T[:3, 3]

    def T_base_camera(self, data: BAData) -> np.ndarray:
        """Each view's camera pose in the base frame, corrections applied, ``(n, 4, 4)``."""
        T_tcp_base = corrected_tcp_from_base(data.T_base_tcp, self.corrections)
        return np.linalg.inv(self.T_camera_tcp() @ T_tcp_base)


def corrected_tcp_from_base(T_base_tcp: np.ndarray, corrections: np.ndarray | None) -> np.ndarray:
    """``C_i T_tcp_base_i``: the reported poses inverted, each view's correction applied."""
    T_tcp_base = np.linalg.inv(T_base_tcp)
    if corrections is None:
        return T_tcp_base
    C = np.tile(np.eye(4), (len(T_base_tcp), 1, 1))
    C[:, :3, :3] = Rotation.from_rotvec(corrections[:, :3]).as_matrix()
    C[:, :3, 3] = corrections[:, 3:]
    return C @ T_tcp_base


# --------------------------------------------------------------------------- parameter layout


class Layout:
    """Where each unknown sits in the parameter vector, in column order:
    left intrinsics, left distortion, hand-eye (w, t), right intrinsics, right
    distortion, right-from-left (w, t), scene, robot pose corrections."""

    def __init__(self, data: BAData, model: BAModel) -> None:
        self.data, self.model = data, model
        names: list[str] = []
        self.blocks: dict[str, slice] = {}

        def add(block: str, block_names: list[str]) -> None:
            self.blocks[block] = slice(len(names), len(names) + len(block_names))
            names.extend(block_names)

        add("intr", model.left.intrinsic_names())
        add("dist", list(model.left.dist_terms))
        add("he", [f"hand_eye.{a}" for a in ("wx", "wy", "wz", "tx", "ty", "tz")])
        if model.right is not None:
            add("intr_r", [f"right.{n}" for n in model.right.intrinsic_names()])
            add("dist_r", [f"right.{n}" for n in model.right.dist_terms])
            add("rl", [f"right_left.{a}" for a in ("wx", "wy", "wz", "tx", "ty", "tz")])
        if data.target_points is not None:
            add("scene", [f"target.{a}" for a in ("wx", "wy", "wz", "tx", "ty", "tz")])
        else:
            add("scene", [f"point[{j}].{a}" for j in range(data.n_points) for a in "xyz"])
        if model.pose_sigma is not None:
            add(
                "corr",
                [
                    f"pose[{i}].{a}"
                    for i in range(data.n_views)
                    for a in ("rx", "ry", "rz", "tx", "ty", "tz")
                ],
            )
        self.names = names
        self.size = len(names)

    def is_point_column(self) -> np.ndarray:
        """Boolean mask of the scene-point columns (eliminated by the Schur complement)."""
        mask = np.zeros(self.size, dtype=bool)
        if self.data.target_points is None:
            mask[self.blocks["scene"]] = True
        return mask


def _intrinsics_vector(cam: CameraState, spec: CameraSpec) -> list[float]:
    K = cam.K
    values = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "skew": K[0, 1]}
    return [float(values[n]) for n in spec.intrinsic_names()]


def _camera_from_vector(
    x_intr: np.ndarray,
    x_dist: np.ndarray,
    spec: CameraSpec,
    fixed_dist: np.ndarray,
    fixed_matrix: np.ndarray,
) -> CameraState:
    if spec.fixed_intrinsics:
        return CameraState(fixed_matrix, fixed_dist)
    v = dict(zip(spec.intrinsic_names(), x_intr, strict=True))
    fy = v["fx"] * spec.aspect_ratio if spec.aspect_ratio is not None else v["fy"]
    dist = fixed_dist.copy()
    for name, value in zip(spec.dist_terms, x_dist, strict=True):
        dist[DIST_TERMS.index(name)] = value
    return CameraState(camera_matrix(v["fx"], fy, v["cx"], v["cy"], v.get("skew", 0.0)), dist)


@dataclass(frozen=True)
class Reference:
    """The rotations the parameter vector perturbs (``R = exp([w]_x) R_0``) and the
    distortion terms held fixed."""

    R_camera_tcp: np.ndarray
    R_right_left: np.ndarray | None
    R_base_target: np.ndarray | None
    fixed_dist: np.ndarray
    fixed_dist_right: np.ndarray | None
    fixed_matrix: np.ndarray  # the K used when the intrinsics are not estimated
    fixed_matrix_right: np.ndarray | None


def make_reference(state: BAState, model: BAModel) -> Reference:
    def fixed(dist: np.ndarray, spec: CameraSpec) -> np.ndarray:
        out = full_dist(dist)
        if spec.fixed_intrinsics:
            return out
        for name in spec.dist_terms:
            out[DIST_TERMS.index(name)] = 0.0
        return out

    return Reference(
        state.R_camera_tcp.copy(),
        None if state.R_right_left is None else state.R_right_left.copy(),
        None if state.T_base_target is None else state.T_base_target[:3, :3].copy(),
        fixed(state.camera.dist, model.left),
        None
        if state.right is None or model.right is None
        else fixed(state.right.dist, model.right),
        state.camera.K.copy(),
        None if state.right is None else state.right.K.copy(),
    )


def pack(state: BAState, layout: Layout, ref: Reference) -> np.ndarray:
    """The parameter vector of ``state`` (rotations relative to ``ref``)."""
    model = layout.model
    x = np.zeros(layout.size)
    b = layout.blocks

    def rel(R: np.ndarray, R0: np.ndarray) -> np.ndarray:
        return Rotation.from_matrix(R @ R0.T).as_rotvec()

    x[b["intr"]] = _intrinsics_vector(state.camera, model.left)
    x[b["dist"]] = [state.camera.dist[DIST_TERMS.index(n)] for n in model.left.dist_terms]
    x[b["he"]] = np.concatenate([rel(state.R_camera_tcp, ref.R_camera_tcp), state.t_camera_tcp])
    if model.right is not None:
        assert state.right is not None and ref.R_right_left is not None
        assert state.R_right_left is not None and state.t_right_left is not None
        x[b["intr_r"]] = _intrinsics_vector(state.right, model.right)
        x[b["dist_r"]] = [state.right.dist[DIST_TERMS.index(n)] for n in model.right.dist_terms]
        x[b["rl"]] = np.concatenate([rel(state.R_right_left, ref.R_right_left), state.t_right_left])
    if layout.data.target_points is not None:
        assert state.T_base_target is not None and ref.R_base_target is not None
        T = state.T_base_target
        x[b["scene"]] = np.concatenate([rel(T[:3, :3], ref.R_base_target), T[:3, 3]])
    else:
        assert state.points_base is not None
        x[b["scene"]] = state.points_base.ravel()
    if model.pose_sigma is not None:
        corr = state.corrections
        x[b["corr"]] = 0.0 if corr is None else corr.ravel()
    return x


def unpack(x: np.ndarray, layout: Layout, ref: Reference) -> BAState:
    """The :class:`BAState` of parameter vector ``x``."""
    model, b = layout.model, layout.blocks

    def rot(w: np.ndarray, R0: np.ndarray) -> np.ndarray:
        return Rotation.from_rotvec(w).as_matrix() @ R0

    camera = _camera_from_vector(
        x[b["intr"]], x[b["dist"]], model.left, ref.fixed_dist, ref.fixed_matrix
    )
    he = x[b["he"]]
    right = R_rl = t_rl = None
    if model.right is not None:
        assert ref.fixed_dist_right is not None and ref.R_right_left is not None
        assert ref.fixed_matrix_right is not None
        right = _camera_from_vector(
            x[b["intr_r"]],
            x[b["dist_r"]],
            model.right,
            ref.fixed_dist_right,
            ref.fixed_matrix_right,
        )
        rl = x[b["rl"]]
        R_rl, t_rl = rot(rl[:3], ref.R_right_left), rl[3:].copy()
    points = T_bt = None
    if layout.data.target_points is not None:
        assert ref.R_base_target is not None
        s = x[b["scene"]]
        T_bt = np.eye(4)
        T_bt[:3, :3] = rot(s[:3], ref.R_base_target)
        T_bt[:3, 3] = s[3:]
    else:
        points = x[b["scene"]].reshape(-1, 3).copy()
    corr = x[b["corr"]].reshape(-1, 6).copy() if model.pose_sigma is not None else None
    return BAState(
        camera, rot(he[:3], ref.R_camera_tcp), he[3:].copy(), points, T_bt, corr, right, R_rl, t_rl
    )


# --------------------------------------------------------------------------- residuals and Jacobian


class Objective:
    """Residuals ``[left px, right px, robot-pose prior]`` and their sparse Jacobian.

    The Jacobian's structure (which unknowns each residual row depends on) is
    fixed at construction; each evaluation only fills in the values.
    """

    def __init__(self, data: BAData, model: BAModel, ref: Reference) -> None:
        self.data, self.model, self.ref = data, model, ref
        self.layout = Layout(data, model)
        self._cache_x: np.ndarray | None = None
        self._cache: tuple[np.ndarray, sp.csr_matrix | None] | None = None
        self._structure = self._build_structure()

    # ---- structure

    def _row_columns(self, obs: Observed, right: bool) -> np.ndarray:
        """Column indices ``(m, width)`` of each observation's two residual rows."""
        b, m = self.layout.blocks, len(obs)
        parts = []

        def block(name: str) -> np.ndarray:
            s = b[name]
            return np.broadcast_to(np.arange(s.start, s.stop), (m, s.stop - s.start))

        if right:
            parts += [block("he"), block("intr_r"), block("dist_r"), block("rl")]
        else:
            parts += [block("intr"), block("dist"), block("he")]
        if self.data.target_points is not None:
            parts.append(block("scene"))
        else:
            parts.append(b["scene"].start + 3 * obs.point[:, None] + np.arange(3))
        if self.model.pose_sigma is not None:
            parts.append(b["corr"].start + 6 * obs.view[:, None] + np.arange(6))
        return np.concatenate(parts, axis=1)

    def _build_structure(self) -> tuple[np.ndarray, np.ndarray, int]:
        """CSR ``indices`` and ``indptr`` of the Jacobian, and the number of rows."""
        idx, counts = [], []
        for obs, right in self._cameras():
            cols = self._row_columns(obs, right)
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
        J = self._evaluate(x, with_jacobian=True)[1]
        assert J is not None
        return J

    def _evaluate(
        self, x: np.ndarray, with_jacobian: bool
    ) -> tuple[np.ndarray, sp.csr_matrix | None]:
        if (
            self._cache_x is not None
            and self._cache is not None
            and np.array_equal(x, self._cache_x)
            and (self._cache[1] is not None or not with_jacobian)
        ):
            return self._cache
        out = self._compute(x, with_jacobian)
        self._cache_x, self._cache = x.copy(), out
        return out

    def _compute(
        self, x: np.ndarray, with_jacobian: bool
    ) -> tuple[np.ndarray, sp.csr_matrix | None]:
        data, model, ref, b = self.data, self.model, self.ref, self.layout.blocks
        state = unpack(x, self.layout, ref)
        n = data.n_views
        T_tcp_base = np.linalg.inv(data.T_base_tcp)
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

        residual_parts, value_parts = [], []
        for obs, right in self._cameras():
            v, j = obs.view, obs.point
            x_tcp = np.einsum("lab,lb->la", R_tb[v], X[j]) + t_tb[v]
            y = np.einsum("lab,lb->la", R_corr[v], x_tcp) + rho[v]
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
            proj = project_with_jacobians(x_eval, cam.K, cam.dist)
            residual_parts.append((proj.uv - obs.uv).ravel())
            # d pixels / d x_camera (through the right-from-left transform for the right camera)
            Jx = proj.d_x @ state.R_right_left if right else proj.d_x  # (m, 2, 3)
            cols = []
            if right:
                cols.append(self._hand_eye_columns(Jx, y, x))
                cols += self._intrinsic_columns(proj, spec)
                assert ref.R_right_left is not None
                dR_rl = rotation_derivatives(x[b["rl"]][:3]) @ ref.R_right_left
                d_w = np.einsum("kab,lb->lak", dR_rl, x_cam)
                cols.append(np.concatenate([proj.d_x @ d_w, proj.d_x], axis=2))
            else:
                cols += self._intrinsic_columns(proj, spec)
                cols.append(self._hand_eye_columns(Jx, y, x))
            cols.append(self._scene_columns(Jx, M, obs, x))
            if model.pose_sigma is not None:
                assert state.corrections is not None
                G = np.stack([rotation_derivatives(p) for p in state.corrections[:, :3]])
                d_phi = np.einsum("ab,lkbc,lc->lak", R_ct, G[v], x_tcp)
                cols.append(np.concatenate([Jx @ d_phi, Jx @ R_ct], axis=2))
            value_parts.append(np.concatenate(cols, axis=2).ravel())
        if model.pose_sigma is not None:
            assert state.corrections is not None
            w = self._prior_weights()
            residual_parts.append(state.corrections.ravel() * w)
            value_parts.append(w)
        r = np.concatenate(residual_parts)
        if not with_jacobian:
            return r, None
        indices, indptr, rows = self._structure
        J = sp.csr_matrix(
            (np.concatenate(value_parts), indices, indptr), shape=(rows, self.layout.size)
        )
        return r, J

    def _prior_weights(self) -> np.ndarray:
        assert self.model.pose_sigma is not None
        s_rot, s_trans = self.model.pose_sigma
        w = np.array([1 / s_rot] * 3 + [1 / s_trans] * 3) * self.model.prior_scale_px
        return np.tile(w, self.data.n_views)

    def _intrinsic_columns(self, proj: Any, spec: CameraSpec) -> list[np.ndarray]:
        d = proj.d_intrinsics
        if spec.fixed_intrinsics:
            return [d[:, :, :0]]
        cols = [d[:, :, 0] + (spec.aspect_ratio * d[:, :, 1] if spec.aspect_ratio else 0.0)]
        if spec.aspect_ratio is None:
            cols.append(d[:, :, 1])
        cols += [d[:, :, 2], d[:, :, 3]]
        if spec.estimate_skew:
            cols.append(d[:, :, 4])
        out = [np.stack(cols, axis=2)]
        idx = [DIST_TERMS.index(t) for t in spec.dist_terms]
        out.append(proj.d_dist[:, :, idx])
        return out

    def _hand_eye_columns(self, Jx: np.ndarray, y: np.ndarray, x: np.ndarray) -> np.ndarray:
        w = x[self.layout.blocks["he"]][:3]
        dR = rotation_derivatives(w) @ self.ref.R_camera_tcp  # (3, 3, 3), k first
        d_w = np.einsum("kab,lb->lak", dR, y)  # (m, 3, 3)
        return np.concatenate([Jx @ d_w, Jx], axis=2)

    def _scene_columns(self, Jx: np.ndarray, M: np.ndarray, obs: Observed, x: np.ndarray):
        JM = Jx @ M[obs.view]  # d px / d X_base, (m, 2, 3)
        if self.data.target_points is None:
            return JM
        assert self.ref.R_base_target is not None
        w = x[self.layout.blocks["scene"]][:3]
        dR = rotation_derivatives(w) @ self.ref.R_base_target
        d_w = np.einsum("kab,lb->lak", dR, self.data.target_points[obs.point])
        return np.concatenate([JM @ d_w, JM], axis=2)


# --------------------------------------------------------------------------- the optimisation


@dataclass
class StageReport:
    loss: str
    nfev: int
    status: int
    message: str
    cost: float
    rms_px: float
    f_scale: float | None = None
    observations: int = 0


@dataclass
class BAOutcome:
    """The end of :func:`bundle_adjust`."""

    state: BAState
    x: np.ndarray
    objective: Objective
    converged: bool
    stages: list[StageReport]
    inlier_left: np.ndarray  # (m,) bool over data.left
    inlier_right: np.ndarray | None
    robust_sigma_px: float
    data: BAData  # the inlier data of the last fit
    point_index: np.ndarray  # original index of each scene point of ``data``
    points_all: np.ndarray | None  # every original point (dropped ones from the robust stage)


def _solve_stage(
    objective: Objective,
    x0: np.ndarray,
    loss: str,
    f_scale: float,
    jacobian: JacobianKind,
    lsmr_tol: float,
    max_nfev: int,
) -> tuple[np.ndarray, StageReport]:
    tol = rth.STEP_TOL if loss == "linear" else rth.ROBUST_STEP_TOL
    jac: Any = objective.jacobian if jacobian == "analytic" else jacobian
    kwargs: dict[str, Any] = {}
    if jacobian != "analytic":
        kwargs["jac_sparsity"] = objective.jac_sparsity()
    rows, cols = len(objective.residuals(x0)), objective.layout.size
    small = cols <= rth.EXACT_SOLVER_MAX_PARAMS and rows * cols <= rth.EXACT_SOLVER_MAX_ENTRIES
    if small and loss != "linear":
        return _irls_stage(objective, x0, loss, f_scale, jacobian, tol, max_nfev)
    if small:
        # few unknowns (a known target): MINPACK's Levenberg-Marquardt, exact
        # steps by its own QR (no threaded LAPACK, which a loaded machine stalls)
        if jacobian == "analytic":
            jac = lambda x: objective.jacobian(x).toarray()  # noqa: E731
        kwargs = {}
        method = "lm"
    else:
        kwargs.update(tr_solver="lsmr", tr_options={"atol": lsmr_tol, "btol": lsmr_tol})
        kwargs.update(loss=loss, f_scale=f_scale)
        method = "trf"
    res = least_squares(
        objective.residuals,
        x0,
        jac=jac,
        method=method,
        x_scale="jac",
        ftol=tol,
        xtol=tol,
        gtol=tol,
        max_nfev=max_nfev,
        **kwargs,
    )
    r = objective.residuals(res.x)[: objective.n_pixel_residuals]
    rms = float(np.sqrt(2 * np.mean(r**2))) if len(r) else 0.0  # per point, like OpenCV's
    report = StageReport(
        loss,
        int(res.nfev),
        int(res.status),
        str(res.message),
        float(res.cost),
        rms,
        f_scale if loss != "linear" else None,
        objective.n_pixel_residuals // 2,
    )
    return res.x, report


def _irls_stage(
    objective: Objective,
    x0: np.ndarray,
    loss: str,
    f_scale: float,
    jacobian: JacobianKind,
    tol: float,
    max_nfev: int,
) -> tuple[np.ndarray, StageReport]:
    """The robust loss by iteratively re-weighted least squares, for small
    problems: each round a weighted linear-loss fit (MINPACK ``lm``) with the
    weights ``sqrt(rho'(z))``, ``z = (r / f_scale)^2``, of the previous round's
    residuals; the fixed point is the robust loss's minimum. (scipy's trf
    with a robust loss needs lsmr here, whose inexact steps crawl.)"""
    if loss != "soft_l1":
        raise ValueError(f"robust loss {loss!r}: only soft_l1 is implemented for small problems")
    x = x0.copy()
    nfev, status, message = 0, 0, "no round run"
    w = np.ones(len(objective.residuals(x0)))
    for _ in range(rth.IRLS_MAX_ROUNDS):
        r = objective.residuals(x)
        w_new = (1.0 + (r / f_scale) ** 2) ** -0.25  # sqrt(rho'(z)) of soft_l1
        if nfev and np.max(np.abs(w_new - w)) < rth.IRLS_WEIGHT_TOL:
            break
        w = w_new
        if jacobian == "analytic":
            jac: Any = lambda y, w=w: objective.jacobian(y).multiply(w[:, None]).toarray()  # noqa: E731
        else:
            jac = jacobian
        res = least_squares(
            lambda y, w=w: w * objective.residuals(y),
            x,
            jac=jac,
            method="lm",
            x_scale="jac",
            ftol=tol,
            xtol=tol,
            gtol=tol,
            max_nfev=max(max_nfev - nfev, 1),
        )
        x, nfev, status, message = res.x, nfev + int(res.nfev), int(res.status), str(res.message)
        if nfev >= max_nfev:
            status = 0
            break
    r_all = objective.residuals(x)
    z = (r_all / f_scale) ** 2
    cost = float(0.5 * f_scale**2 * np.sum(2.0 * (np.sqrt(1.0 + z) - 1.0)))
    r = r_all[: objective.n_pixel_residuals]
    rms = float(np.sqrt(2 * np.mean(r**2))) if len(r) else 0.0
    report = StageReport(
        f"{loss} (IRLS)",
        nfev,
        status,
        message,
        cost,
        rms,
        f_scale,
        objective.n_pixel_residuals // 2,
    )
    return x, report


def robust_sigma(residual_px: np.ndarray) -> float:
    """Pixel noise per coordinate from the median absolute residual (1.4826 MAD)."""
    if residual_px.size == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(residual_px)))


def _conform(state: BAState, model: BAModel) -> BAState:
    """``state`` with the distortion terms the model does not estimate set to zero."""

    def zeroed(cam: CameraState, spec: CameraSpec) -> CameraState:
        if spec.fixed_intrinsics:
            return cam
        keep = np.array([t in spec.dist_terms for t in DIST_TERMS])
        return CameraState(cam.K, np.where(keep, full_dist(cam.dist), 0.0))

    right = state.right
    if right is not None and model.right is not None:
        right = zeroed(right, model.right)
    return replace(state, camera=zeroed(state.camera, model.left), right=right)


def _outliers(r_px: np.ndarray, sigma: float) -> np.ndarray:
    """Observations whose reprojection error is beyond ``OUTLIER_SIGMAS`` robust
    sigmas and the absolute floor ``OUTLIER_MIN_PX``; ``(m,)`` bool."""
    err = np.linalg.norm(r_px.reshape(-1, 2), axis=1)
    return err > max(rth.OUTLIER_MIN_PX, rth.OUTLIER_SIGMAS * sigma)


def bundle_adjust(
    data: BAData,
    model: BAModel,
    initial: BAState,
    robust: bool = True,
    jacobian: JacobianKind = "analytic",
    lsmr_tol: float = rth.LSMR_TOL,
    max_nfev: int = rth.MAX_EVALUATIONS,
) -> BAOutcome:
    """Linear loss; if any observation is beyond the outlier limit, the robust
    (pseudo-Huber) loss from that minimum, then the linear loss again without the mismatches.

    With a robot-pose prior, the prior's pixel scale is the robust noise of a
    first fit with the poses exact (or of the start, when it comes with
    corrections), so that the prior means what its sigmas say.
    """
    stages: list[StageReport] = []
    initial = _conform(initial, model)
    if model.pose_sigma is not None and initial.corrections is not None:
        # corrections given with the start (e.g. from a known target's per-view
        # poses): the prior's pixel scale is the noise of that start
        r0 = pixel_residuals(initial, data, model)
        model = replace(model, prior_scale_px=max(robust_sigma(r0), rth.PRIOR_PIXEL_SIGMA_FLOOR))
    elif model.pose_sigma is not None:
        exact_model = replace(model, pose_sigma=None)
        ref0 = make_reference(initial, exact_model)
        obj0 = Objective(data, exact_model, ref0)
        x0, rep = _solve_stage(
            obj0, pack(initial, obj0.layout, ref0), "linear", 1.0, jacobian, lsmr_tol, max_nfev
        )
        stages.append(rep)
        sigma0 = robust_sigma(obj0.residuals(x0))
        scale = max(sigma0, rth.PRIOR_PIXEL_SIGMA_FLOOR)
        model = replace(model, prior_scale_px=scale)
        initial = replace(unpack(x0, obj0.layout, ref0), corrections=np.zeros((data.n_views, 6)))
        if rep.status <= 0:
            return _outcome(obj0, x0, stages, data, np.ones(len(data.left), bool), sigma0, False)

    ref = make_reference(initial, model)
    objective = Objective(data, model, ref)
    x, rep = _solve_stage(
        objective, pack(initial, objective.layout, ref), "linear", 1.0, jacobian, lsmr_tol, max_nfev
    )
    stages.append(rep)
    converged = rep.status > 0
    n_left = len(data.left)
    inlier_left = np.ones(n_left, dtype=bool)
    inlier_right = None if data.right is None else np.ones(len(data.right), dtype=bool)
    r_px = objective.residuals(x)[: objective.n_pixel_residuals]
    sigma = robust_sigma(r_px)
    suspects = _outliers(r_px, sigma)
    if not converged or not robust or not suspects.any():
        # no residual beyond the outlier limit: the linear minimum is the answer
        # (the Huber stage would only re-weight a few Gaussian tail residuals)
        return _outcome(objective, x, stages, data, inlier_left, sigma, converged, inlier_right)

    f_scale = max(rth.HUBER_MIN_SCALE_PX, rth.HUBER_SCALE_SIGMAS * sigma)
    x, rep = _solve_stage(objective, x, rth.ROBUST_LOSS, f_scale, jacobian, lsmr_tol, max_nfev)
    stages.append(rep)
    converged = rep.status > 0
    r_px = objective.residuals(x)[: objective.n_pixel_residuals]
    sigma = robust_sigma(r_px)
    inlier_all = ~_outliers(r_px, sigma)
    inlier_left = inlier_all[:n_left]
    if inlier_right is not None:
        inlier_right = inlier_all[n_left:]
    if inlier_all.all() or not converged:
        return _outcome(objective, x, stages, data, inlier_left, sigma, converged, inlier_right)

    state = unpack(x, objective.layout, ref)
    data_in, state_in, kept, inlier_left, inlier_right = _drop_outliers(
        data, state, inlier_left, inlier_right
    )
    ref2 = make_reference(state_in, model)
    objective2 = Objective(data_in, model, ref2)
    x2, rep = _solve_stage(
        objective2,
        pack(state_in, objective2.layout, ref2),
        "linear",
        1.0,
        jacobian,
        lsmr_tol,
        max_nfev,
    )
    stages.append(rep)
    sigma = robust_sigma(objective2.residuals(x2)[: objective2.n_pixel_residuals])
    out = _outcome(
        objective2, x2, stages, data_in, inlier_left, sigma, rep.status > 0, inlier_right
    )
    out.point_index = kept
    if state.points_base is not None and out.state.points_base is not None:
        points_all = state.points_base.copy()
        points_all[kept] = out.state.points_base
        out.points_all = points_all
    return out


def _drop_outliers(
    data: BAData, state: BAState, inlier_left: np.ndarray, inlier_right: np.ndarray | None
):
    """The data without the mismatched observations, and without the scene points
    left with fewer than two inlier observations (their 3x3 information block
    would be singular). Returns the reduced data and state, the kept points'
    original indices, and the inlier masks (the dropped points' observations
    cleared)."""
    kept = np.arange(data.n_points)
    if data.target_points is None:
        counts = np.bincount(data.left.point[inlier_left], minlength=data.n_points)
        if data.right is not None and inlier_right is not None:
            counts += np.bincount(data.right.point[inlier_right], minlength=data.n_points)
        keep_point = counts >= rth.MIN_VIEWS_PER_POINT
        kept = np.flatnonzero(keep_point)
        inlier_left = inlier_left & keep_point[data.left.point]
        if data.right is not None and inlier_right is not None:
            inlier_right = inlier_right & keep_point[data.right.point]
    new_index = np.full(data.n_points, -1)
    new_index[kept] = np.arange(len(kept))

    def reduce(obs: Observed, mask: np.ndarray) -> Observed:
        sub = obs.subset(mask)
        return Observed(sub.uv, sub.view, new_index[sub.point])

    data_in = replace(
        data,
        left=reduce(data.left, inlier_left),
        right=None
        if data.right is None or inlier_right is None
        else reduce(data.right, inlier_right),
        n_points=len(kept) if data.target_points is None else data.n_points,
    )
    state_in = state
    if state.points_base is not None:
        state_in = replace(state, points_base=state.points_base[kept])
    return data_in, state_in, kept, inlier_left, inlier_right


def _outcome(
    objective: Objective,
    x: np.ndarray,
    stages: list[StageReport],
    data: BAData,
    inlier_left: np.ndarray,
    sigma: float,
    converged: bool,
    inlier_right: np.ndarray | None = None,
) -> BAOutcome:
    state = unpack(x, objective.layout, objective.ref)
    n_points = data.n_points
    return BAOutcome(
        state,
        x,
        objective,
        converged,
        stages,
        inlier_left,
        inlier_right,
        sigma,
        objective.data,
        np.arange(n_points),
        state.points_base,
    )


# --------------------------------------------------------------------------- uncertainty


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

    def std(self, name: str) -> float:
        """1-sigma of one parameter; NaN (``null`` in JSON) when unavailable."""
        i = self.names.index(name)
        v = float(self.covariance[i, i])
        return float(np.sqrt(max(v, 0.0))) if np.isfinite(v) else float("nan")

    def block(self, names: list[str]) -> np.ndarray:
        idx = [self.names.index(n) for n in names]
        return self.covariance[np.ix_(idx, idx)]


def _invert_point_blocks(blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


def information_reduced(J: sp.csr_matrix, point_mask: np.ndarray):
    """``J^T J`` with the scene points eliminated (Schur complement).

    Returns the reduced information ``S`` of the non-point parameters, and what
    is needed for the points' marginals: ``H_gp`` (dense, g x 3k), the
    inverted 3x3 point blocks ``(k, 3, 3)`` and the mask of undetermined
    points ``(k,)`` (the last three ``None`` without points). Never raises on
    a degenerate point block (:func:`_invert_point_blocks`); ``S`` may then
    be ill-conditioned or, from a diverged fit, not finite.
    """
    H = (J.T @ J).tocsr()
    g_idx = np.flatnonzero(~point_mask)
    p_idx = np.flatnonzero(point_mask)
    H_gg = H[g_idx][:, g_idx].toarray()
    if len(p_idx) == 0:
        return H_gg, None, None, None
    H_gp = H[g_idx][:, p_idx].toarray()
    H_pp = H[p_idx][:, p_idx].tocsr()
    k = len(p_idx) // 3
    blocks = np.empty((k, 3, 3))
    for a in range(3):
        for c in range(3):
            # entry (3j + a, 3j + c) sits at index 3j + min(a, c) of diagonal c - a
            blocks[:, a, c] = H_pp.diagonal(c - a)[min(a, c) :: 3][:k]
    C_inv, undetermined = _invert_point_blocks(blocks)
    with np.errstate(all="ignore"):
        HC = np.einsum("gkb,kbc->gkc", H_gp.reshape(len(g_idx), k, 3), C_inv)
        S = H_gg - HC.reshape(len(g_idx), -1) @ H_gp.T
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


def estimate_uncertainty(outcome: BAOutcome, sigma_px: float | None = None) -> Uncertainty:
    """Covariance ``sigma^2 (J^T J)^-1`` at the solution.

    ``sigma^2`` is the residual variance (RSS over the degrees of freedom)
    unless ``sigma_px`` is given (the Cramer-Rao bound at a known noise).
    Never raises: an information matrix that is not finite or not positive on
    its diagonal (:func:`information_problem`), or singular, gives a NaN
    covariance (``null`` sigmas in the result) with ``unavailable`` saying
    why, and an infinite condition; undetermined points get an infinite sigma.
    """
    obj = outcome.objective
    J = obj.jacobian(outcome.x)
    r = obj.residuals(outcome.x)
    mask = obj.layout.is_point_column()
    S, H_gp, C_inv, undetermined = information_reduced(J, mask)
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
    cov = sigma**2 * S_inv
    point_sigma = None
    if H_gp is not None and C_inv is not None and undetermined is not None:
        k = len(C_inv)
        with np.errstate(all="ignore"):
            B = np.einsum("kab,gkb->kag", C_inv, H_gp.reshape(len(names), k, 3))  # C^-1 H_pg
            extra = np.einsum("kag,gh,kbh->kab", B, S_inv, B)
            point_cov = sigma**2 * (C_inv + extra)
            point_sigma = np.sqrt(np.clip(np.trace(point_cov, axis1=1, axis2=2), 0, None))
        point_sigma[undetermined] = np.inf
    return Uncertainty(names, cov, sigma, dof, cond, weakest, point_sigma, unavailable)


# --------------------------------------------------------------------------- from observations


@dataclass(frozen=True)
class Problem:
    """Observations flattened for the bundle adjustment, with their track ids."""

    data: BAData
    track_ids: list[str]  # scene point index -> track id
    dropped_tracks: list[str]  # seen in fewer than MIN_VIEWS_PER_POINT views


def flatten_observations(obs: Observations, track_ids: list[str] | None = None) -> Problem:
    """All tracks seen in at least two views (left camera; the right too for stereo)."""
    counts: dict[str, int] = {}
    for view in obs.views:
        for tid in view.points:
            counts[tid] = counts.get(tid, 0) + 1
    ids = obs.track_ids if track_ids is None else track_ids
    keep = [t for t in ids if counts.get(t, 0) >= rth.MIN_VIEWS_PER_POINT]
    dropped = [t for t in ids if counts.get(t, 0) < rth.MIN_VIEWS_PER_POINT]
    index = {t: j for j, t in enumerate(keep)}

    def observed(right: bool) -> Observed:
        uv, vi, pj = [], [], []
        for i, view in enumerate(obs.views):
            pts = (view.points_right or {}) if right else view.points
            for tid, p in pts.items():
                if tid in index:
                    uv.append(p)
                    vi.append(i)
                    pj.append(index[tid])
        return Observed(
            np.array(uv, dtype=float).reshape(-1, 2),
            np.array(vi, dtype=int),
            np.array(pj, dtype=int),
        )

    right = observed(True) if obs.rig == "stereo" else None
    data = BAData(observed(False), obs.T_base_tcp_all(), len(keep), right)
    return Problem(data, keep, dropped)


def tracked_points(obs: Observed, n_points: int) -> TrackedPoints:
    return TrackedPoints(obs.uv, obs.view, obs.point, n_points)


def initial_from_affine(
    sol: AffineSolution,
    complete_ids: list[str],
    problem: Problem,
    image_size: tuple[int, int],
    depth_m: float,
    reference_view: int = 0,
) -> BAState:
    """Initial values from seed 000's closed form (SEED_NOTES.md, "Refinement").

    ``R_camera_tcp`` from the affine solve; ``fx, fy`` the affine magnifications
    times an assumed depth; the principal point at the image centre;
    ``t_camera_tcp`` puts the image of the TCP origin where the affine model
    has it (``n = A t_xy + c``) at the assumed mean depth; the points of the
    affine reconstruction, the other tracks triangulated with that camera.
    ``reference_view``: the view whose TCP frame the closed form's points are
    in (its first view; not 0 when views without points were left out of it).
    """
    assert sol.A is not None and sol.R_camera_tcp is not None
    assert sol.points_tcp1 is not None and sol.n is not None and sol.inliers is not None
    w, h = image_size
    c = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    A = sol.A
    K = camera_matrix(A[0, 0] * depth_m, A[1, 1] * depth_m, c[0], c[1])
    R = sol.R_camera_tcp
    t = np.zeros(3)
    t[:2] = np.linalg.solve(A, sol.n - c)
    t[2] = depth_m - float(np.mean(sol.points_tcp1 @ R[2]))
    T_ct = np.eye(4)
    T_ct[:3, :3], T_ct[:3, 3] = R, t
    data = problem.data
    T_camera_base = camera_poses(data.T_base_tcp, T_ct)
    X, _ = triangulate(tracked_points(data.left, data.n_points), K, None, T_camera_base)
    T_b1 = data.T_base_tcp[reference_view]
    index = {tid: j for j, tid in enumerate(problem.track_ids)}
    inlier_ids = [complete_ids[j] for j in np.flatnonzero(sol.inliers)]
    for tid, p in zip(inlier_ids, sol.points_tcp1, strict=True):
        if tid in index:
            X[index[tid]] = T_b1[:3, :3] @ p + T_b1[:3, 3]
    X[~np.isfinite(X).all(axis=1)] = np.mean(X[np.isfinite(X).all(axis=1)], axis=0)
    return BAState(CameraState(K, np.zeros(5)), R, t, points_base=X)


# --------------------------------------------------------------------------- distortion, verdict

DISTORTION_MODELS: dict[str, tuple[str, ...]] = {
    "none": (),
    "radial": ("k1", "k2"),
    "full": ("k1", "k2", "p1", "p2"),
    "full_k3": ("k1", "k2", "p1", "p2", "k3"),
}
"""Named sets of estimated distortion coefficients; ``auto`` picks among
``refine_thresholds.DISTORTION_AUTO_CANDIDATES`` by the Bayesian information
criterion."""


def pixel_residuals(state: BAState, data: BAData, model: BAModel) -> np.ndarray:
    """Reprojection residuals ``(m, 2)`` of ``state`` on every observation
    (left, then right), robot-pose corrections included."""
    ref = make_reference(state, model)
    obj = Objective(data, model, ref)
    return obj.residuals(pack(state, obj.layout, ref))[: obj.n_pixel_residuals].reshape(-1, 2)


def _with_dist(model: BAModel, terms: tuple[str, ...]) -> BAModel:
    right = None if model.right is None else replace(model.right, dist_terms=terms)
    return replace(model, left=replace(model.left, dist_terms=terms), right=right)


def _inlier_mask(outcome: BAOutcome) -> np.ndarray:
    parts = [outcome.inlier_left]
    if outcome.inlier_right is not None:
        parts.append(outcome.inlier_right)
    return np.concatenate(parts)


def _bic(rss: float, m: int, p: int) -> float:
    rss = max(rss, m * rth.EXACT_RSS_FLOOR_PX**2)
    return float(m * np.log(rss / m) + p * np.log(m))


def fit_model(
    data: BAData,
    model: BAModel,
    initial: BAState,
    distortion: str = "auto",
    robust: bool = True,
    jacobian: JacobianKind = "analytic",
    lsmr_tol: float = rth.LSMR_TOL,
    max_nfev: int = rth.MAX_EVALUATIONS,
) -> tuple[BAOutcome, BAModel, dict[str, Any]]:
    """The bundle adjustment with the distortion model chosen (``distortion``: a
    key of :data:`DISTORTION_MODELS` or ``auto``; not used when the camera is known)."""
    if model.left.fixed_intrinsics:
        out = bundle_adjust(data, model, initial, robust, jacobian, lsmr_tol, max_nfev)
        return out, model, {"model": "given", "selected_by": "known camera"}
    if distortion != "auto":
        if distortion not in DISTORTION_MODELS:
            raise ValueError(
                f"distortion: expected one of {[*DISTORTION_MODELS, 'auto']}, got {distortion!r}"
            )
        model = _with_dist(model, DISTORTION_MODELS[distortion])
        out = bundle_adjust(data, model, initial, robust, jacobian, lsmr_tol, max_nfev)
        return out, model, {"model": distortion, "selected_by": "option"}
    fits: list[tuple[str, BAOutcome, BAModel]] = []
    start = initial
    score: dict[str, float] = {}
    for name in rth.DISTORTION_AUTO_CANDIDATES:
        m = _with_dist(model, DISTORTION_MODELS[name])
        if fits:
            score[name] = predicted_bic_gain(fits[-1][1], m)
            if score[name] <= rth.DISTORTION_BIC_MARGIN:
                break  # the score test says the richer model would not be chosen
        o = bundle_adjust(data, m, start, robust, jacobian, lsmr_tol, max_nfev)
        if not o.converged:
            if not fits:
                return o, m, {"model": name, "selected_by": "auto: the first fit failed"}
            break
        fits.append((name, o, m))
        start = _full_state(o)  # the next, richer model starts from this one
    # compare on the observations every fit keeps, each with all of its parameters
    common = np.logical_and.reduce([_inlier_mask(o) for _, o, _ in fits])
    m_res = 2 * int(common.sum())
    bic, rms = {}, {}
    for name, o, m in fits:
        r = pixel_residuals(_full_state(o), data, m)[common]
        bic[name] = _bic(float(np.sum(r**2)), m_res, o.objective.layout.size)
        rms[name] = float(np.sqrt(np.mean(np.sum(r**2, axis=1)))) if len(r) else None
    best = 0
    for k in range(1, len(fits)):
        if bic[fits[k][0]] < bic[fits[best][0]] - rth.DISTORTION_BIC_MARGIN:
            best = k
    name, o, m = fits[best]
    diag = {"model": name, "selected_by": "auto (BIC)", "bic": bic, "rms_px": rms}
    diag["predicted_bic_gain"] = score
    return o, m, diag


def predicted_bic_gain(previous: BAOutcome, richer: BAModel) -> float:
    """The score (Lagrange multiplier) test for a richer model at the previous
    model's minimum: one Gauss-Newton step's predicted drop of the residual sum
    of squares, ``g^T (J^T J)^-1 g`` with ``g = J^T r`` (the scene points
    eliminated by the Schur complement), turned into the BIC gain
    ``m log(RSS / (RSS - drop)) - (extra parameters) log m``. Positive: the
    richer model is worth fitting."""
    state, data = previous.state, previous.data
    richer = replace(richer, prior_scale_px=previous.objective.model.prior_scale_px)
    ref = make_reference(state, richer)
    obj = Objective(data, richer, ref)
    x = pack(_conform(state, richer), obj.layout, ref)
    J, r = obj.jacobian(x), obj.residuals(x)
    mask = obj.layout.is_point_column()
    S, H_gp, C_inv, _ = information_reduced(J, mask)
    if information_problem(S) is not None:
        return float("inf")  # cannot tell: fit it
    g = J.T @ r
    g_g = g[~mask]
    if H_gp is not None and C_inv is not None:
        k = len(C_inv)
        g_p = np.einsum("kab,kb->ka", C_inv, g[mask].reshape(k, 3)).ravel()
        g_g = g_g - H_gp @ g_p
    try:
        drop = float(g_g @ np.linalg.solve(S, g_g))
    except np.linalg.LinAlgError:
        return float("inf")  # cannot tell: fit it
    if not np.isfinite(drop):
        return float("inf")
    m_res = obj.n_pixel_residuals
    rss = max(float(r @ r), m_res * rth.EXACT_RSS_FLOOR_PX**2)
    drop = min(max(drop, 0.0), rss * (1 - 1e-12))
    extra = obj.layout.size - previous.objective.layout.size
    return float(m_res * np.log(rss / (rss - drop)) - extra * np.log(m_res))


def _full_state(outcome: BAOutcome) -> BAState:
    """The outcome's state with every point of the data it was given (points the
    robust stage dropped keep their last estimate)."""
    if outcome.points_all is None:
        return outcome.state
    return replace(outcome.state, points_base=outcome.points_all)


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


# --------------------------------------------------------------------------- the result document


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
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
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
        },
    }


def _residual_diagnostics(
    outcome: BAOutcome, problem: Problem, full_data: BAData, model: BAModel
) -> dict[str, Any]:
    """Per-view reprojection RMS and the residual vectors, on every observation
    (the excluded mismatches flagged), for the report."""
    r = pixel_residuals(_full_state(outcome), full_data, model)
    inl = _inlier_mask(outcome)
    cams = [("left", full_data.left)]
    if full_data.right is not None:
        cams.append(("right", full_data.right))
    out: dict[str, Any] = {}
    start = 0
    n_total = sum(len(o) for _, o in cams)
    stride = max(1, int(np.ceil(n_total / rth.MAX_REPORTED_RESIDUALS)))
    residual_views = []
    per_view_rms, per_view_count, outliers = [], [], []
    for name, obs in cams:
        rc = r[start : start + len(obs)]
        ic = inl[start : start + len(obs)]
        start += len(obs)
        rms_v, cnt_v = [], []
        for i in range(full_data.n_views):
            sel = (obs.view == i) & ic
            cnt_v.append(int(sel.sum()))
            rms_v.append(
                float(np.sqrt(np.mean(np.sum(rc[sel] ** 2, axis=1)))) if sel.any() else None
            )
            idx = np.flatnonzero(obs.view == i)[::stride]
            residual_views.append(
                {
                    "camera": name,
                    "view": i,
                    "tracks": [problem.track_ids[j] for j in obs.point[idx]],
                    "uv": obs.uv[idx].tolist(),
                    "residual": rc[idx].tolist(),
                    "inlier": ic[idx].tolist(),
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
    warnings = list(warnings or [])
    unc = estimate_uncertainty(outcome)
    verdict, vdiag = assess(outcome, unc)
    state, data = outcome.state, outcome.data
    diag = dict(diagnostics)
    diag.update(vdiag)
    diag["views"] = data.n_views
    diag["tracks"] = len(problem.track_ids) + len(problem.dropped_tracks)
    diag["dropped_single_view_tracks"] = problem.dropped_tracks
    diag["refinement"] = [s.__dict__ for s in outcome.stages]
    diag["uncertainty_unavailable"] = unc.unavailable
    if unc.unavailable is not None:
        warnings.append("uncertainty_unavailable")
    diag["residual_sigma_px"] = unc.sigma_px
    diag["robust_sigma_px"] = outcome.robust_sigma_px
    diag["degrees_of_freedom"] = unc.dof
    diag.update(_residual_diagnostics(outcome, problem, problem.data, model))
    diag["robot_pose"] = _pose_diagnostics(outcome, model)
    diag["tcp_poses"] = [list(v.tcp_pose) for v in obs.views if v.tcp_pose is not None]
    diag["camera_poses_base"] = [matrix_to_pose(T) for T in state.T_base_camera(data)]
    diag["parameter_sigma"] = {
        n: float(np.sqrt(max(unc.covariance[i, i], 0.0)))
        for i, n in enumerate(unc.names)
        if not n.startswith("pose[")
    }
    point_ids = [problem.track_ids[j] for j in outcome.point_index]
    if data.target_points is None:
        kept = set(point_ids)
        diag["excluded_tracks"] = [
            {"track": t, "reason": "fewer than 2 inlier observations"}
            for t in problem.track_ids
            if t not in kept
        ]
    if unc.point_sigma_m is not None:
        diag["point_sigma_m"] = dict(zip(point_ids, unc.point_sigma_m.tolist(), strict=True))
    intrinsics = _camera_description(state.camera, model.left, unc, "", obs.image_size)
    if state.right is not None and model.right is not None:
        intrinsics["right"] = _camera_description(
            state.right, model.right, unc, "right.", obs.image_size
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
    T_tcp1_base = np.linalg.inv(data.T_base_tcp[0])
    X = state.scene_points_base(data)
    X_tcp1 = X @ T_tcp1_base[:3, :3].T + T_tcp1_base[:3, 3]
    points = {tid: p.tolist() for tid, p in zip(point_ids, X_tcp1, strict=True)}
    if diag["outliers"]:
        warnings.append("mismatches_excluded")
    if diag["robot_pose"].get("modelled") and (
        diag["robot_pose"]["correction_rms_deg"] > 3 * diag["robot_pose"]["prior_sigma_deg"]
        or diag["robot_pose"]["correction_rms_mm"] > 3 * diag["robot_pose"]["prior_sigma_mm"]
    ):
        warnings.append("robot_poses_inconsistent")
    return make_result(
        method,
        verdict,
        warnings,
        diag,
        intrinsics=to_jsonable(intrinsics),
        hand_eye=to_jsonable(hand_eye),
        points_tcp=points,
        **extra,
    )


# --------------------------------------------------------------------------- the method


def camera_spec(obs: Observations, right: bool = False) -> CameraSpec:
    """What the priors allow to estimate: skew unless ``zero_skew``; fy tied to
    fx when the aspect ratio is given."""
    p = obs.priors
    aspect = p.aspect_ratio_right if right else p.aspect_ratio
    return CameraSpec(estimate_skew=not p.zero_skew, aspect_ratio=aspect)


def pose_prior(robot_pose_sigma: tuple[float, float] | str | None) -> tuple[float, float] | None:
    """``(rad, m)`` from ``(deg, mm)``; ``"default"`` uses the named defaults; ``None``
    or ``"exact"`` treats the reported robot poses as exact."""
    if robot_pose_sigma is None or robot_pose_sigma == "exact":
        return None
    if robot_pose_sigma == "default":
        robot_pose_sigma = (rth.ROBOT_POSE_SIGMA_DEG, rth.ROBOT_POSE_SIGMA_MM)
    if isinstance(robot_pose_sigma, str):
        raise ValueError(
            f"robot_pose_sigma: expected 'exact', 'default' or (deg, mm), got {robot_pose_sigma!r}"
        )
    deg, mm = robot_pose_sigma
    if not (deg > 0 and mm > 0):
        raise ValueError(f"robot_pose_sigma: expected two positive numbers, got {robot_pose_sigma}")
    return float(np.radians(deg)), float(mm) / 1000.0


def _refusal(
    method: str, verdict: str, diag: dict[str, Any], warnings: list[str] | None = None
) -> dict[str, Any]:
    return make_result(method, verdict, warnings or [], diag)


def exclude_collapsed_views(obs: Observations) -> tuple[Observations, list[dict[str, Any]]]:
    """``obs`` with the points of collapsed views removed
    (:func:`solver.initialise.collapsed_view`: every point at one pixel, which no
    camera explains), and the list of what was removed and why.

    The views themselves stay (their robot poses, the view-1 TCP frame of the
    points, the per-view diagnostics keep their indices); only their image
    points go: of both cameras of a stereo rig when either collapses (seed
    001's closed form pairs each left point with its right one).
    """
    views, excluded = [], []
    for i, view in enumerate(obs.views):
        left = collapsed_view(np.array(list(view.points.values()), dtype=float))
        right = None
        if view.points_right:
            right = collapsed_view(np.array(list(view.points_right.values()), dtype=float))
        for camera, why in (("left", left), ("right", right)):
            if why is not None:
                excluded.append({"view": i, "camera": camera, **why})
        if left is not None or right is not None:
            view = replace(view, points={}, points_right={} if obs.rig == "stereo" else None)
        views.append(view)
    if not excluded:
        return obs, []
    return replace(obs, views=tuple(views)), excluded


def initial_state(
    obs: Observations,
    problem: Problem,
    init: str,
    depth_m: float,
    eq10: Eq10Form = "substituted",
) -> tuple[BAState | None, str, dict[str, Any]]:
    """Initial values: seed 000's closed form, or :mod:`solver.initialise` where it
    refuses (or when asked for); ``(state, verdict, diagnostics)``."""
    data = problem.data
    diag: dict[str, Any] = {}
    if init in ("auto", "affine"):
        # the closed form on the views that have points (excluded views have none)
        used = [i for i, v in enumerate(obs.views) if v.points]
        ids, uv = complete_tracks([obs.views[i] for i in used])
        sol = solve_affine_arrays(uv, data.T_base_tcp[used], eq10)
        diag["affine"] = {"verdict": sol.verdict}
        if sol.verdict == "ok":
            diag["method"] = "affine"
            diag["assumed_depth_m"] = depth_m
            state = initial_from_affine(sol, ids, problem, obs.image_size, depth_m, used[0])
            return state, "ok", diag
        if init == "affine":
            diag["affine"].update(sol.diagnostics)
            return None, sol.verdict, diag
    elif init != "initialise":
        raise ValueError(f"init: expected 'auto', 'affine' or 'initialise', got {init!r}")
    ini = initialise(tracked_points(data.left, data.n_points), data.T_base_tcp, obs.image_size)
    diag["method"] = "initialise"
    diag["initialise"] = ini.diagnostics
    if ini.verdict != "ok":
        return None, ini.verdict, diag
    assert ini.K is not None and ini.R_camera_tcp is not None and ini.t_camera_tcp is not None
    state = BAState(
        CameraState(ini.K, np.zeros(5)), ini.R_camera_tcp, ini.t_camera_tcp, ini.points_base
    )
    return state, "ok", diag


def initial_state_stereo(
    obs: Observations, problem: Problem, **stereo_options: Any
) -> tuple[BAState | None, str, dict[str, Any]]:
    """Initial values for a stereo rig on a robot: ``K`` and ``K'`` from seed 001's
    closed form (a nominal-focal grid where it fails), then each camera's
    hand-eye transform by :func:`solver.initialise.initialise` with that ``K``;
    ``T_right_left = T_right_tcp T_left_tcp^-1``; the points from the left camera."""
    data = problem.data
    assert data.right is not None
    closed = solve_stereo(obs, **stereo_options)
    diag: dict[str, Any] = {"method": "stereo+initialise", "stereo": {"verdict": closed["verdict"]}}
    Ks: dict[str, np.ndarray | None] = {"left": None, "right": None}
    if closed["verdict"] == "ok":
        for cam in Ks:
            Ks[cam] = np.array(closed["intrinsics"][cam]["K"], dtype=float)
    inits = {}
    for cam, observed in (("left", data.left), ("right", data.right)):
        tracked = tracked_points(observed, data.n_points)
        ini = initialise(tracked, data.T_base_tcp, obs.image_size, K=Ks[cam])
        if ini.verdict != "ok" and Ks[cam] is not None:
            ini = initialise(tracked, data.T_base_tcp, obs.image_size)
        diag[cam] = {k: v for k, v in ini.diagnostics.items() if k != "candidates"}
        if ini.verdict != "ok":
            return None, ini.verdict, diag
        inits[cam] = ini
    L, R = inits["left"], inits["right"]
    assert L.K is not None and L.R_camera_tcp is not None and L.t_camera_tcp is not None
    assert R.K is not None and R.R_camera_tcp is not None and R.t_camera_tcp is not None
    assert L.points_base is not None
    R_rl = R.R_camera_tcp @ L.R_camera_tcp.T
    t_rl = R.t_camera_tcp - R_rl @ L.t_camera_tcp
    X = L.points_base.copy()
    bad = ~np.isfinite(X).all(axis=1)
    X[bad] = np.mean(X[~bad], axis=0)
    state = BAState(
        CameraState(L.K, np.zeros(5)),
        L.R_camera_tcp,
        L.t_camera_tcp,
        X,
        right=CameraState(R.K, np.zeros(5)),
        R_right_left=R_rl,
        t_right_left=t_rl,
    )
    return state, "ok", diag


def solve_refine(
    obs: Observations,
    init: str = "auto",
    distortion: str = "auto",
    robot_pose_sigma: tuple[float, float] | str | None = "default",
    depth_m: float = 0.5,
    robust: bool = True,
    jacobian: JacobianKind = "analytic",
    lsmr_tol: float = rth.LSMR_TOL,
    eq10: Eq10Form = "substituted",
    method_name: str = "refine",
    max_nfev: int = rth.MAX_EVALUATIONS,
    **stereo_options: Any,
) -> dict[str, Any]:
    """Closed form, then the bundle adjustment; a ``motioncal.result/1`` document.

    ``init``: ``auto`` (seed 000's closed form, :mod:`solver.initialise` where it
    refuses), ``affine`` or ``initialise``. ``distortion``: a key of
    :data:`DISTORTION_MODELS` or ``auto``. ``robot_pose_sigma``: ``"default"``
    (per-view pose corrections with a Gaussian prior of the UR-level sigmas of
    :mod:`solver.refine_thresholds`), ``(deg, mm)`` for other sigmas, or
    ``None`` / ``"exact"`` to take the reported poses as exact. ``depth_m``: the
    assumed scene depth that turns the affine magnification into a focal length;
    ``eq10`` the form of seed 000's eq. (10) in the affine initialisation. A
    stereo rig (with robot poses) starts from seed 001's closed form,
    ``stereo_options`` (``formula``, ``F``) passed to it.
    ``max_nfev``: evaluations per optimisation stage.
    """
    if stereo_options and obs.rig != "stereo":
        raise ValueError(f"unknown option(s) for a mono rig: {sorted(stereo_options)}")
    missing = [i for i, v in enumerate(obs.views) if v.tcp_pose is None]
    if missing:
        diag0 = {"missing": f"views{missing[:5]}.tcp_pose (the refinement needs the robot poses)"}
        return _refusal(method_name, "missing_prior", diag0)
    obs, excluded = exclude_collapsed_views(obs)
    warnings = ["views_excluded"] if excluded else []
    problem = flatten_observations(obs)
    data = problem.data
    diag: dict[str, Any] = {
        "views": data.n_views,
        "points": data.n_points,
        "excluded_views": excluded,
        "tcp_poses": [list(v.tcp_pose) for v in obs.views if v.tcp_pose is not None],
    }
    seen = len(np.unique(data.left.view))
    diag["views_with_points"] = seen
    if seen < rth.MIN_VIEWS_REFINE:
        return _refusal(method_name, "insufficient_views", diag, warnings)
    if data.n_points < rth.MIN_POINTS_REFINE:
        return _refusal(method_name, "insufficient_points", diag, warnings)
    if obs.rig == "stereo":
        state, verdict, idiag = initial_state_stereo(obs, problem, **stereo_options)
    else:
        state, verdict, idiag = initial_state(obs, problem, init, depth_m, eq10)
    diag["initialisation"] = idiag
    if state is None:
        return _refusal(method_name, verdict, diag, warnings)
    right = camera_spec(obs, right=True) if obs.rig == "stereo" else None
    model = BAModel(camera_spec(obs), right, pose_prior(robot_pose_sigma))
    outcome, model, ddiag = fit_model(
        data, model, state, distortion, robust, jacobian, lsmr_tol, max_nfev
    )
    diag["distortion_selection"] = ddiag
    return refinement_result(method_name, obs, problem, outcome, model, diag, warnings)

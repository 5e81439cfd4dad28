"""The pinhole camera with OpenCV's distortion, and its derivatives, in numpy.

The model the perspective refinement (:mod:`solver.refine`) fits. It is
OpenCV's (``cv2.projectPoints`` with ``k1, k2, p1, p2, k3``), written out here
so that its Jacobian is analytic; the simulator projects with OpenCV itself,
which checks this code independently.

For a camera-frame point ``x_camera = (x, y, z)``:

- normalised coordinates ``xn = x / z``, ``yn = y / z``, ``r2 = xn^2 + yn^2``;
- radial factor ``1 + k1 r2 + k2 r2^2 + k3 r2^3``;
- ``xd = xn radial + 2 p1 xn yn + p2 (r2 + 2 xn^2)``,
  ``yd = yn radial + p1 (r2 + 2 yn^2) + 2 p2 xn yn``;
- pixels ``u = fx xd + s yd + cx``, ``v = fy yd + cy`` (``K = [[fx, s, cx],
  [0, fy, cy], [0, 0, 1]]``, OpenCV's upper-triangular ``K``).

Image ``v`` points down (docs/conventions.md). The rotation derivative
:func:`rotation_derivatives` is the closed form of Gallego and Yezzi, "A
compact formula for the derivative of a 3-D rotation in exponential
coordinates" (J. Math. Imaging Vis., 2015), eq. (9); rotations themselves are
built with ``scipy.spatial.transform``.

Beside it, seed 000's exact affine camera (:class:`AffineCamera`, section 2),
which the planner predicts with and the simulator observes through.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

DIST_TERMS = ("k1", "k2", "p1", "p2", "k3")
"""OpenCV's first five distortion coefficients, in OpenCV's order."""

INTRINSIC_TERMS = ("fx", "fy", "cx", "cy", "skew")


@dataclass(frozen=True)
class Projection:
    """Pixels and first derivatives of a batch of projections.

    ``uv`` ``(k, 2)``; ``d_x`` ``(k, 2, 3)`` with respect to ``x_camera``;
    ``d_intrinsics`` ``(k, 2, 5)`` with respect to ``(fx, fy, cx, cy, skew)``;
    ``d_dist`` ``(k, 2, 5)`` with respect to ``(k1, k2, p1, p2, k3)``.
    """

    uv: np.ndarray
    d_x: np.ndarray
    d_intrinsics: np.ndarray
    d_dist: np.ndarray


def camera_matrix(fx: float, fy: float, cx: float, cy: float, skew: float = 0.0) -> np.ndarray:
    """OpenCV's ``K`` from its five entries."""
    return np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _distort(xn: np.ndarray, yn: np.ndarray, dist: np.ndarray):
    """``(xd, yd, r2, radial)``; the terms of zero coefficients left out (the same
    values for finite points: each of them adds an exact zero)."""
    k1, k2, p1, p2, k3 = dist
    r2 = xn * xn + yn * yn
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3)) if k3 else 1.0 + r2 * (k1 + r2 * k2)
    if not (p1 or p2):
        return xn * radial, yn * radial, r2, radial
    xd = xn * radial + 2.0 * p1 * xn * yn + p2 * (r2 + 2.0 * xn * xn)
    yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xn * yn
    return xd, yd, r2, radial


def full_dist(dist: np.ndarray | list[float] | None) -> np.ndarray:
    """Distortion padded with zeros to OpenCV's five ``(k1, k2, p1, p2, k3)``."""
    out = np.zeros(5)
    if dist is not None:
        d = np.asarray(dist, dtype=float).ravel()[:5]
        out[: len(d)] = d
    return out


def project(x_camera: np.ndarray, K: np.ndarray, dist: np.ndarray | None = None) -> np.ndarray:
    """Pixels ``(k, 2)`` of camera-frame points ``(k, 3)`` (the model above)."""
    x_camera = np.asarray(x_camera, dtype=float)
    iz = 1.0 / x_camera[:, 2]  # as project_columns: the same pixels to the bit
    xd, yd, _, _ = _distort(x_camera[:, 0] * iz, x_camera[:, 1] * iz, full_dist(dist))
    return np.column_stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]])


@dataclass(frozen=True)
class ProjectionColumns:
    """Pixels and first derivatives of a batch of projections, column-major: each
    derivative's ``2k`` values contiguous (every ``u`` row, then every ``v`` row).

    ``uv`` ``(k, 2)``; ``d_x`` ``(3, 2, k)`` with respect to ``x_camera``; ``xd``,
    ``yd`` ``(k,)`` the distorted normalised coordinates (the intrinsics' derivatives:
    ``du/dfx = xd``, ``du/dskew = dv/dfy = yd``, ``du/dcx = dv/dcy = 1``); ``d_dist``
    ``(t, 2, k)`` with respect to the requested distortion terms only.
    """

    uv: np.ndarray
    d_x: np.ndarray
    xd: np.ndarray
    yd: np.ndarray
    d_dist: np.ndarray


def project_columns(
    x_camera: np.ndarray,
    K: np.ndarray,
    dist: np.ndarray | None = None,
    dist_terms: tuple[str, ...] = DIST_TERMS,
    out_dist: np.ndarray | None = None,
) -> ProjectionColumns:
    """Pixels of camera-frame points and the analytic derivatives (see module text),
    column-major; the distortion derivatives only by ``dist_terms`` (written into
    ``out_dist`` ``(len(dist_terms), 2, k)`` when given)."""
    x, y, z = x_camera[:, 0], x_camera[:, 1], x_camera[:, 2]
    k1, k2, p1, p2, k3 = d = full_dist(dist)
    fx, s, fy = K[0, 0], K[0, 1], K[1, 1]
    iz = 1.0 / z
    xn, yn = x * iz, y * iz
    xd, yd, r2, radial = _distort(xn, yn, d)
    uv = np.column_stack([fx * xd + s * yd + K[0, 2], fy * yd + K[1, 2]])

    # d(xd, yd) / d(xn, yn)
    D = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
    if p1 or p2:
        dxd_dxn = radial + 2.0 * D * xn * xn + 2.0 * p1 * yn + 6.0 * p2 * xn
        cross = 2.0 * D * xn * yn + 2.0 * p1 * xn + 2.0 * p2 * yn
        dyd_dyn = radial + 2.0 * D * yn * yn + 6.0 * p1 * yn + 2.0 * p2 * xn
    else:  # the same values without the tangential terms' exact zeros
        dxd_dxn = radial + 2.0 * D * xn * xn
        cross = 2.0 * D * xn * yn
        dyd_dyn = radial + 2.0 * D * yn * yn
    # d(u, v) / d(xn, yn) = [[fx, s], [0, fy]] @ d(xd, yd) / d(xn, yn)
    if s:
        du_dxn = fx * dxd_dxn + s * cross
        du_dyn = fx * cross + s * dyd_dyn
    else:  # no skew: the same values without its exact zeros
        du_dxn, du_dyn = fx * dxd_dxn, fx * cross
    dv_dxn = fy * cross
    dv_dyn = fy * dyd_dyn
    d_x = np.empty((3, 2, len(z)))
    np.multiply(du_dxn, iz, out=d_x[0, 0])
    np.multiply(du_dyn, iz, out=d_x[1, 0])
    np.multiply(-(du_dxn * xn + du_dyn * yn), iz, out=d_x[2, 0])
    np.multiply(dv_dxn, iz, out=d_x[0, 1])
    np.multiply(dv_dyn, iz, out=d_x[1, 1])
    np.multiply(-(dv_dxn * xn + dv_dyn * yn), iz, out=d_x[2, 1])

    # d(xd, yd) / d(k1, k2, p1, p2, k3), then through [[fx, s], [0, fy]]
    d_dist = np.empty((len(dist_terms), 2, len(z))) if out_dist is None else out_dist
    for t, term in enumerate(dist_terms):
        dxd, dyd = _dist_derivative(term, xn, yn, r2)
        if s:
            np.add(fx * dxd, s * dyd, out=d_dist[t, 0])
        else:
            np.multiply(fx, dxd, out=d_dist[t, 0])
        np.multiply(fy, dyd, out=d_dist[t, 1])
    return ProjectionColumns(uv, d_x, xd, yd, d_dist)


def _dist_derivative(term: str, xn: np.ndarray, yn: np.ndarray, r2: np.ndarray):
    """``(d xd / d term, d yd / d term)`` for one of :data:`DIST_TERMS`."""
    if term == "k1":
        return xn * r2, yn * r2
    if term == "k2":
        return xn * r2 * r2, yn * r2 * r2
    if term == "p1":
        xy = 2.0 * xn * yn
        return xy, r2 + 2.0 * yn * yn
    if term == "p2":
        return r2 + 2.0 * xn * xn, 2.0 * xn * yn
    if term == "k3":
        r6 = r2**3
        return xn * r6, yn * r6
    raise ValueError(f"unknown distortion term {term!r}")


def project_with_jacobians(
    x_camera: np.ndarray, K: np.ndarray, dist: np.ndarray | None = None
) -> Projection:
    """Pixels of camera-frame points and the analytic derivatives (see module text),
    row-major (:func:`project_columns`, transposed)."""
    cols = project_columns(x_camera, K, dist)
    k = len(cols.uv)
    d_intr = np.zeros((k, 2, 5))
    d_intr[:, 0, 0] = cols.xd
    d_intr[:, 1, 1] = cols.yd
    d_intr[:, 0, 2] = 1.0
    d_intr[:, 1, 3] = 1.0
    d_intr[:, 0, 4] = cols.yd
    return Projection(cols.uv, cols.d_x.transpose(2, 1, 0), d_intr, cols.d_dist.transpose(2, 1, 0))


def rotation_derivatives(rotvec: np.ndarray) -> np.ndarray:
    """``dR / d rotvec_k`` for ``R = exp([rotvec]_x)``, shape ``(3, 3, 3)`` (index k first).

    Gallego and Yezzi (2015), eq. (9):
    ``dR/dv_k = (v_k [v]_x + [v x ((I - R) e_k)]_x) R / |v|^2``; at ``v = 0``
    it is ``[e_k]_x``.
    """
    v = np.asarray(rotvec, dtype=float)
    theta2 = float(v @ v)
    if theta2 < 1e-24:
        return np.stack([_skew(e) for e in np.eye(3)])
    R = Rotation.from_rotvec(v).as_matrix()
    out = np.empty((3, 3, 3))
    vx = _skew(v)
    cross = vx @ (np.eye(3) - R)  # column k: v x ((I - R) e_k), without np.cross's overhead
    for k in range(3):
        out[k] = (v[k] * vx + _skew(cross[:, k])) @ R / theta2
    return out


def rotation_derivatives_batch(rotvecs: np.ndarray) -> np.ndarray:
    """:func:`rotation_derivatives` for a stack ``(n, 3)``: shape ``(n, 3, 3, 3)``
    (the same formula, vectorised over the stack)."""
    v = np.asarray(rotvecs, dtype=float).reshape(-1, 3)
    n = len(v)
    theta2 = np.einsum("na,na->n", v, v)
    small = theta2 < 1e-24
    out = np.broadcast_to(_skew_stack(np.eye(3)), (n, 3, 3, 3)).copy()  # [e_k]_x
    if small.all():
        return out
    vb, t2 = v[~small], theta2[~small]
    R = Rotation.from_rotvec(vb).as_matrix()  # (b, 3, 3)
    I_minus_R = np.eye(3) - R
    u = np.cross(vb[:, None, :], I_minus_R.transpose(0, 2, 1))  # (b, k, 3): v x ((I - R) e_k)
    vx = _skew_stack(vb)  # (b, 3, 3)
    M = vb[:, :, None, None] * vx[:, None] + _skew_stack(u.reshape(-1, 3)).reshape(-1, 3, 3, 3)
    out[~small] = np.matmul(M, R[:, None]) / t2[:, None, None, None]
    return out


def _skew_stack(v: np.ndarray) -> np.ndarray:
    """:func:`_skew` of each row of ``v`` ``(n, 3)``: ``(n, 3, 3)``."""
    out = np.zeros((len(v), 3, 3))
    out[:, 0, 1], out[:, 0, 2], out[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    out[:, 1, 0], out[:, 2, 0], out[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return out


def _skew(v: np.ndarray) -> np.ndarray:
    """``[v]_x``, the cross-product matrix: ``[v]_x w = v x w``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@dataclass(frozen=True)
class AffineCamera:
    """An exact affine camera in the camera frame: ``p = A @ x_camera[:2] + p0``.

    ``A`` is lower triangular (seed 000, eq. (5)) in pixels per metre.
    """

    A: np.ndarray
    p0: np.ndarray

    def project(self, x_camera: np.ndarray) -> np.ndarray:
        """Image points ``(k, 2)`` of camera-frame points ``(k, 3)``."""
        return x_camera[:, :2] @ self.A.T + self.p0

"""The collineation H12 and seed 001's closed forms (solver/stereo/collineation.py), exact algebra.

Projective reconstructions are built from the paper's own model: ``M ~ H_PE^-1 M_E``
with ``H_PE = [[K^-1, 0], [a^T, lambda]]`` (Proposition 1, eq. (7)), so that
``H12 = H_PE^-1 D12 H_PE`` (eq. (6)).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from solver.stereo.collineation import (
    eq22_dual_conic,
    eq25_dual_conic,
    eq25_sigma_printed,
    estimate_collineation,
    intrinsics_from_dual_conic,
    jordan_vectors,
    normalise_collineation,
    rho_decorrelation,
    rho_normalisation,
)


def _K(rng: np.random.Generator) -> np.ndarray:
    a = rng.uniform(1.5, 3.0)  # Hartley-normalised units
    return np.array(
        [
            [a, 0, rng.uniform(-0.2, 0.2)],
            [0, a * rng.uniform(0.9, 1.1), rng.uniform(-0.2, 0.2)],
            [0, 0, 1],
        ]
    )


def _H_PE(rng: np.random.Generator, K: np.ndarray) -> np.ndarray:
    H = np.eye(4)
    H[:3, :3] = np.linalg.inv(K)
    H[3, :3] = rng.normal(size=3)
    H[3, 3] = rng.uniform(0.5, 2.0)
    return H


def _motion(axis: np.ndarray, angle_deg: float, t: np.ndarray) -> np.ndarray:
    D = np.eye(4)
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    D[:3, :3] = Rotation.from_rotvec(axis * np.radians(angle_deg)).as_matrix()
    D[:3, 3] = t
    return D


def _random_motion(rng: np.random.Generator, planar: bool) -> tuple[np.ndarray, np.ndarray]:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    t = rng.normal(size=3) * 0.3
    if planar:
        t -= axis * (axis @ t)
    return _motion(axis, rng.uniform(10, 40), t), axis


def _exact_H(rng, planar: bool, K=None, axis=None):
    K = _K(rng) if K is None else K
    H_PE = _H_PE(rng, K)
    if axis is None:
        D, axis = _random_motion(rng, planar)
    else:
        t = rng.normal(size=3) * 0.3
        if planar:
            t -= axis * (axis @ t) / (axis @ axis)
        D = _motion(axis, 20.0, t)
    return K, normalise_collineation(3.7 * np.linalg.inv(H_PE) @ D @ H_PE), D


@pytest.mark.parametrize("planar", [False, True])
def test_normalised_collineation_has_the_motions_eigenvalues(planar: bool) -> None:
    rng = np.random.default_rng(1)
    for _ in range(5):
        _, H, D = _exact_H(rng, planar)
        assert np.trace(H) == pytest.approx(np.trace(D), abs=1e-12)  # 2 + 2 cos(theta)
        np.testing.assert_allclose(np.abs(np.linalg.eigvals(H)), 1.0, atol=1e-6)
        J = jordan_vectors(H)
        angle = np.degrees(np.arccos((np.trace(D) - 2) / 2))
        assert J.angle_deg == pytest.approx(angle, abs=1e-9)
        c, s = np.cos(np.radians(J.angle_deg)), np.sin(np.radians(J.angle_deg))
        # eq. (17): H u1 = c u1 + s u2, H u2 = -s u1 + c u2; and H u3 = u3
        np.testing.assert_allclose(H @ J.u1, c * J.u1 + s * J.u2, atol=1e-12)
        np.testing.assert_allclose(H @ J.u2, -s * J.u1 + c * J.u2, atol=1e-12)
        np.testing.assert_allclose(H @ J.u3, J.u3, atol=1e-12)
        small = J.singular_values / J.singular_values[0]
        assert small[3] < 1e-14
        assert (small[2] < 1e-14) == planar  # the geometric multiplicity of 1
        if planar:
            np.testing.assert_allclose(H @ J.u4, J.u4, atol=1e-12)


def test_eq22_is_exact_for_general_motions() -> None:
    rng = np.random.default_rng(2)
    for _ in range(10):
        K, H, _ = _exact_H(rng, planar=False)
        J = jordan_vectors(H)
        cf = eq22_dual_conic(J.u1, J.u2, J.u3)
        assert cf.tau > 0 and cf.sigma > 0 and not cf.degenerate
        K_est = intrinsics_from_dual_conic(cf.A)
        np.testing.assert_allclose(K_est, K, rtol=0, atol=1e-12 * K[0, 0])


@pytest.mark.parametrize("planar", [True, False])
def test_eq25_is_exact_for_planar_and_general_motions(planar: bool) -> None:
    rng = np.random.default_rng(3)
    for _ in range(10):
        K, H, _ = _exact_H(rng, planar)
        J = jordan_vectors(H)
        k = K[1, 1] / K[0, 0]
        cf = eq25_dual_conic(J.u1, J.u2, J.u3, J.u4, k)
        assert cf.tau > 0 and cf.sigma > 0 and not cf.degenerate
        np.testing.assert_allclose(intrinsics_from_dual_conic(cf.A), K, atol=1e-11 * K[0, 0])
        A = cf.A / cf.A[2, 2]
        # eq. (24), third constraint as corrected in docs/seed_notes.md ...
        assert k**2 * (A[0, 0] - A[0, 2] ** 2) == pytest.approx(A[1, 1] - A[1, 2] ** 2, rel=1e-10)
        # ... and as printed (A12 for A13) it does not hold
        assert abs(k**2 * (A[0, 0] - A[0, 1] ** 2) - (A[1, 1] - A[1, 2] ** 2)) > 1e-3
        if planar:
            # the paper's own form of sigma, misprint corrected, agrees
            assert eq25_sigma_printed(J.u1, J.u2, J.u3, J.u4, k) == pytest.approx(cf.sigma)


def test_eq25_sigma_as_printed_is_wrong() -> None:
    """docs/seed_notes.md: with m^1 and m^2 as printed in the denominator, sigma is ~100 % off."""
    rng = np.random.default_rng(4)
    K, H, _ = _exact_H(rng, planar=True)
    J = jordan_vectors(H)
    k = K[1, 1] / K[0, 0]
    sigma = eq25_dual_conic(J.u1, J.u2, J.u3, J.u4, k).sigma
    printed = eq25_sigma_printed(J.u1, J.u2, J.u3, J.u4, k, corrected=False)
    assert abs(printed - sigma) > 0.3 * sigma


def test_level_camera_is_fine_for_eq25() -> None:
    """A planar motion about the camera's own y axis (a level rig on the ground): eq. (25)
    stays exact (no 0/0, docs/seed_notes.md) while eq. (22) would be degenerate."""
    rng = np.random.default_rng(5)
    K, H, _ = _exact_H(rng, planar=True, axis=np.array([0.0, 1.0, 0.0]))
    J = jordan_vectors(H)
    cf = eq25_dual_conic(J.u1, J.u2, J.u3, J.u4, K[1, 1] / K[0, 0])
    assert not cf.degenerate
    np.testing.assert_allclose(intrinsics_from_dual_conic(cf.A), K, atol=1e-10 * K[0, 0])


@pytest.mark.parametrize("axis", [[1.0, 0.0, 0.4], [0.0, 1.0, -0.3], [0.0, 1.0, 0.0]])
def test_eq22_flags_an_axis_in_a_camera_coordinate_plane(axis: list[float]) -> None:
    rng = np.random.default_rng(6)
    _, H, _ = _exact_H(rng, planar=False, axis=np.array(axis))
    J = jordan_vectors(H)
    assert eq22_dual_conic(J.u1, J.u2, J.u3).degenerate


def test_intrinsics_from_dual_conic() -> None:
    K = np.array([[900.0, 0.0, 640.0], [0.0, 910.0, 400.0], [0.0, 0.0, 1.0]])
    K_est = intrinsics_from_dual_conic(2.5 * K @ K.T)
    np.testing.assert_allclose(K_est, K, rtol=1e-12)
    assert np.allclose(np.tril(K_est, -1), 0) and K_est[2, 2] == 1
    assert intrinsics_from_dual_conic(np.diag([1.0, -1.0, 1.0])) is None
    assert intrinsics_from_dual_conic(np.full((3, 3), np.nan)) is None


def _reconstructions(rng: np.random.Generator, n: int = 40, coplanar: bool = False):
    """Two exact projective reconstructions of ``n`` points before and after a motion, and
    the frame's right camera."""
    K = _K(rng)
    H_PE = _H_PE(rng, K)
    D, _ = _random_motion(rng, planar=False)
    X = np.column_stack([rng.uniform(-0.4, 0.4, (n, 2)), rng.uniform(0.8, 1.4, n), np.ones(n)])
    if coplanar:
        X[:, 2] = 1.0 + 0.3 * X[:, 0]
    M1 = X @ np.linalg.inv(H_PE).T
    M2 = (X @ D.T) @ np.linalg.inv(H_PE).T
    R = Rotation.from_rotvec([0.0, 0.02, 0.0]).as_matrix()
    P_right_E = K @ np.hstack([R, [[-0.2], [0.0], [0.0]]])
    H_true = normalise_collineation(np.linalg.inv(H_PE) @ D @ H_PE)
    return M1 / M1[:, 2:3], M2 / M2[:, 2:3], P_right_E @ H_PE, H_true


def test_rho_frames_change_only_the_fourth_coordinate() -> None:
    rng = np.random.default_rng(7)
    M1, M2, _, _ = _reconstructions(rng)
    for T in (rho_normalisation(M1, M2), rho_decorrelation(M1, M2)):
        np.testing.assert_array_equal(T[:3], np.eye(4)[:3])
    N = np.concatenate([M1, M2]) @ rho_decorrelation(M1, M2).T
    assert np.sqrt(np.mean(N[:, 3] ** 2)) == pytest.approx(1.0)
    assert abs(np.corrcoef(N[:, 0], N[:, 3])[0, 1]) < 1e-9


@pytest.mark.parametrize("n", [5, 40])
def test_estimate_collineation_is_exact_on_exact_points(n: int) -> None:
    rng = np.random.default_rng(8)
    M1, M2, P_right, H_true = _reconstructions(rng, n)
    col = estimate_collineation(M1, M2, P_right)
    H = np.linalg.inv(col.T) @ col.H @ col.T
    np.testing.assert_allclose(H, H_true, atol=1e-9 * np.abs(H_true).max())
    assert col.inliers.all()


def test_estimate_collineation_drops_mismatched_points() -> None:
    rng = np.random.default_rng(9)
    M1, M2, P_right, H_true = _reconstructions(rng, 40)
    bad = np.zeros(40, bool)
    bad[rng.choice(40, 8, replace=False)] = True
    M2[bad] = M2[np.roll(np.flatnonzero(bad), 1)]  # another point's reconstruction
    col = estimate_collineation(M1, M2, P_right, px_per_unit=300.0)
    np.testing.assert_array_equal(col.inliers, ~bad)
    H = np.linalg.inv(col.T) @ col.H @ col.T
    np.testing.assert_allclose(H, H_true, atol=1e-9 * np.abs(H_true).max())


def test_coplanar_points_leave_the_collineation_undetermined() -> None:
    rng = np.random.default_rng(10)
    M1, M2, P_right, _ = _reconstructions(rng, 40, coplanar=True)
    col = estimate_collineation(M1, M2, P_right, robust=False)
    assert col.system_singular_values[-2] < 1e-12

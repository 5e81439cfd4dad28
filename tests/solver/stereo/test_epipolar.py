"""Epipolar geometry and the canonical frame (solver/stereo/epipolar.py), seed 001 steps 1-2."""

from __future__ import annotations

import numpy as np
import pytest

from sim_backend.stereo_rig import WIDE_BASELINE_M, seed001_scene
from solver.documents.observations import parse_observations
from solver.stereo import stereo_matches
from solver.stereo.epipolar import (
    canonical_frame,
    eight_point,
    epipoles,
    hartley_normalisation,
    polish_fundamental,
    robust_fundamental,
    sampson_distance,
)


def _matches(seed: int, noise_px: float = 0.0, **kwargs):
    rng = np.random.default_rng(seed)
    doc, truth = seed001_scene(rng, "general", WIDE_BASELINE_M, noise_px, **kwargs)
    return stereo_matches(parse_observations(doc)), truth


def _same_up_to_sign(F: np.ndarray, G: np.ndarray) -> float:
    F, G = F / np.linalg.norm(F), G / np.linalg.norm(G)
    return float(min(np.linalg.norm(F - G), np.linalg.norm(F + G)))


def test_hartley_normalisation_centres_and_scales() -> None:
    pts = np.random.default_rng(0).uniform(0, 1000, (30, 2))
    T = hartley_normalisation(pts)
    q = pts @ T[:2, :2].T + T[:2, 2]
    np.testing.assert_allclose(q.mean(axis=0), 0, atol=1e-12)
    assert np.mean(np.linalg.norm(q, axis=1)) == pytest.approx(np.sqrt(2))
    assert T[0, 0] == T[1, 1]  # isotropic: zero skew and the aspect ratio survive


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_eight_point_is_exact_on_exact_matches(seed: int) -> None:
    sm, truth = _matches(seed)
    F, sv = eight_point(sm.x_left, sm.x_right)
    assert _same_up_to_sign(F, truth.rig.fundamental_matrix()) < 1e-11
    assert sv[-1] < 1e-12 and sv[-2] > 1e-4  # one null vector, well separated


def test_epipoles_and_sampson_distance() -> None:
    sm, truth = _matches(3)
    F = truth.rig.fundamental_matrix()
    e_left, e_right = epipoles(F)
    assert np.linalg.norm(F @ e_left) < 1e-15 and np.linalg.norm(F.T @ e_right) < 1e-15
    # the right epipole is the image of the left camera centre in the right camera
    T = truth.rig.T_right_left
    c = truth.rig.right.K @ T[:3, 3]
    assert _same_up_to_sign(e_right, c) < 1e-12
    assert np.max(np.abs(sampson_distance(F, sm.x_left, sm.x_right))) < 1e-9
    # a right point moved by d px perpendicular to its epipolar line is d px away (to first order)
    line = F @ np.array([*sm.x_left[0], 1.0])
    normal = line[:2] / np.linalg.norm(line[:2])
    d = sampson_distance(F, sm.x_left[:1], sm.x_right[:1] + 0.5 * normal)
    assert 0.25 < abs(d[0]) < 0.5  # the error is shared between the two images


def test_robust_fundamental_flags_every_mismatch_and_does_not_move() -> None:
    sm, truth = _matches(4, stereo_mismatch_fraction=0.2)
    bad = {(i, t) for i, t in truth.stereo_mismatches}
    is_bad = np.array([(int(v), t) in bad for v, t in zip(sm.view, sm.track, strict=True)])
    assert 0.1 < is_bad.mean() < 0.3
    est = robust_fundamental(sm.x_left, sm.x_right)
    np.testing.assert_array_equal(est.inliers, ~is_bad)
    assert _same_up_to_sign(est.F, truth.rig.fundamental_matrix()) < 1e-9
    # the plain 8-point algorithm on the same matches is dragged by the mismatches
    F_plain, _ = eight_point(sm.x_left, sm.x_right)
    assert _same_up_to_sign(F_plain, truth.rig.fundamental_matrix()) > 1e-3


def _epipolar_rms(F: np.ndarray, x_left: np.ndarray, x_right: np.ndarray) -> float:
    return float(np.sqrt(np.mean(sampson_distance(F, x_left, x_right) ** 2)))


def test_mismatches_do_not_move_a_noisy_estimate() -> None:
    """With noise, corrupting 15 % of the pairs gives the F of the clean pairs alone."""
    sm, _ = _matches(5, noise_px=0.5)
    rng = np.random.default_rng(9)
    x_right = sm.x_right.copy()
    bad = rng.uniform(size=len(x_right)) < 0.15
    angle = rng.uniform(0, 2 * np.pi, bad.sum())
    x_right[bad] += rng.uniform(10, 60, bad.sum())[:, None] * np.column_stack(
        [np.cos(angle), np.sin(angle)]
    )
    est = robust_fundamental(sm.x_left, x_right)
    assert not np.any(est.inliers & bad)
    clean = robust_fundamental(sm.x_left[~bad], sm.x_right[~bad])
    assert np.sum(est.inliers[~bad] != clean.inliers) <= 2  # borderline clean pairs at most
    # measured on exact matches, the robust F is as good as the clean one (to a small
    # fraction of its own error) and the plain 8-point algorithm on the corrupted matches
    # is far worse
    exact, _ = _matches(5)
    F_plain, _ = eight_point(sm.x_left, x_right)
    err = [_epipolar_rms(F, exact.x_left, exact.x_right) for F in (est.F, clean.F, F_plain)]
    assert err[0] < 0.3  # px, at 0.5 px of noise
    assert abs(err[0] - err[1]) < 0.1 * err[1]
    assert err[2] > 5 * err[0]


def test_polish_keeps_exact_data_and_lowers_sampson_error_on_noise() -> None:
    sm, truth = _matches(6)
    F_true = truth.rig.fundamental_matrix()
    assert _same_up_to_sign(polish_fundamental(F_true, sm.x_left, sm.x_right), F_true) < 1e-12
    sm, _ = _matches(6, noise_px=1.0)
    F_lin, _ = eight_point(sm.x_left, sm.x_right)
    F_pol = polish_fundamental(F_lin, sm.x_left, sm.x_right)
    assert np.linalg.svd(F_pol, compute_uv=False)[2] < 1e-14  # still rank 2
    assert _epipolar_rms(F_pol, sm.x_left, sm.x_right) < _epipolar_rms(F_lin, sm.x_left, sm.x_right)


def test_robust_fundamental_needs_eight_matches() -> None:
    with pytest.raises(ValueError, match="at least 8"):
        robust_fundamental(np.zeros((7, 2)), np.zeros((7, 2)))


def test_coplanar_matches_leave_f_undetermined() -> None:
    """All matches from one view of a plane: the 8-point system has a 3-d null space."""
    rng = np.random.default_rng(7)
    _, truth = seed001_scene(rng, "general", WIDE_BASELINE_M)
    K, Kr, T = truth.rig.left.K, truth.rig.right.K, truth.rig.T_right_left
    X = np.column_stack([rng.uniform(-0.3, 0.3, (40, 2)), np.ones(40)])
    X[:, 2] += 0.3 * X[:, 0]  # a tilted plane in front of the left camera
    xr = X @ T[:3, :3].T + T[:3, 3]
    uv_l = (X @ K.T)[:, :2] / X[:, 2:]
    uv_r = (xr @ Kr.T)[:, :2] / xr[:, 2:]
    _, sv = eight_point(uv_l, uv_r)
    assert sv[-2] < 1e-10


def test_canonical_frame_reconstructs_and_reprojects_exactly() -> None:
    sm, truth = _matches(8)
    F = truth.rig.fundamental_matrix()
    Tl, Tr = hartley_normalisation(sm.x_left), hartley_normalisation(sm.x_right)
    frame = canonical_frame(F, Tl, Tr)
    assert np.linalg.norm(frame.F_n) == pytest.approx(1.0)
    np.testing.assert_allclose(frame.P, np.hstack([np.eye(3), np.zeros((3, 1))]))
    # P' = [[e']x F | e'] is consistent with F: x_right^T F x_left = 0 for every point
    M = frame.reconstruct(sm.x_left, sm.x_right)
    np.testing.assert_allclose(M[:, 2], 1.0)
    for P, T, x in ((frame.P, Tl, sm.x_left), (frame.P_right, Tr, sm.x_right)):
        h = M @ P.T
        back = np.linalg.solve(T, h.T).T
        np.testing.assert_allclose(back[:, :2] / back[:, 2:], x, atol=1e-9)
    # the roles exchanged: F^T, and the same matches reconstruct there too
    swapped = frame.swapped()
    np.testing.assert_allclose(swapped.T_left, Tr)
    assert _same_up_to_sign(swapped.F_n, frame.F_n.T) < 1e-15
    M_r = swapped.reconstruct(sm.x_right, sm.x_left)
    h = M_r @ swapped.P_right.T
    back = np.linalg.solve(Tl, h.T).T
    np.testing.assert_allclose(back[:, :2] / back[:, 2:], sm.x_left, atol=1e-9)

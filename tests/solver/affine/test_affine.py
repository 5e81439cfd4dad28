"""Seed 000's affine method against ground truth from sim_backend.synthetic."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim_backend.synthetic import (
    AffineCamera,
    box_faces_scene,
    look_at,
    orbit_poses,
    planar_scene,
    random_hand_eye,
    seed000_affine_camera,
    seed000_pinhole_camera,
    seed000_scene,
    simulate,
    single_axis_poses,
    translation_poses,
    viewing_poses,
)
from solver.affine import eq9_system, lq_decomposition, solve_affine
from solver.affine import thresholds as th
from solver.documents.observations import parse_observations


def rotation_error_deg(R_est: np.ndarray, R_true: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(R_est @ R_true.T).magnitude()))


def solve_doc(doc: dict, **options) -> dict:
    return solve_affine(parse_observations(doc), **options)


def estimated_points(result: dict, truth) -> tuple[np.ndarray, np.ndarray]:
    ids = list(result["points_tcp"])
    est = np.array([result["points_tcp"][i] for i in ids])
    true = truth.points_tcp1()[[truth.track_ids.index(i) for i in ids]]
    return est, true


# --------------------------------------------------------------------------- building blocks


def test_eq9_vectorisation_is_column_major_kron() -> None:
    rng = np.random.default_rng(3)
    N = rng.normal(size=(3, 2, 3))
    R = np.stack([np.eye(3), *Rotation.random(2, random_state=rng).as_matrix()])
    X = rng.normal(size=(3, 3))
    lhs = eq9_system(N, R) @ X.reshape(9, order="F")
    direct = np.concatenate([(N[0] @ X @ R[i] - N[i] @ X).reshape(6, order="F") for i in (1, 2)])
    np.testing.assert_allclose(lhs, direct, atol=1e-12)


def test_lq_decomposition_is_lower_triangular_with_positive_diagonal() -> None:
    rng = np.random.default_rng(4)
    for _ in range(20):
        R_true = Rotation.random(random_state=rng).as_matrix()
        A_true = np.array(
            [[rng.uniform(500, 3000), 0.0], [rng.normal(0, 300), rng.uniform(500, 3000)]]
        )
        A, R = lq_decomposition(A_true @ R_true[:2])
        np.testing.assert_allclose(A, A_true, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(R, R_true, atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)


# --------------------------------------------------------------------------- exactness


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("skew_b", [0.0, 0.15])
def test_exact_affine_camera_recovers_ground_truth(seed: int, skew_b: float) -> None:
    rng = np.random.default_rng(seed)
    camera = seed000_affine_camera(rng, skew_b=skew_b)
    doc, truth = seed000_scene(rng, camera=camera)
    result = solve_doc(doc)
    assert result["verdict"] == "ok"
    assert (
        rotation_error_deg(np.array(result["hand_eye"]["R_camera_tcp"]), truth.R_camera_tcp) < 1e-8
    )
    est, true = estimated_points(result, truth)
    assert np.abs(est - true).max() < 1e-9
    intr = result["intrinsics"]
    A = camera.A
    np.testing.assert_allclose(
        intr["A"], [[A[0, 0] / A[1, 1], 0.0], [A[1, 0] / A[1, 1], 1.0]], atol=1e-9
    )
    assert intr["k"] == pytest.approx(A[1, 1], rel=1e-9)
    assert intr["aspect_ratio"] == pytest.approx(A[1, 1] / A[0, 0], rel=1e-9)
    assert intr["skew"] == pytest.approx(skew_b, abs=1e-9)
    expected = "paraperspective" if skew_b > th.WEAK_PERSPECTIVE_MAX_SKEW else "weak_perspective"
    assert intr["projection"] == expected
    assert result["warnings"] == []


def test_paper_form_of_eq10_is_exact_on_an_affine_camera() -> None:
    doc, truth = seed000_scene(np.random.default_rng(11))
    result = solve_doc(doc, eq10="paper")
    assert result["verdict"] == "ok" and result["diagnostics"]["eq10_form"] == "paper"
    assert (
        rotation_error_deg(np.array(result["hand_eye"]["R_camera_tcp"]), truth.R_camera_tcp) < 1e-8
    )
    est, true = estimated_points(result, truth)
    assert np.abs(est - true).max() < 1e-9


# --------------------------------------------------------------------------- statistics


def test_monte_carlo_at_half_a_pixel_matches_seed_000() -> None:
    """Seed 000's geometry at 0.5 px: median rotation error about 0.2 deg, points ~0.25 mm."""
    rot, pts, aspect = [], [], []
    for seed in range(30):
        rng = np.random.default_rng(1000 + seed)
        doc, truth = seed000_scene(rng, noise_px=0.5)
        result = solve_doc(doc)
        assert result["verdict"] == "ok"
        rot.append(
            rotation_error_deg(np.array(result["hand_eye"]["R_camera_tcp"]), truth.R_camera_tcp)
        )
        est, true = estimated_points(result, truth)
        pts.append(np.sqrt(np.mean(np.sum((est - true) ** 2, axis=1))))
        A = truth.camera.A
        aspect.append(abs(result["intrinsics"]["aspect_ratio"] / (A[1, 1] / A[0, 0]) - 1))
    assert 0.05 < np.median(rot) < 0.3
    assert np.median(pts) < 0.4e-3
    assert np.median(aspect) < 2e-3


def test_errors_grow_with_noise() -> None:
    medians = []
    for noise in (0.3, 1.0, 2.0):
        errs = []
        for seed in range(15):
            doc, truth = seed000_scene(np.random.default_rng(2000 + seed), noise_px=noise)
            result = solve_doc(doc)
            errs.append(
                rotation_error_deg(np.array(result["hand_eye"]["R_camera_tcp"]), truth.R_camera_tcp)
            )
        medians.append(np.median(errs))
    assert medians[0] < medians[1] < medians[2]


def test_pinhole_camera_has_the_affine_bias_but_no_flip() -> None:
    """docs/seed_notes.md: ~2.7 deg median bias on a 1500 px pinhole camera, never ~180 deg."""
    errs = []
    for seed in range(10):
        doc, truth = seed000_scene(
            np.random.default_rng(3000 + seed), camera=seed000_pinhole_camera(), noise_px=0.5
        )
        result = solve_doc(doc)
        assert result["verdict"] == "ok"
        assert "perspective_effects" in result["warnings"]
        errs.append(
            rotation_error_deg(np.array(result["hand_eye"]["R_camera_tcp"]), truth.R_camera_tcp)
        )
    assert max(errs) < 8.0
    assert 1.0 < np.median(errs) < 5.0


def test_paper_form_flip_on_a_perspective_camera_is_flagged() -> None:
    """docs/seed_notes.md: eq. (10) as printed flips mu on perspective data (~180 deg roll);
    the cross-check against the substituted form says so."""
    flagged = 0
    for seed in range(12):
        doc, truth = seed000_scene(
            np.random.default_rng(4000 + seed), camera=seed000_pinhole_camera()
        )
        result = solve_doc(doc, eq10="paper")
        err = rotation_error_deg(np.array(result["hand_eye"]["R_camera_tcp"]), truth.R_camera_tcp)
        flipped = "eq10_paper_form_flipped" in result["warnings"]
        assert flipped == (err > 90)
        flagged += flipped
    assert flagged > 0


# --------------------------------------------------------------------------- robustness


def test_incomplete_tracks_are_dropped_and_counted() -> None:
    doc, truth = seed000_scene(np.random.default_rng(5), missing_fraction=0.02)
    obs = parse_observations(doc)
    result = solve_affine(obs)
    d = result["diagnostics"]
    assert d["dropped_incomplete"] == d["tracks"] - d["complete_tracks"] > 0
    assert result["verdict"] == "ok"
    assert (
        rotation_error_deg(np.array(result["hand_eye"]["R_camera_tcp"]), truth.R_camera_tcp) < 1e-8
    )


def test_mismatched_tracks_are_found_and_excluded() -> None:
    doc, truth = seed000_scene(np.random.default_rng(6), noise_px=0.5, outlier_tracks=5)
    result = solve_doc(doc)
    assert result["verdict"] == "ok"
    excluded = {e["track"] for e in result["diagnostics"]["excluded_tracks"]}
    assert excluded == set(truth.outlier_tracks)
    assert all(
        e["reason"] == "residual" and e["residual_px"] > 2
        for e in result["diagnostics"]["excluded_tracks"]
    )
    assert (
        rotation_error_deg(np.array(result["hand_eye"]["R_camera_tcp"]), truth.R_camera_tcp) < 0.6
    )


# --------------------------------------------------------------------------- verdicts


def _box_and_start(rng: np.random.Generator):
    points = box_faces_scene(rng)
    centre = points.mean(axis=0)
    direction = np.array([1.0, 1.0, -1.4]) / np.linalg.norm([1.0, 1.0, -1.4])
    return points, centre, look_at(centre - 0.5 * direction, centre)


def test_verdict_insufficient_views() -> None:
    doc, _ = seed000_scene(np.random.default_rng(7), n_views=2)
    result = solve_doc(doc)
    assert result["verdict"] == "insufficient_views"
    assert (
        result["hand_eye"] is None and result["intrinsics"] is None and result["points_tcp"] is None
    )


def test_verdict_insufficient_points() -> None:
    doc, _ = seed000_scene(np.random.default_rng(8), n_points=3)
    assert solve_doc(doc)["verdict"] == "insufficient_points"


def test_verdict_planar_scene() -> None:
    rng = np.random.default_rng(9)
    points = planar_scene(rng, size=0.15)
    T = viewing_poses(rng, points.mean(axis=0), 12)
    doc, _ = simulate(rng, points, T, random_hand_eye(rng), seed000_affine_camera(rng), 0.5)
    result = solve_doc(doc)
    assert result["verdict"] == "planar_scene"
    assert result["diagnostics"]["planar_ratio"] < th.PLANAR_SINGULAR_RATIO


@pytest.mark.parametrize("noise", [0.0, 1.0])
def test_verdict_degenerate_motion_single_axis(noise: float) -> None:
    rng = np.random.default_rng(10)
    points, centre, start = _box_and_start(rng)
    T = single_axis_poses(start, rng.normal(size=3), centre + 0.05, np.linspace(-25, 25, 10))
    doc, _ = simulate(rng, points, T, random_hand_eye(rng), seed000_affine_camera(rng), noise)
    result = solve_doc(doc)
    assert result["verdict"] == "degenerate_motion"
    assert result["diagnostics"]["motions"]["max_axis_angle_deg"] < th.MIN_AXIS_ANGLE_DEG


def test_verdict_degenerate_motion_pure_translation() -> None:
    rng = np.random.default_rng(12)
    points, _, start = _box_and_start(rng)
    T = translation_poses(start, rng, 8)
    doc, _ = simulate(rng, points, T, random_hand_eye(rng), seed000_affine_camera(rng), 0.5)
    result = solve_doc(doc)
    assert result["verdict"] == "degenerate_motion"
    assert max(result["diagnostics"]["motions"]["rotation_angles_deg"]) < th.MIN_ROTATION_DEG


def test_verdict_degenerate_motion_from_the_eq9_spectrum() -> None:
    """Two axes 4 degrees apart pass the axis-angle test, but the eq. (9) spectrum shows
    a second (near-)null vector."""
    rng = np.random.default_rng(13)
    points, centre, start = _box_and_start(rng)
    axis = np.array([0.3, -0.5, 0.8])
    T1 = single_axis_poses(start, axis, centre, np.array([0.0, 20.0, 40.0]))
    tilted = Rotation.from_rotvec(
        np.cross(axis, [1.0, 0, 0]) / np.linalg.norm(np.cross(axis, [1.0, 0, 0])) * np.deg2rad(4)
    ).apply(axis)
    T2 = single_axis_poses(start, tilted, centre + 0.01, np.array([30.0, 50.0]))
    doc, _ = simulate(
        rng, points, np.concatenate([T1, T2]), random_hand_eye(rng), seed000_affine_camera(rng), 2.0
    )
    result = solve_doc(doc)
    d = result["diagnostics"]
    assert d["motions"]["max_axis_angle_deg"] >= th.MIN_AXIS_ANGLE_DEG
    assert result["verdict"] == "degenerate_motion"
    assert d["eq9_second_smallest_relative"] < th.EQ9_SECOND_SMALLEST_MIN
    assert result["hand_eye"] is None


def test_weak_axis_spread_is_solved_with_a_warning() -> None:
    rng = np.random.default_rng(13)
    points, centre, start = _box_and_start(rng)
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    perp = np.cross(axis, [1.0, 0, 0]) / np.linalg.norm(np.cross(axis, [1.0, 0, 0]))
    tilted = Rotation.from_rotvec(perp * np.deg2rad(8)).apply(axis)
    T1 = single_axis_poses(start, axis, centre, np.array([0.0, 20.0, 40.0]))
    T2 = single_axis_poses(start, tilted, centre + 0.01, np.array([30.0, 50.0]))
    camera = seed000_affine_camera(rng)
    doc, truth = simulate(rng, points, np.concatenate([T1, T2]), random_hand_eye(rng), camera)
    result = solve_doc(doc)
    assert result["verdict"] == "ok"
    assert "weak_motion_conditioning" in result["warnings"]
    assert (
        rotation_error_deg(np.array(result["hand_eye"]["R_camera_tcp"]), truth.R_camera_tcp) < 1e-8
    )


@pytest.mark.parametrize("noise", [0.0, 0.5])
def test_verdict_scale_unobservable_for_a_look_at_orbit(noise: float) -> None:
    rng = np.random.default_rng(14)
    points, centre, _ = _box_and_start(rng)
    doc, _ = simulate(
        rng,
        points,
        orbit_poses(centre, 10),
        random_hand_eye(rng),
        seed000_affine_camera(rng),
        noise,
    )
    result = solve_doc(doc)
    assert result["verdict"] == "scale_unobservable"
    assert result["diagnostics"]["motions"]["fixed_point_residual"] < th.SCALE_FIXED_POINT_TOL


def test_orthogonal_translations_about_axes_that_do_not_meet_still_give_the_scale() -> None:
    """Condition (ii) of section 4 is sufficient, not necessary (docs/seed_notes.md)."""
    rng = np.random.default_rng(15)
    points, centre, start = _box_and_start(rng)
    poses = [start]
    for axis, pivot, angle in (
        ([0, 0, 1.0], centre + np.array([0.05, 0, 0]), 30),
        ([1.0, 0, 0], centre + np.array([0, 0.04, 0]), 24),
        ([0, 1.0, 0], centre + np.array([0, 0, 0.06]), -28),
        ([1.0, 1.0, 0], centre + np.array([0.03, -0.03, 0.0]), 20),
    ):
        poses.append(single_axis_poses(start, np.array(axis), pivot, np.array([angle]), 0.0)[0])
    camera = seed000_affine_camera(rng)
    doc, truth = simulate(rng, points, np.stack(poses), random_hand_eye(rng), camera)
    result = solve_doc(doc)
    assert result["diagnostics"]["motions"]["max_screw_fraction"] < 1e-9
    assert result["verdict"] == "ok"
    est, true = estimated_points(result, truth)
    assert np.abs(est - true).max() < 1e-9


def test_camera_that_sees_one_image_direction_is_refused_not_garbage() -> None:
    """An affine camera whose v row is zero still gives a rank-3 shape (from the u rows),
    but its N has rank 1: no A, no rotation to report."""
    rng = np.random.default_rng(16)
    camera = AffineCamera(np.array([[3000.0, 0.0], [0.0, 0.0]]), np.array([640.0, 480.0]))
    doc, _ = seed000_scene(rng, camera=camera, noise_px=0.5)
    result = solve_doc(doc)
    assert result["verdict"] == "degenerate_camera"
    assert result["hand_eye"] is None and result["intrinsics"] is None
    assert result["diagnostics"]["camera_singular_ratio"] < th.CAMERA_RANK_MIN

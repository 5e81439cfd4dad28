"""service.presentation: one presentation of a result for the CLI, the report and the page
(issue 16): the hand-eye both ways round with propagated 1-sigma, the status of every
estimate, and the coverage and distortion warnings."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from service.exports import joint_origin
from service.presentation import (
    COVERAGE_MIN_AREA_FRACTION,
    coverage,
    distortion_problem,
    inverse_sigma,
    present,
)
from sim_backend.synthetic import seed000_scene
from solver.documents.observations import parse_observations
from solver.documents.result import Camera, Rigid, make_result
from solver.methods import solve

K = np.array([[880.0, 0.0, 640.0], [0.0, 880.0, 400.0], [0.0, 0.0, 1.0]])


def test_the_inverse_pose_sigma_matches_sampling() -> None:
    """T_tcp_camera's 1-sigma (mm, deg) is what sampling T_camera_tcp's errors gives."""
    rng = np.random.default_rng(0)
    R = Rotation.from_rotvec([0.1, -0.2, 1.5]).as_matrix()
    t = np.array([0.07, 0.002, -0.03])
    axes_deg, t_m = [0.2, 0.3, 0.1], [0.001, 0.002, 0.02]
    rigid = Rigid(R, t, None, axes_deg, None, t_m)
    s_xyz, s_rpy = inverse_sigma(rigid)
    w = rng.normal(size=(20_000, 3)) * np.radians(axes_deg)
    dt = rng.normal(size=(20_000, 3)) * t_m
    samples = np.array(
        [
            np.concatenate(joint_origin(Rotation.from_rotvec(wi).as_matrix() @ R, t + di))
            for wi, di in zip(w, dt, strict=True)
        ]
    )
    np.testing.assert_allclose(s_xyz, 1000 * samples[:, :3].std(axis=0), rtol=0.03)
    np.testing.assert_allclose(s_rpy, np.degrees(samples[:, 3:].std(axis=0)), rtol=0.03)


def test_an_implausible_distortion_is_named_and_a_plausible_one_is_not() -> None:
    """Issue 16: k2 = -0.71 passed as ok; it folds the image back before its corner."""
    folded = Camera(K, np.array([-0.0076, -0.713, 0.0047, 0.0003, 0.0]), (1280, 800))
    assert "folds back" in distortion_problem(folded)
    mild = Camera(K, np.array([-0.05, 0.02, 0.003, -0.0006, 0.0]), (1280, 800))
    assert distortion_problem(mild) is None
    fisheye_like = Camera(K, np.array([0.9, 0.0, 0.0, 0.0, 0.0]), (1280, 800))
    assert "moves the image corner" in distortion_problem(fisheye_like)
    assert distortion_problem(Camera(K, np.zeros(5), (1280, 800))) is None


def test_coverage_is_the_hulls_share_of_the_image() -> None:
    rng = np.random.default_rng(1)
    everywhere = rng.uniform([0, 0], [1280, 800], (500, 2))
    assert coverage(everywhere, (1280, 800)) > 0.9
    disc = 640 + 125 * rng.normal(size=(500, 2)).clip(-1, 1)  # a 250 px patch
    assert coverage(disc, (1280, 800)) < COVERAGE_MIN_AREA_FRACTION
    assert coverage(np.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]]), (1280, 800)) == 0.0


def test_each_estimate_says_whether_it_was_estimated_fixed_a_prior_or_unobservable() -> None:
    doc, _ = seed000_scene(np.random.default_rng(2), noise_px=0.3)
    affine = present(solve(parse_observations(doc), "affine"))
    rows = {(s.key, r.name): r for s in affine.sections for r in s.rows}
    assert rows[("camera_tcp", "x")].status == "unobservable"  # no centre, no translation
    assert rows[("affine_camera", "focal length")].status == "unobservable"
    assert rows[("camera_tcp", "rotation angle")].status == "estimated"
    intr = {
        "model": "pinhole", "image_size": [1280, 800], "K": K.tolist(), "dist": [0.0] * 5,
        "estimated": ["fx", "cx", "cy"], "uncertainty": {"fx": 2.0, "fy": 2.0, "cx": 1, "cy": 1},
    }  # fmt: skip
    he = {"R_camera_tcp": np.eye(3).tolist(), "t_camera_tcp": [0.0, 0.07, 0.03]}
    shown = present(make_result("refine", "ok", [], {}, intrinsics=intr, hand_eye=he))
    rows = {(s.key, r.name): r for s in shown.sections for r in s.rows}
    assert rows[("camera", "fy")].status == "prior"  # from the known aspect ratio
    assert rows[("camera", "skew")].status == "fixed" and rows[("camera", "k1")].status == "fixed"
    assert rows[("tcp_camera", "y")].value == pytest.approx(-70.0)
    assert rows[("tcp_camera", "y")].sigma is None  # the result gave none: none is invented


def test_a_refusal_is_presented_with_its_reasons_and_no_estimates() -> None:
    refused = make_result("refine", "degenerate_motion", [], {"views": 3})
    shown = present(refused)
    assert shown.reasons == refused["reasons"] and shown.reasons
    assert [s.key for s in shown.sections] == ["fit"] and shown.warnings == []

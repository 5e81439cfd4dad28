"""The numpy pinhole model against OpenCV, and its analytic derivatives against
finite differences."""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from solver.camera_model import (
    camera_matrix,
    full_dist,
    project,
    project_with_jacobians,
    rotation_derivatives,
)

DIST = np.array([-0.21, 0.09, 0.0013, -0.0021, 0.03])


def _points(rng: np.random.Generator, k: int = 60) -> np.ndarray:
    return np.column_stack([rng.uniform(-0.35, 0.35, (k, 2)), rng.uniform(0.4, 1.2, k)])


def test_projection_matches_opencv_with_distortion() -> None:
    rng = np.random.default_rng(0)
    x = _points(rng)
    K = camera_matrix(1500.0, 1510.0, 640.0, 480.0)
    uv_cv, _ = cv2.projectPoints(x, np.zeros(3), np.zeros(3), K, DIST)
    assert np.max(np.abs(project(x, K, DIST) - uv_cv.reshape(-1, 2))) < 1e-9
    assert np.max(np.abs(project_with_jacobians(x, K, DIST).uv - uv_cv.reshape(-1, 2))) < 1e-9


def test_full_dist_pads_to_five() -> None:
    assert full_dist([0.1, 0.2]).tolist() == [0.1, 0.2, 0.0, 0.0, 0.0]
    assert full_dist(None).tolist() == [0.0] * 5


def test_jacobians_match_central_differences() -> None:
    rng = np.random.default_rng(1)
    x = _points(rng, 40)
    intr = np.array([1500.0, 1510.0, 640.0, 480.0, 3.0])
    K = camera_matrix(*intr)
    P = project_with_jacobians(x, K, DIST)
    h = 1e-7
    d_x = np.stack(
        [(project(x + h * e, K, DIST) - project(x - h * e, K, DIST)) / (2 * h) for e in np.eye(3)],
        axis=2,
    )
    d_dist = np.stack(
        [(project(x, K, DIST + h * e) - project(x, K, DIST - h * e)) / (2 * h) for e in np.eye(5)],
        axis=2,
    )
    hi = 1e-4
    d_intr = np.stack(
        [
            (
                project(x, camera_matrix(*(intr + hi * e)), DIST)
                - project(x, camera_matrix(*(intr - hi * e)), DIST)
            )
            / (2 * hi)
            for e in np.eye(5)
        ],
        axis=2,
    )
    assert np.max(np.abs(P.d_x - d_x)) < 1e-6 * np.max(np.abs(P.d_x))
    assert np.max(np.abs(P.d_dist - d_dist)) < 1e-6 * np.max(np.abs(P.d_dist))
    assert np.max(np.abs(P.d_intrinsics - d_intr)) < 1e-6


def test_rotation_derivatives_match_central_differences() -> None:
    h = 1e-6
    for v in (np.array([0.3, -1.2, 2.0]), np.array([1e-9, 0.0, 0.0]), np.zeros(3)):
        G = rotation_derivatives(v)
        num = np.stack(
            [
                (
                    Rotation.from_rotvec(v + h * e).as_matrix()
                    - Rotation.from_rotvec(v - h * e).as_matrix()
                )
                / (2 * h)
                for e in np.eye(3)
            ]
        )
        assert np.max(np.abs(G - num)) < 1e-8

"""Poses: UR's [x, y, z, rx, ry, rz] as T_base_tcp, the seeds' motions, plausibility."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from solver.poses import matrix_to_pose, motion_tcp1_to_tcpi, pose_problem, pose_to_matrix


def test_pose_conversion_matches_scipy_and_inverts() -> None:
    pose = [0.4, -0.1, 0.35, 3.1, 0.02, -0.05]
    T = pose_to_matrix(pose)
    np.testing.assert_allclose(T[:3, :3], Rotation.from_rotvec(pose[3:]).as_matrix(), atol=1e-15)
    np.testing.assert_allclose(T[:3, 3], pose[:3])
    np.testing.assert_allclose(pose_to_matrix(matrix_to_pose(T)), T, atol=1e-12)


def test_motion_maps_tcp1_coordinates_to_tcpi() -> None:
    """B_1i = T_i^-1 T_1: a base point's TCP-1 coordinates go to its TCP-i ones."""
    rng = np.random.default_rng(0)
    T = np.stack([pose_to_matrix(np.r_[rng.normal(size=3), rng.normal(size=3)]) for _ in range(3)])
    B = motion_tcp1_to_tcpi(T)
    x_base = np.r_[rng.normal(size=3), 1.0]
    x_tcp1 = np.linalg.solve(T[0], x_base)
    for i in range(3):
        np.testing.assert_allclose(B[i] @ x_tcp1, np.linalg.solve(T[i], x_base), atol=1e-12)


def test_poses_convert_in_batches_as_one_by_one() -> None:
    rng = np.random.default_rng(1)
    poses = rng.normal(size=(5, 6))
    np.testing.assert_allclose(pose_to_matrix(poses), np.stack([pose_to_matrix(p) for p in poses]))


def test_a_stack_of_matrices_converts_as_one_by_one() -> None:
    rng = np.random.default_rng(2)
    T = pose_to_matrix(np.column_stack([rng.normal(size=(6, 3)), rng.normal(size=(6, 3))]))
    assert matrix_to_pose(T) == [matrix_to_pose(t) for t in T]
    assert all(type(v) is float for v in matrix_to_pose(T[0]))


def test_implausible_poses_say_why() -> None:
    assert pose_problem([0.4, -0.1, 0.35, 3.1, 0.02, -0.05]) is None
    assert "100 m" in pose_problem([0.4, -0.1, 350.0, 3.1, 0.02, -0.05])
    assert "100 rad" in pose_problem([0.4, -0.1, 0.35, 310.0, 0.02, -0.05])

"""The robot-pose prior's width from the data (solver/refine/pose_prior.py): variance
components find the pose error that is there, and none where there is none."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim_backend.synthetic import seed000_pinhole_camera, seed000_scene
from solver.documents.observations import parse_observations
from solver.poses import matrix_to_pose, pose_to_matrix
from solver.refine import solve_refine

POSE_ERROR = (0.05, 0.5)  # deg, mm: a UR arm's kinematic error


def _scene(seed: int, pose_error: tuple[float, float] | None):
    rng = np.random.default_rng(seed)
    doc, truth = seed000_scene(rng, camera=seed000_pinhole_camera(), noise_px=0.5)
    if pose_error is not None:
        for view in doc["views"]:
            D = np.eye(4)
            rotvec = rng.normal(0.0, np.radians(pose_error[0]), 3)
            D[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
            D[:3, 3] = rng.normal(0.0, pose_error[1] / 1000.0, 3)
            view["tcp_pose"] = matrix_to_pose(pose_to_matrix(view["tcp_pose"]) @ D)
    return parse_observations(doc), truth


def _fx_error(result, truth) -> float:
    return abs(result["intrinsics"]["K"][0][0] / truth.camera.K[0, 0] - 1)


@pytest.mark.parametrize("seed", [100, 101])
def test_exact_poses_are_found_exact(seed: int) -> None:
    obs, _ = _scene(seed, None)
    default = solve_refine(obs)
    exact = solve_refine(obs, robot_pose_sigma="exact")
    prior = default["diagnostics"]["robot_pose_prior"]
    assert prior["poses_exact"] and not default["diagnostics"]["robot_pose"]["modelled"]
    assert prior["estimated_sigma_deg_below"] < 0.005
    assert prior["estimated_sigma_mm_below"] < 0.05
    np.testing.assert_allclose(default["intrinsics"]["K"], exact["intrinsics"]["K"], rtol=1e-7)


def test_ur_level_pose_errors_are_estimated_and_corrected() -> None:
    obs, truth = _scene(102, POSE_ERROR)
    default = solve_refine(obs)
    prior = default["diagnostics"]["robot_pose_prior"]
    assert not prior["poses_exact"]
    assert POSE_ERROR[0] / 1.5 < prior["estimated_sigma_deg"] < POSE_ERROR[0] * 1.5
    assert POSE_ERROR[1] / 1.5 < prior["estimated_sigma_mm"] < POSE_ERROR[1] * 1.5
    exact = solve_refine(obs, robot_pose_sigma="exact")
    assert _fx_error(default, truth) < _fx_error(exact, truth) / 2


def test_poses_worse_than_the_arm_should_deliver_are_a_warning() -> None:
    obs, _ = _scene(103, (4 * POSE_ERROR[0], 4 * POSE_ERROR[1]))
    result = solve_refine(obs)
    prior = result["diagnostics"]["robot_pose_prior"]
    assert prior["above_prior"] and "robot_pose_error_above_prior" in result["warnings"]
    assert prior["estimated_sigma_deg"] > 1.5 * POSE_ERROR[0]
    # poses as good as the specification give no warning
    assert (
        "robot_pose_error_above_prior" not in solve_refine(_scene(102, POSE_ERROR)[0])["warnings"]
    )

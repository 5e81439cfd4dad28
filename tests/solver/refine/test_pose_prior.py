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


def test_the_score_tests_share_one_reduced_system() -> None:
    """The test at the fit's own model taken from the screen's system (the nuisance
    distortion rows left out) is the test computed afresh; so is the score test of the
    next distortion model (solver/refine/distortion.py) from the same system."""
    from dataclasses import replace

    from solver.refine import BAModel, camera_spec, flatten_observations
    from solver.refine.distortion import DISTORTION_MODELS, _with_dist, predicted_bic_gain
    from solver.refine.optimiser import bundle_adjust
    from solver.refine.pose_prior import _score_system, exact_pose_test
    from solver.refine.start import initial_state
    from solver.refine.thresholds import ROBOT_POSE_SIGMA_DEG, ROBOT_POSE_SIGMA_MM

    obs, _ = _scene(104, None)
    problem = flatten_observations(obs)
    state, _, _ = initial_state(obs, problem, "auto", 0.5)
    fit = bundle_adjust(problem.data, BAModel(camera_spec(obs)), state, robust=False)
    shape = (np.radians(ROBOT_POSE_SIGMA_DEG), ROBOT_POSE_SIGMA_MM / 1000.0)
    system = _score_system(fit, shape, DISTORTION_MODELS["full_k3"])
    shared, fresh = exact_pose_test(fit, shape, system=system), exact_pose_test(fit, shape)
    assert shared is not None and fresh is not None
    assert shared.scale == pytest.approx(fresh.scale, rel=1e-8, abs=1e-12)
    assert shared.scale_sigma == pytest.approx(fresh.scale_sigma, rel=1e-8)
    np.testing.assert_allclose(shared.resolved, fresh.resolved, rtol=1e-8, atol=1e-14)
    nuisance = exact_pose_test(fit, shape, DISTORTION_MODELS["full_k3"], system=system)
    again = exact_pose_test(fit, shape, DISTORTION_MODELS["full_k3"])
    assert nuisance is not None and again is not None and nuisance.z == again.z
    full = _with_dist(replace(fit.objective.model), DISTORTION_MODELS["full"])
    gain = predicted_bic_gain(fit, full, system.system)
    assert gain == pytest.approx(predicted_bic_gain(fit, full), rel=1e-8)


def test_exact_poses_are_one_fit() -> None:
    """Where the screen finds the poses exact, the default refine's fit is the screen's:
    one stage, the exact-poses answer."""
    obs, _ = _scene(105, None)
    default = solve_refine(obs)
    assert default["diagnostics"]["robot_pose_prior"]["poses_exact"]
    assert len(default["diagnostics"]["refinement"]) == 1
    exact = solve_refine(obs, robot_pose_sigma="exact")
    assert default["diagnostics"]["refinement"] == exact["diagnostics"]["refinement"]
    np.testing.assert_array_equal(default["intrinsics"]["K"], exact["intrinsics"]["K"])

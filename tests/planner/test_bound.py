"""The planner plans for the refinement's bound (planner/bound.py): the tracked scene it
assumes, the noise it takes, and designs chosen for the accuracy asked."""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from planner import PlanRequest, plan
from planner import margins as mg
from planner.bound import accuracy_score, goal_of
from planner.plan import plan_views
from planner.scene import image_scene
from service.calibration import plan_request_for
from service.routine import run_routine
from sim_backend.arm import SimArm
from sim_backend.camera import SimCamera
from solver.documents.plan_request import TRACKER_NOISE_PX, PlanAccuracy
from solver.poses import pose_to_matrix

START = [0.4, -0.1, 0.5, math.pi, 0.0, 0.0]  # tool down over the table (UR5e)


def test_the_tracked_scene_covers_the_image_on_a_table_with_relief() -> None:
    T_base_camera = pose_to_matrix([0.3, 0.2, 0.6, 2.0, 1.0, 0.3])
    K = np.array([[900.0, 0.0, 640.0], [0.0, 900.0, 400.0], [0.0, 0.0, 1.0]])
    points = image_scene(
        np.random.default_rng(0), 20000, K, (1280, 800), T_base_camera, 0.5, 0.9, 0.02
    )
    x = (points - T_base_camera[:3, 3]) @ T_base_camera[:3, :3]  # start-camera frame
    uv = x[:, :2] / x[:, 2:] @ K[:2, :2].T + K[:2, 2]
    half = np.array([576.0, 360.0])  # uniform over the central 90 % of the width and height
    assert np.all(np.abs(uv - [639.5, 399.5]) <= half + 1e-6)
    assert np.std(uv, axis=0) == pytest.approx(half / np.sqrt(3), rel=0.02)  # a uniform's
    # on the table 0.5 m along the optical axis, raised towards the camera by up to 2 cm
    assert 0.48 <= x[:, 2].min() < 0.4802 and 0.4998 < x[:, 2].max() <= 0.5


def test_the_prediction_is_at_the_trackers_noise_and_proportional_to_it() -> None:
    default = plan(PlanRequest(start_pose=START, n_views=5))
    assert default.predicted["noise_px"] == TRACKER_NOISE_PX
    noisier = plan(PlanRequest(start_pose=START, n_views=5, noise_px=4 * TRACKER_NOISE_PX))
    assert noisier.poses == default.poses  # the design does not depend on the noise
    for key, value in default.predicted["refinement_bound"].items():
        assert noisier.predicted["refinement_bound"][key] == pytest.approx(4 * value, rel=1e-6)


def test_the_design_follows_the_accuracy_asked() -> None:
    """Asked for the rotation alone, or for the camera centre and fx alone, the planner
    keeps different designs, each better than the other on what it was asked for."""
    by_goal = {}
    for name, goal in (
        ("rotation", PlanAccuracy(rotation_deg=0.1)),
        ("centre", PlanAccuracy(camera_centre_mm=1.0, fx_pct=0.2)),
    ):
        # the plan for a given count designed for the goal (plan() would seek the fewest views)
        result = plan_views(PlanRequest(start_pose=START, n_views=8, accuracy=goal))
        assert result.verdict == "ok", result.reasons
        by_goal[name] = (result.predicted["refinement_bound"], goal_of(goal))
    rot_plan, rot_goal = by_goal["rotation"]
    centre_plan, centre_goal = by_goal["centre"]
    assert accuracy_score(rot_plan, rot_goal) <= accuracy_score(centre_plan, rot_goal)
    assert accuracy_score(centre_plan, centre_goal) < accuracy_score(rot_plan, centre_goal)
    assert centre_plan != rot_plan


def test_the_default_goal_weighs_the_three_figures() -> None:
    assert goal_of(None) == dict(
        zip(("rotation_deg", "camera_centre_mm", "fx_pct"), mg.DEFAULT_ACCURACY, strict=True)
    )
    bound = {"rotation_deg": 0.05, "camera_centre_mm": 2.0, "fx_pct": 0.1}
    assert accuracy_score(bound, goal_of(None)) == pytest.approx(2.0)  # the centre, 2x its goal
    assert accuracy_score(None, goal_of(None)) == math.inf


ROUTINE_SEEDS = (0, 1, 2, 3, 4, 5)
"""Seeds of the simulated routine the prediction is checked against (8 views, mono):
about 7 s each; bench/planner_accuracy.py measures 20 seeds and 5, 8, 12 views."""


def _routine_errors(seed: int) -> tuple[dict[str, float], np.ndarray]:
    """The plan's bound and the routine's errors (rotation deg, camera centre mm, fx %)
    on the simulated cell, against the simulator's truth."""
    arm = SimArm()
    camera = SimCamera(arm, seed=seed)
    the_plan = plan(plan_request_for(arm, camera, n_views=8, seed=seed))
    with tempfile.TemporaryDirectory() as job_dir:
        result = run_routine(arm, camera, the_plan, Path(job_dir)).result
    assert result is not None and result["verdict"] == "ok"
    truth = camera.ground_truth
    R = np.asarray(result["hand_eye"]["R_camera_tcp"])
    t = np.asarray(result["hand_eye"]["t_camera_tcp"])
    R_true, t_true = truth.T_camera_tcp[:3, :3], truth.T_camera_tcp[:3, 3]
    rot = np.degrees(Rotation.from_matrix(R @ R_true.T).magnitude())
    centre = 1000 * np.linalg.norm(-R.T @ t + R_true.T @ t_true)
    fx = 100 * (result["intrinsics"]["K"][0][0] / truth.K[0, 0] - 1)
    return the_plan.predicted["refinement_bound"], np.array([rot, centre, fx])


def test_the_prediction_matches_what_the_routine_measures() -> None:
    """Issue 13 item 5: the routine's RMS errors over seeds are within 1.5x of the plan's
    predicted 1-sigma, either way (the bound at the tracker's noise on the simulated
    cell, over the image it tracks, with the distortion it fits)."""
    bounds, errors = zip(*(_routine_errors(s) for s in ROUTINE_SEEDS), strict=True)
    keys = ("rotation_deg", "camera_centre_mm", "fx_pct")
    predicted = np.sqrt(np.mean([[b[k] ** 2 for k in keys] for b in bounds], axis=0))
    measured = np.sqrt(np.mean(np.square(errors), axis=0))
    ratio = measured / predicted
    assert np.all(ratio > 1 / 1.5) and np.all(ratio < 1.5), (measured, predicted)

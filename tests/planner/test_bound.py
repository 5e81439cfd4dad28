"""The planner plans for the refinement's bound (planner/bound.py): the tracked scene it
assumes, the noise it takes, and designs chosen for the accuracy asked."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import PlanRequest, plan
from planner import margins as mg
from planner.bound import accuracy_score, goal_of
from planner.plan import plan_views
from planner.scene import tracked_scene
from solver.documents.plan_request import TRACKER_NOISE_PX, PlanAccuracy
from solver.poses import pose_to_matrix

START = [0.4, -0.1, 0.5, math.pi, 0.0, 0.0]  # tool down over the table (UR5e)


def test_the_tracked_scene_has_the_measured_spread_and_relief() -> None:
    T_base_camera = pose_to_matrix([0.3, 0.2, 0.6, 2.0, 1.0, 0.3])
    centre = T_base_camera[:3, 3] + 0.5 * T_base_camera[:3, 2]
    points = tracked_scene(np.random.default_rng(0), 20000, 0.05, centre, T_base_camera, 1.1, 0.66)
    x = (points - centre) @ T_base_camera[:3, :3]  # start-camera axes
    assert np.sqrt(np.mean(np.sum(x[:, :2] ** 2, axis=1))) == pytest.approx(0.055, rel=0.02)
    # raised towards the camera (its -z), by up to the relief
    assert -0.033 <= x[:, 2].min() < -0.032 and x[:, 2].max() <= 0.0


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

"""The eye-to-hand planner (planner/eye_to_hand.py): a fixed camera, a carried scene."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from planner import PlanError, PlanRequest, check, plan
from planner.eye_to_hand import fixed_setup
from sim_backend.fixed_cell import FIXED_START_POSE, nominal_fixed_camera
from solver.poses import matrix_to_pose, pose_to_matrix


def _request(**fields) -> PlanRequest:
    return PlanRequest(
        start_pose=list(FIXED_START_POSE),
        mount="fixed",
        T_base_camera_nominal=nominal_fixed_camera().tolist(),
        image_size=(1280, 800),
        fov_deg=(72.0, 49.0),
        **fields,
    )


def test_plan_passes_every_check_on_the_real_poses() -> None:
    p = plan(_request(n_views=8))
    assert p.verdict == "ok" and len(p.poses) == 8
    # only marginal notes: the scene is off the image centre on purpose (IMAGE_SPREAD)
    assert {r.split(":")[0] for r in p.reasons} <= {"off_centre", "perspective_bias"}
    assert p.poses[0] == pytest.approx(list(FIXED_START_POSE))
    assert p.predicted["mount"] == "fixed"
    # the joints are of the real poses: every one is reachable and reported
    assert len(p.predicted["joint_positions"]) == 8
    # the carried scene stays in the fixed camera's view, carried across the image
    centres = np.array([v["scene_centre_px"] for v in p.predicted["views"]])
    assert np.all(centres > 100) and np.all(centres < [1180, 700])
    assert np.all(np.ptp(centres, axis=0) > [400, 250])
    # seed 000's condition holds in the swapped roles: distinct axes, scale observable
    assert p.predicted["motions"]["max_axis_angle_deg"] > 10
    assert p.predicted["eq10_condition"] < 1e4


def test_checks_are_the_swapped_problem_s() -> None:
    """Pure translations of the tool: no rotation in the swapped motions either."""
    T0 = pose_to_matrix(list(FIXED_START_POSE))
    poses = [matrix_to_pose(T0)]
    for d in ([0.02, 0, 0], [0, 0.02, 0], [0, 0, 0.02]):
        T = T0.copy()
        T[:3, 3] += d
        poses.append(matrix_to_pose(T))
    p = check(poses, _request())
    assert p.verdict == "degenerate_motion"


def test_a_pose_turning_the_scene_away_is_out_of_view() -> None:
    setup = fixed_setup(_request())
    T0 = setup.real.T_base_tcp_start
    away = np.eye(4)
    away[:3, :3] = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1.0]])  # the plate's back to it
    c = setup.centre_base
    away[:3, 3] = c - away[:3, :3] @ c
    poses = [matrix_to_pose(T0), matrix_to_pose(away @ T0)]
    p = check(poses, replace(_request(), n_views=3))
    assert any(r.startswith("out_of_view: pose 1") for r in p.reasons)


def test_reach_is_checked_on_the_real_poses() -> None:
    far = list(FIXED_START_POSE)
    far[0] = 1.5  # beyond a UR5e's reach; the swapped pose is not what is checked
    p = plan(replace(_request(n_views=4), start_pose=far))
    assert p.verdict == "unreachable"


def test_the_nominal_camera_is_required() -> None:
    with pytest.raises(PlanError, match="T_base_camera_nominal"):
        plan(replace(_request(), T_base_camera_nominal=None))


def test_a_larger_carried_scene_stays_in_view_and_reaches_as_far_out() -> None:
    """A scene larger than the default ball (the simulated cell's 20 cm plate, tracked
    over 8.5 cm) has its centre carried less far, by the difference of the radii, so its
    disc stays in view and its edge reaches as far out as the default scene's."""
    default, large = plan(_request(n_views=8)), plan(_request(n_views=8, scene_radius=0.085))
    assert default.verdict == "ok" and large.verdict == "ok"

    def reach(p):
        views = p.predicted["views"]
        centres = np.array([v["scene_centre_px"] for v in views]) - [639.5, 399.5]
        radii = np.array([v["scene_radius_px"] for v in views])
        return np.linalg.norm(centres, axis=1), radii

    d_centre, d_radius = reach(default)
    l_centre, l_radius = reach(large)
    assert np.all(l_radius > 1.5 * d_radius)
    assert np.median(l_centre) < np.median(d_centre)  # carried less far
    # the disc's edge reaches about as far out as the default's (within 15 %)
    assert np.median(l_centre + l_radius) == pytest.approx(np.median(d_centre + d_radius), rel=0.15)
    # and every disc stays inside the image with the planner's margin
    for v in large.predicted["views"]:
        (u, w), r = v["scene_centre_px"], v["scene_radius_px"]
        assert r < u < 1280 - r and r < w < 800 - r

"""Pan-tilt head kinematics and what its motions can calibrate (planner.pan_tilt),
checked against the affine solver on synthetic views."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from planner.pan_tilt import (
    PanTiltGeometry,
    PanTiltLimits,
    axis_motion,
    forward,
    head_geometry,
    inverse,
    plan_pan_tilt,
    spread_angles,
)
from sim_backend.synthetic import box_faces_scene, seed000_affine_camera
from solver.affine import solve_affine_arrays
from solver.affine import thresholds as th
from solver.poses import pose_to_matrix

T_CAMERA_TCP = np.eye(4)
T_CAMERA_TCP[:3, :3] = Rotation.from_rotvec([0.02, -0.03, 0.05]).as_matrix()
T_CAMERA_TCP[:3, 3] = [0.01, -0.02, 0.0]
"""A camera mounted nearly square on the head's plate."""


def _views(geometry: PanTiltGeometry, rng: np.random.Generator, noise_px: float):
    """12 head positions, a 5 x 4 x 4 cm box 0.5 m ahead, an exact affine camera."""
    plan = plan_pan_tilt(geometry, spread_angles(12, np.deg2rad(30), np.deg2rad(20)))
    T_base_tcp = np.stack([pose_to_matrix(p) for p in plan.poses])
    points = box_faces_scene(rng, 132, (0.05, 0.04, 0.04), centre=np.array([0.5, 0.0, 0.05]))
    camera = seed000_affine_camera(distance=0.5)
    uv = []
    for T in T_base_tcp:
        T_camera_base = T_CAMERA_TCP @ np.linalg.inv(T)
        x_camera = points @ T_camera_base[:3, :3].T + T_camera_base[:3, 3]
        uv.append(camera.project(x_camera) + rng.normal(0.0, noise_px, (len(points), 2)))
    points_tcp1 = (
        points @ np.linalg.inv(T_base_tcp[0])[:3, :3].T + np.linalg.inv(T_base_tcp[0])[:3, 3]
    )
    return plan, np.array(uv), T_base_tcp, points_tcp1


def test_forward_kinematics_follows_the_ptu_conventions():
    g = head_geometry(tilt_height=0.06, camera_offset=(0.0, 0.0, 0.05))
    home = forward(g, 0.0, 0.0)
    assert np.allclose(home, g.T_base_tcp_home)
    assert np.allclose(home[:3, 2], [1.0, 0.0, 0.0])  # looking along base +x
    # Positive pan turns left (counter-clockwise about base z, seen from above).
    left = forward(g, np.deg2rad(90.0), 0.0)
    assert np.allclose(left[:3, 2], [0.0, 1.0, 0.0], atol=1e-12)
    assert np.allclose(left[:3, 3], home[:3, 3], atol=1e-12)  # the plate is on the pan axis
    # Positive tilt raises the optical axis, about the tilt axis 6 cm up.
    up = forward(g, 0.0, np.deg2rad(90.0))
    assert np.allclose(up[:3, 2], [0.0, 0.0, 1.0], atol=1e-12)
    assert np.allclose(up[:3, 3], [-0.05, 0.0, 0.06], atol=1e-12)
    # Pan after tilt: the product of the two axis motions, in that order.
    p, t = 0.4, -0.3
    expected = (
        axis_motion(np.array([0, 0, 1.0]), np.zeros(3), p)
        @ axis_motion(np.array([0, -1.0, 0]), np.array([0, 0, 0.06]), t)
        @ g.T_base_tcp_home
    )
    assert np.allclose(forward(g, p, t), expected, atol=1e-15)
    assert g.axes_distance() == pytest.approx(0.0)
    assert head_geometry(axis_offset=0.03).axes_distance() == pytest.approx(0.03)


def test_inverse_kinematics_is_exact_and_rejects_what_a_head_cannot_reach():
    rng = np.random.default_rng(0)
    g = head_geometry(tilt_height=0.05, axis_offset=0.02, camera_offset=(0.03, -0.01, 0.04))
    for _ in range(50):
        p, t = rng.uniform(-3.0, 3.0), rng.uniform(-1.5, 1.5)
        sol = inverse(g, forward(g, p, t))
        assert sol.reachable
        assert sol.pan == pytest.approx(p, abs=1e-12)
        assert sol.tilt == pytest.approx(t, abs=1e-12)
        assert sol.rotation_error_rad < 1e-12 and sol.position_error_m < 1e-12
    T = forward(g, 0.3, 0.2)
    rolled = T.copy()
    rolled[:3, :3] = T[:3, :3] @ Rotation.from_rotvec([0.0, 0.0, 0.05]).as_matrix()
    sol = inverse(g, rolled)
    assert not sol.reachable and sol.rotation_error_rad == pytest.approx(0.05, rel=0.05)
    shifted = T.copy()
    shifted[:3, 3] += [0.0, 0.0, 0.01]
    sol = inverse(g, shifted)
    assert not sol.reachable and sol.position_error_m == pytest.approx(0.01, rel=1e-6)


def test_meeting_axes_leave_the_scale_unobservable_wherever_the_camera_sits():
    for camera_offset in [(0.0, 0.0, 0.0), (0.0, 0.0, 0.05), (0.2, 0.1, 0.1)]:
        g = head_geometry(tilt_height=0.04, camera_offset=camera_offset)
        plan = plan_pan_tilt(g, spread_angles(6))
        assert plan.verdict == "scale_unobservable", camera_offset
        if camera_offset == (0.0, 0.0, 0.0):  # the plate at the intersection: no translation
            assert plan.predicted["max_translation_m"] < 1e-12
        else:
            assert plan.predicted["fixed_point_residual"] < 1e-12
        # The common fixed point is the axes' intersection, in TCP-1 coordinates.
        c_base = np.array([0.0, 0.0, 0.04, 1.0])
        c_tcp1 = (np.linalg.inv(pose_to_matrix(plan.poses[0])) @ c_base)[:3]
        assert np.allclose(plan.predicted["fixed_point_tcp1"], c_tcp1, atol=1e-9)
        assert "the pan and tilt axes meet" in plan.reasons[0]
        assert len(plan.poses) == 6 and plan.to_document()["verdict"] == plan.verdict


def test_axes_nearly_meeting_are_said_so_and_an_offset_head_is_ok():
    near = plan_pan_tilt(head_geometry(axis_offset=0.0005), spread_angles(6))
    assert near.verdict == "scale_unobservable"
    assert near.predicted["fixed_point_residual"] < th.SCALE_FIXED_POINT_TOL
    assert "only 0.5 mm apart" in near.reasons[0]
    offset = plan_pan_tilt(head_geometry(axis_offset=0.03), spread_angles(6))
    assert offset.verdict == "ok" and offset.reasons == []
    assert 0.001 < offset.predicted["scale_lever_m"] < 0.03
    weak = plan_pan_tilt(head_geometry(axis_offset=0.005), spread_angles(6))
    assert weak.verdict == "ok" and weak.reasons[0].startswith("scale weakly observable")
    assert weak.predicted["scale_lever_m"] < offset.predicted["scale_lever_m"] / 4
    assert offset.predicted["fixed_point_residual"] > th.SCALE_FIXED_POINT_TOL
    assert offset.predicted["axes_distance_m"] == pytest.approx(0.03)


def test_other_verdicts():
    g = head_geometry(axis_offset=0.03)
    pan_only = plan_pan_tilt(g, [(0.0, 0.0), (0.2, 0.0), (-0.3, 0.0), (0.4, 0.0)])
    assert pan_only.verdict == "degenerate_motion"
    assert pan_only.predicted["max_axis_angle_deg"] < th.MIN_AXIS_ANGLE_DEG
    assert plan_pan_tilt(g, [(0.0, 0.0), (0.2, 0.1)]).verdict == "insufficient_views"
    limits = PanTiltLimits(pan=(-0.1, 0.1), tilt=(-0.5, 0.5))
    out = plan_pan_tilt(g, spread_angles(5), limits)
    assert out.verdict == "unreachable"
    assert all(r.startswith("position ") and "pan" in r for r in out.reasons)


def test_the_solver_agrees_with_the_plan_and_is_exact_on_an_offset_head():
    rng = np.random.default_rng(3)
    # Axes that meet: the affine solver refuses the scale, as the planner said.
    plan, uv, T, _ = _views(head_geometry(), rng, 0.0)
    assert plan.verdict == "scale_unobservable"
    assert solve_affine_arrays(uv, T).verdict == "scale_unobservable"
    # Axes 3 cm apart, zero noise: the hand-eye rotation and the points exactly.
    plan, uv, T, points_tcp1 = _views(head_geometry(axis_offset=0.03), rng, 0.0)
    assert plan.verdict == "ok"
    sol = solve_affine_arrays(uv, T)
    assert sol.verdict == "ok"
    assert Rotation.from_matrix(sol.R_camera_tcp @ T_CAMERA_TCP[:3, :3].T).magnitude() < 1e-9
    assert np.abs(sol.points_tcp1 - points_tcp1[sol.inliers]).max() < 1e-9


def test_noisy_head_motions_scale_error_shrinks_with_the_axis_offset():
    """Monte Carlo at 0.5 px (seeded): measured medians 0.21 deg rotation for any
    offset; scale error 8.6 % at 1 cm, 2.8 % at 3 cm, 0.8 % at 10 cm."""
    medians = {}
    for offset in (0.01, 0.1):
        rng = np.random.default_rng(11)
        rot, scale = [], []
        for _ in range(20):
            _, uv, T, truth = _views(head_geometry(axis_offset=offset), rng, 0.5)
            sol = solve_affine_arrays(uv, T)
            assert sol.verdict == "ok"
            rot.append(
                np.degrees(
                    Rotation.from_matrix(sol.R_camera_tcp @ T_CAMERA_TCP[:3, :3].T).magnitude()
                )
            )
            est, ref = sol.points_tcp1, truth[sol.inliers]
            spread = np.linalg.norm(est - est.mean(0), axis=1).mean()
            scale.append(abs(spread / np.linalg.norm(ref - ref.mean(0), axis=1).mean() - 1.0))
        medians[offset] = (np.median(rot), np.median(scale))
    assert medians[0.01][0] < 0.4 and medians[0.1][0] < 0.4
    assert medians[0.01][1] < 0.15 and medians[0.1][1] < 0.015
    assert medians[0.1][1] < medians[0.01][1] / 4

"""The synthetic stereo rig (sim_backend/stereo_rig.py): geometry, motions, observations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim_backend.stereo_rig import (
    OAKD_BASELINE_M,
    WIDE_BASELINE_M,
    SkewedCamera,
    box_scene,
    general_rig_poses,
    make_rig,
    planar_rig_poses,
    seed001_scene,
    simulate_stereo,
)
from sim_backend.synthetic import look_at
from solver.documents.observations import parse_observations


def _screw(D: np.ndarray) -> tuple[float, np.ndarray, float, float]:
    """Angle (deg), axis, translation along the axis and across it of a rigid motion."""
    rotvec = Rotation.from_matrix(D[:3, :3]).as_rotvec()
    angle = float(np.linalg.norm(rotvec))
    axis = rotvec / angle
    t = D[:3, 3]
    along = float(axis @ t)
    return np.degrees(angle), axis, along, float(np.linalg.norm(t - along * axis))


@pytest.mark.parametrize("baseline", [OAKD_BASELINE_M, WIDE_BASELINE_M])
def test_rig_geometry_and_fundamental_matrix(baseline: float) -> None:
    rng = np.random.default_rng(1)
    rig = make_rig(rng, baseline)
    assert rig.baseline_m == pytest.approx(baseline, rel=1e-12)
    # the right camera sits on the left camera's +x axis
    centre_right = -rig.T_right_left[:3, :3].T @ rig.T_right_left[:3, 3]
    np.testing.assert_allclose(centre_right, [baseline, 0, 0], atol=1e-15)
    for cam in (rig.left, rig.right):
        assert cam.K[0, 1] == 0 and cam.K[2, 2] == 1
    # x_right^T F x_left = 0 for projections of any point in front of both cameras
    x_left = rng.uniform([-0.4, -0.3, 0.8], [0.4, 0.3, 1.5], (50, 3))
    x_right = x_left @ rig.T_right_left[:3, :3].T + rig.T_right_left[:3, 3]
    hl = np.column_stack([rig.left.project(x_left), np.ones(50)])
    hr = np.column_stack([rig.right.project(x_right), np.ones(50)])
    F = rig.fundamental_matrix()
    assert np.linalg.norm(F) == pytest.approx(1.0)
    residual = np.einsum("ki,ij,kj->k", hr, F, hl)
    assert np.max(np.abs(residual)) < 1e-12 * np.max(np.abs(hr)) * np.max(np.abs(hl))
    assert np.linalg.svd(F, compute_uv=False)[2] < 1e-15


def test_general_poses_are_screw_motions_and_planar_poses_are_planar() -> None:
    rng = np.random.default_rng(2)
    target = np.array([1.0, 0.0, 0.3])
    general = general_rig_poses(rng, target, 6)
    for i in range(5):
        angle, _, along, _ = _screw(np.linalg.inv(general[i + 1]) @ general[i])
        assert 10.0 - 1e-9 <= angle <= 30.0 + 1e-9
        assert 0.08 - 1e-9 <= abs(along) <= 0.2 + 1e-9  # a real screw: translation along the axis
    planar = planar_rig_poses(rng, target, 6)
    for i in range(5):
        # the motion in the base frame: rotation about the vertical, horizontal translation
        D_base = planar[i + 1] @ np.linalg.inv(planar[i])
        angle, axis, along, _ = _screw(D_base)
        assert 8.0 - 1e-9 <= angle <= 20.0 + 1e-9
        assert abs(abs(axis[2]) - 1.0) < 1e-12
        assert abs(along) < 1e-12
        # in the camera frame the axis is out of the camera's coordinate planes (tilt, roll)
        D_cam = np.linalg.inv(planar[i + 1]) @ planar[i]
        _, axis_cam, along_cam, _ = _screw(D_cam)
        assert abs(along_cam) < 1e-12
        assert np.min(np.abs(axis_cam)) > np.sin(np.radians(1.0))


def test_observations_parse_and_match_the_truth() -> None:
    rng = np.random.default_rng(4)
    doc, truth = seed001_scene(rng, "general", noise_px=0.0)
    obs = parse_observations(doc)
    assert obs.rig == "stereo" and len(obs.views) == 5
    assert obs.priors.aspect_ratio == pytest.approx(truth.rig.left.K[1, 1] / truth.rig.left.K[0, 0])
    w, h = obs.image_size
    for i, view in enumerate(obs.views):
        assert set(view.points_right) <= set(view.points)
        T_lb = np.linalg.inv(truth.T_base_left[i])
        for tid, uv in view.points_right.items():
            X = truth.points_base[int(tid)]
            x_left = T_lb[:3, :3] @ X + T_lb[:3, 3]
            x_right = truth.rig.T_right_left[:3, :3] @ x_left + truth.rig.T_right_left[:3, 3]
            np.testing.assert_allclose(view.points[tid], truth.rig.left.project(x_left[None])[0])
            np.testing.assert_allclose(uv, truth.rig.right.project(x_right[None])[0])
            assert 0 <= uv[0] <= w - 1 and 0 <= uv[1] <= h - 1
        # the tcp pose carries the hand-eye transform
        np.testing.assert_allclose(
            view.T_base_tcp, truth.T_base_left[i] @ truth.T_left_tcp, atol=1e-12
        )


def test_partial_visibility_mismatches_and_wrong_tracks_are_recorded() -> None:
    rng = np.random.default_rng(5)
    rig = make_rig(rng, WIDE_BASELINE_M)
    points = box_scene(rng, 60)
    poses = general_rig_poses(rng, points.mean(axis=0), 4)
    doc, truth = simulate_stereo(
        rng,
        rig,
        points,
        poses,
        missing_fraction=0.2,
        stereo_mismatch_fraction=0.2,
        mismatched_tracks=3,
    )
    obs = parse_observations(doc)
    counts = [len(v.points) for v in obs.views]
    assert all(c < 60 for c in counts)  # 20 % dropped at random
    assert truth.stereo_mismatches
    F = rig.fundamental_matrix()
    for i, tid in truth.stereo_mismatches:
        view = obs.views[i]
        xl = np.array([*view.points[tid], 1.0])
        xr = np.array([*view.points_right[tid], 1.0])
        assert abs(xr @ F @ xl) > 1e-9  # off its epipolar line
    # a wrongly tracked point keeps a consistent stereo pair but is another scene point
    seen = 0
    for i, view in enumerate(obs.views[1:], start=1):
        T_lb = np.linalg.inv(truth.T_base_left[i])
        for tid in truth.mismatched_tracks:
            if tid not in (view.points_right or {}) or (i, tid) in truth.stereo_mismatches:
                continue
            seen += 1
            x_own = T_lb[:3, :3] @ truth.points_base[int(tid)] + T_lb[:3, 3]
            assert np.linalg.norm(view.points[tid] - truth.rig.left.project(x_own[None])[0]) > 1
            xl = np.array([*view.points[tid], 1.0])
            xr = np.array([*view.points_right[tid], 1.0])
            assert abs(xr @ F @ xl) < 1e-12
    assert seen


def test_skewed_camera_projects_with_its_skew() -> None:
    K = np.array([[800.0, 40.0, 600.0], [0.0, 790.0, 400.0], [0.0, 0.0, 1.0]])
    x = np.array([[0.1, -0.2, 1.0], [0.3, 0.1, 2.0]])
    expected = (x / x[:, 2:]) @ K.T
    np.testing.assert_allclose(SkewedCamera(K).project(x), expected[:, :2])


def test_points_outside_an_image_are_not_recorded() -> None:
    rng = np.random.default_rng(6)
    rig = make_rig(rng, WIDE_BASELINE_M)
    points = box_scene(rng, 80)
    centre = points.mean(axis=0)
    aside = look_at(centre - np.array([1.0, 0.0, 0.0]), centre + np.array([0.0, 0.45, 0.0]))
    doc, _ = simulate_stereo(rng, rig, points, aside[None])
    view = parse_observations(doc).views[0]
    w, h = rig.image_size
    assert 0 < len(view.points_right) <= len(view.points) < 80
    for uv in [*view.points.values(), *view.points_right.values()]:
        assert 0 <= uv[0] <= w - 1 and 0 <= uv[1] <= h - 1

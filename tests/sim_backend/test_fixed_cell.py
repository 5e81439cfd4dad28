"""The simulated eye-to-hand cell (sim_backend/fixed_cell.py)."""

from __future__ import annotations

import numpy as np
import pytest

from planner.kinematics import HOME_JOINTS, get_model, inverse, linear_path
from service.registry import open_camera
from sim_backend.arm import DEFAULT_START_POSE, SimArm
from sim_backend.camera import SimCamera
from sim_backend.fixed_cell import FIXED_START_POSE, FixedSimCamera, nominal_fixed_camera
from solver.poses import pose_to_matrix


def test_the_registry_opens_a_fixed_camera_by_url() -> None:
    arm = SimArm()
    camera = open_camera("sim?mount=fixed&noise=0&seed=3", arm)
    assert isinstance(camera, FixedSimCamera) and camera.mount == "fixed"
    assert isinstance(open_camera("sim", arm), SimCamera)
    with pytest.raises(Exception, match="mount=fixed"):
        open_camera("sim?mount=ceiling", arm)
    with pytest.raises(Exception, match="mono"):
        open_camera("sim:stereo?mount=fixed", arm)


def test_the_camera_faces_the_plate_at_the_start() -> None:
    T = nominal_fixed_camera()
    plate = np.array(FIXED_START_POSE[:3]) + np.array(
        [0.0, -0.04, 0.0]
    )  # 4 cm along the tool's z (-y)
    x = np.linalg.inv(T) @ np.append(plate, 1.0)
    assert x[:2] == pytest.approx([0.0, 0.0], abs=1e-9) and x[2] == pytest.approx(0.5)


def test_the_rendered_plate_moves_with_the_tool_and_its_points_project_where_seen() -> None:
    arm = SimArm(start_pose=list(FIXED_START_POSE))
    camera = FixedSimCamera(arm, noise_grey=0.0)
    truth = camera.ground_truth
    first = camera.grab().image
    assert first.shape == (800, 1280)
    # the plate fills the middle of the image; the corners see the background only
    assert first[350:450, 590:690].std() > 10 and first[:40, :40].std() < 1e-6
    # the plate's centre projects (the true stand, 2 degrees off its drawing) onto texture
    x = (truth.T_camera_tcp(FIXED_START_POSE) @ [0, 0, 0.04, 1.0])[:3]
    u, v = (truth.K @ x)[:2] / x[2]
    assert np.hypot(u - 640, v - 400) < 80
    assert first[int(v) - 20 : int(v) + 20, int(u) - 20 : int(u) + 20].std() > 10
    pose = list(FIXED_START_POSE)
    pose[0] += 0.05  # the tool 5 cm along the base's x: the plate moves in the image
    arm.move_linear(pose, 0.1, 0.5)
    second = camera.grab().image
    assert np.abs(second.astype(float) - first).mean() > 5


def test_the_arm_reaches_the_start_on_the_branch_the_planner_checks() -> None:
    """The routine moves in a straight line from the simulated arm's default start to
    the fixed cell's start; the planner checks the plan from the home joints' branch."""
    model = get_model("ur5e")
    T0 = pose_to_matrix(list(DEFAULT_START_POSE))
    path = linear_path(
        model, T0, inverse(model, T0, HOME_JOINTS), pose_to_matrix(list(FIXED_START_POSE))
    )
    assert path.feasible
    planned = inverse(model, pose_to_matrix(list(FIXED_START_POSE)), HOME_JOINTS)
    assert np.allclose(path.joints[-1], planned, atol=1e-6)

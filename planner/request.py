"""A plan request in the planner's terms: validated, with its start, scene and robot.

The request itself, its bounds and its defaults are the one schema of
:mod:`solver.documents.plan_request`; :func:`setup_for` checks a request against
it (:class:`~solver.documents.plan_request.PlanError` names the first bad field)
and derives what the checks and the view design work with: the robot's
kinematic model, the start ``T_base_tcp``, the motion limits and the scene
model (ball, camera, nominal mount).

Frames: ``T_base_tcp`` (the start), ``T_camera_tcp`` maps TCP-frame coordinates
to camera-frame ones, ``T_base_camera = T_base_tcp T_camera_tcp^-1``; the scene
centre is in the base frame, ``scene_distance`` along the start camera's optical
axis unless ``scene_centre_base`` is given.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from planner.kinematics import URModel, get_model
from planner.limits import MotionLimits
from planner.predict import SceneModel
from planner.views import StartFrame, ViewCamera
from solver.documents.plan_request import PlanError, PlanRequest, validate_plan_request
from solver.poses import pose_to_matrix


@dataclass(frozen=True)
class Setup:
    """A validated request, in the planner's terms."""

    request: PlanRequest
    model: URModel
    limits: MotionLimits
    T_base_tcp_start: np.ndarray
    scene: SceneModel

    @property
    def T_base_camera_start(self) -> np.ndarray:
        return self.scene.camera_poses(self.T_base_tcp_start[None])[0]

    @cached_property
    def start_frame(self) -> StartFrame:
        return StartFrame.of(self.T_base_camera_start, self.scene.centre_base)


def setup_for(request: PlanRequest) -> Setup:
    """Check every field of ``request``; :class:`PlanError` names the first bad one."""
    request = validate_plan_request(request)
    try:
        model = get_model(request.robot)
    except KeyError as exc:
        raise PlanError("robot", str(exc.args[0])) from None
    T_start = pose_to_matrix(request.start_pose)
    T_camera_tcp = (
        np.eye(4)
        if request.T_camera_tcp_nominal is None
        else np.asarray(request.T_camera_tcp_nominal, dtype=float)
    )
    T_base_camera = T_start @ np.linalg.inv(T_camera_tcp)
    if request.scene_centre_base is not None:
        centre = np.asarray(request.scene_centre_base, dtype=float)
    else:
        centre = T_base_camera[:3, 3] + request.scene_distance * T_base_camera[:3, 2]
    camera = ViewCamera.from_fov(request.image_size, request.fov_deg)
    scene = SceneModel(centre, request.scene_radius, camera, T_camera_tcp)
    return Setup(request, model, MotionLimits.of(request.limits), T_start, scene)
